"""The fleet simulator (``priordrive fleet run``, ``clients/fleet.py``): vehicles drive the small build's test trips
through a real server over HTTP, two laps; the server it starts itself (a throwaway SQLite store with the build's
SD and HD-EX outdated maps imported) and a running one (both backends); bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from typer.testing import CliRunner

from cli.app import app
from model.evaluation.evaluator import evaluate_checked
from model.evaluation.io import load_samples, write_json
from model.priorbench.loader import BenchReader, gt_document
from tests.cli_checks import assert_clear_error
from tests.conftest import Live, free_port


def _fleet(*args: str) -> Any:
    return CliRunner().invoke(app, ["fleet", "run", *args])


def _laps(output: str) -> list[dict[str, Any]]:
    doc = json.loads(output.strip().splitlines()[-1])  # the last stdout line
    assert set(doc) == {"laps"}
    return doc["laps"]  # type: ignore[no-any-return]


def _scored_again(small_bench: Path, out: Path, lap: dict[str, Any]) -> float:
    """A lap's mAP from its prediction file and the split's exported GT, by the evaluator alone."""
    r = BenchReader(small_bench)
    gt = gt_document(r, "test")
    preds = load_samples(out / f"lap{lap['lap']}.pred.json", is_pred=True)
    tokens = {p.token for p in preds}
    write_json(out / "gt.json", {"samples": [s for s in gt["samples"] if s["token"] in tokens]})
    return round(100 * evaluate_checked(load_samples(out / "gt.json", is_pred=False), preds).map, 2)


def test_fleet_two_laps_on_its_own_server(small_bench: Path, tmp_path: Path) -> None:
    # a checkpoint folder, as a training run's, under a name no shipped model has: the server and its reencode
    # workers load it from the folder
    weights = tmp_path / "run-pd"
    shutil.copytree(Path(__file__).resolve().parent.parent / "weights" / "priordrive", weights)
    r = _fleet("--data", str(small_bench), "--split", "test", "--laps", "2", "--vehicles", "2", "--max-frames", "6",
               "--model", str(weights), "--out", str(tmp_path))  # fmt: skip
    assert r.exit_code == 0, r.output
    laps = _laps(r.output)
    assert [lap["lap"] for lap in laps] == [1, 2] and all(lap["frames"] == 6 and lap["errors"] == 0 for lap in laps)
    for lap in laps:
        assert lap["mAP"] == _scored_again(small_bench, tmp_path, lap)  # what the table says is the file's score
        # the imported maps reached the model: SD and HD-EX outdated at every pose
        assert lap["priors_per_frame"]["sd"] > 0 and lap["priors_per_frame"]["hd"] > 0
    # the first lap's uploads are the second lap's local priors (the local layer started empty)
    assert laps[1]["local_maps_per_frame"] > laps[0]["local_maps_per_frame"]
    assert (tmp_path / "lap1.pred.json").read_text() != (tmp_path / "lap2.pred.json").read_text()
    # its own server runs the jobs between laps (the jobs runner of `priordrive serve`)
    assert laps[0]["jobs"]["reencode"].startswith("done") and laps[0]["jobs"]["consolidate"].startswith("done")
    assert (tmp_path / "fleet.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = json.loads((tmp_path / "fleet.json").read_text())
    assert report["laps"] == laps and report["config"]["model"] == str(weights)


def test_fleet_against_a_running_server(live: Live, small_bench: Path, tmp_path: Path) -> None:
    """A server whose store holds no maps: only the local layer, which the vehicles' own uploads fill."""
    r = _fleet("--data", str(small_bench), "--laps", "2", "--vehicles", "2", "--max-frames", "4", "--server",
               live.base_url, "--key", live.keys["vehicle"], "--key", live.keys["vehicle2"],
               "--out", str(tmp_path))  # fmt: skip
    # no ops key: this server (the test's, in rolled-back savepoints) has no job runner, jobs stay pending
    assert r.exit_code == 0, r.output
    laps = _laps(r.output)
    assert all(lap["errors"] == 0 and lap["priors_per_frame"]["hd"] == 0 for lap in laps)
    assert laps[1]["local_maps_per_frame"] > 0
    assert laps[1]["mAP"] == _scored_again(small_bench, tmp_path, laps[1])


def test_fleet_bad_input(small_bench: Path, tmp_path: Path) -> None:
    data = ["--data", str(small_bench), "--out", str(tmp_path)]
    assert_clear_error(_fleet(*data, "--split", "nope"), "--data / --split")
    assert_clear_error(_fleet(*data, "--server", "http://127.0.0.1:1"), "--key: give the vehicles' keys")
    assert_clear_error(_fleet(*data, "--key", "k"), "--key / --ops-key: only with --server")
    assert_clear_error(_fleet("--data", str(tmp_path), "--out", str(tmp_path)), "--data / --split")
    unreachable = f"http://127.0.0.1:{free_port()}"
    assert_clear_error(_fleet(*data, "--server", unreachable, "--key", "k", "--max-frames", "2"), "cannot reach")
    assert_clear_error(_fleet(*data, "--laps", "0"), "--laps")
