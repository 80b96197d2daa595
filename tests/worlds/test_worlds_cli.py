"""``priordrive world stats``: JSON shape, and clear errors with exit 2 (no traceback)."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from cli.app import app
from tests.cli_checks import assert_clear_error

runner = CliRunner()


def test_stats_json_on_lanelet2(data: Path):
    r = runner.invoke(app, ["world", "stats", str(data / "lanelet2/mapping_example.osm"), "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert set(s) == {"counts", "length_m", "bbox_m", "bbox_deg", "skipped", "notes"}
    # The Karlsruhe map's 168 + 6 + 12 + 1 ways of type virtual are no map class: counted, not dropped.
    assert s["skipped"]["linestring type 'virtual' (no map class)"] == 187
    assert s["counts"]["divider"] == 187 and len(s["bbox_m"]) == 4 and len(s["bbox_deg"]) == 4
    assert 8.4 < s["bbox_deg"][0] < s["bbox_deg"][2] < 8.5


def test_stats_table_on_osm(data: Path):
    r = runner.invoke(app, ["world", "stats", str(data / "osm/finland-test.osm.pbf")])
    assert r.exit_code == 0, r.output
    assert "centerline" in r.stdout and "bbox" in r.stdout


def test_stats_bad_inputs_exit_2_without_traceback(tmp_path: Path):
    (tmp_path / "notes.txt").write_text("x")
    (tmp_path / "broken.osm.pbf").write_bytes(b"\x00\x01garbage")
    (tmp_path / "broken_lanelet2.osm").write_text("<osm><node id='1' lat='1' lon='1'/> lanelet <way")
    (tmp_path / "dangling.osm").write_text(
        "<osm><node id='1' lat='1' lon='1'/><way id='2'><nd ref='1'/><nd ref='9'/></way>"
        "<relation id='3'><member type='way' ref='2' role='left'/><member type='way' ref='7' role='right'/>"
        "<tag k='type' v='lanelet'/></relation></osm>"
    )
    for args in (
        [str(tmp_path / "missing.osm.pbf")],
        [str(tmp_path / "notes.txt")],
        [str(tmp_path)],
        [str(tmp_path / "broken.osm.pbf")],
        [str(tmp_path / "broken_lanelet2.osm")],
        [str(tmp_path / "dangling.osm")],
        [str(tmp_path / "notes.txt"), "--synthesize-hd"],
    ):
        r = runner.invoke(app, ["world", "stats", *args])
        assert_clear_error(r, "error:")
        assert r.exception is None or isinstance(r.exception, SystemExit)
