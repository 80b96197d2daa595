"""`priordrive bench passthrough`: each prior layer copied as the prediction, cross-checked against the
evaluator run on a prediction file written independently from the frames' stored priors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.app import app
from model.conventions import HD_CLASSES
from model.priorbench.loader import BenchReader
from model.priorbench.passthrough import PASSTHROUGH_ROWS

runner = CliRunner()


def test_passthrough_rows_match_the_evaluator_on_files(small_bench: Path, tmp_path: Path) -> None:
    r = runner.invoke(
        app, ["bench", "passthrough", "--data", str(small_bench), "--split", "test", "--out", str(tmp_path / "p.json")]
    )
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert doc == json.loads((tmp_path / "p.json").read_text())
    assert set(PASSTHROUGH_ROWS) <= set(doc) and doc["local_maps"].startswith("stand-in")
    reader = BenchReader(small_bench)
    samples = []
    for fid in reader.frame_ids("test"):
        f = reader.frame(int(fid))
        pts, lab = f.hd["outdated"]
        samples.append({"token": f.token, "predictions": [
            {"label": HD_CLASSES[int(c)], "points": np.asarray(p, np.float64).tolist(), "score": 1.0}
            for p, c in zip(pts, lab, strict=True)]})  # fmt: skip
    pred, gt = tmp_path / "hd.json", tmp_path / "gt.json"
    pred.write_text(json.dumps({"samples": samples}))
    r = runner.invoke(app, ["bench", "export-gt", "--data", str(small_bench), "--split", "test", "--out", str(gt)])
    assert r.exit_code == 0, r.output
    r = runner.invoke(
        app, ["eval", "--gt", str(gt), "--pred", str(pred), "--workers", "1", "--out", str(tmp_path / "e.json")]
    )
    assert r.exit_code == 0, r.output
    assert doc["hd-outdated"]["mAP"] == pytest.approx(
        100 * json.loads((tmp_path / "e.json").read_text())["mAP"], abs=0.01
    )
    # HD-EX in paper mode is GT plus a translation per line: it must beat the road axes of SD by far
    assert doc["hd-paper"]["mAP"] > doc["sd"]["mAP"] + 10
    # The records of one line moved together (format 5): joined, they are the GT's lines (24.97 vs 10.64 measured)
    assert doc["hd-outdated-joined"]["mAP"] > doc["hd-outdated"]["mAP"] + 5


def test_other_trips_only_never_serves_the_frames_own_trip(small_bench: Path) -> None:
    reader = BenchReader(small_bench)
    trips = reader.manifest["trips"]
    own = seen = 0
    for fid in reader.frame_ids("train"):
        f = reader.frame(int(fid))
        own += sum(trips[reader.meta(int(k))[2]]["id"] == f.trip_id for k in f.local_keys)
        for m in reader.local_maps(f, other_trips_only=True):
            seen += 1
            assert trips[reader.meta(m.frame_id)[2]]["id"] != f.trip_id
    assert own > 0 and seen > 0  # the stored keys do hold same-trip maps, and other-trip maps remain


@pytest.mark.parametrize(("args", "needle"), [(["--rows", "hd,sd"], "--rows"), (["--split", "holdout"], "--split")])
def test_passthrough_bad_input(small_bench: Path, args: list[str], needle: str) -> None:
    r = runner.invoke(app, ["bench", "passthrough", "--data", str(small_bench), *args])
    assert r.exit_code == 2 and needle in r.output and "Traceback" not in r.output, r.output
