"""``priordrive eval`` and ``plot``: outputs, gzip, and bad input -> exit code 2 naming the field."""

from __future__ import annotations

import gzip
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.app import app
from tests.cli_checks import assert_clear_error

REPO = Path(__file__).resolve().parents[1]
LINE = [[0.0, 0.0], [10.0, 0.0]]
RING = [[0.0, 0.0], [4.0, 0.0], [4.0, 8.0], [0.0, 8.0], [0.0, 0.0]]

GT_DOC = {
    "samples": [
        {
            "token": "s00001",
            "elements": [{"label": "divider", "points": LINE}, {"label": "ped_crossing", "points": RING}],
        },
        {"token": "s00002", "elements": [{"label": "boundary", "points": LINE}]},
    ]
}
PRED_DOC = {
    "samples": [
        {
            "token": "s00001",
            "predictions": [
                {"label": "divider", "points": LINE, "score": 0.9},
                {"label": "ped_crossing", "points": RING, "score": 0.8},
            ],
        },
        {"token": "s00002", "predictions": [{"label": "boundary", "points": LINE, "score": 0.7}]},
    ]
}


def write(path: Path, doc: object) -> Path:
    text = json.dumps(doc)
    if path.suffix == ".gz":
        with gzip.open(path, "wt", encoding="utf-8") as fh:
            fh.write(text)
    else:
        path.write_text(text)
    return path


@pytest.fixture
def files(tmp_path: Path) -> tuple[Path, Path]:
    return write(tmp_path / "gt.json", GT_DOC), write(tmp_path / "pred.json.gz", PRED_DOC)


def run(*args: str):
    return CliRunner().invoke(app, list(args))


def test_eval_prints_json_and_table(files):
    gt, pred = files
    res = run("eval", "--gt", str(gt), "--pred", str(pred))
    assert res.exit_code == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc["mAP"] == 1.0 and doc["samples"] == 2
    assert doc["num_gt"] == {"ped_crossing": 1, "divider": 1, "boundary": 1}
    assert set(doc["AP_per_threshold"]) == {"0.5", "1.0", "1.5"}
    assert "mAP" in res.stderr and "AP@1.0m" in res.stderr


def test_eval_out_file_and_thresholds(files, tmp_path):
    gt, pred = files
    out = tmp_path / "result.json"
    res = run("eval", "--gt", str(gt), "--pred", str(pred), "--thresholds", "0.25,2", "--out", str(out))
    assert res.exit_code == 0 and res.stdout == ""
    assert list(json.loads(out.read_text())["AP_per_threshold"]) == ["0.25", "2.0"]


def _bad_case(tmp_path: Path, name: str) -> tuple[Path, Path, str]:
    gt, pred = json.loads(json.dumps(GT_DOC)), json.loads(json.dumps(PRED_DOC))
    needle = ""
    if name == "token_only_in_gt":
        gt["samples"].append({"token": "s00003", "elements": []})
        needle = "'s00003' is in"
    elif name == "token_only_in_pred":
        pred["samples"].append({"token": "s00009", "predictions": []})
        needle = "'s00009' is in"
    elif name == "unknown_label":
        pred["samples"][1]["predictions"][0]["label"] = "stop_line"
        needle = "sample 's00002' (samples[1]): predictions[0].label: unknown label 'stop_line'"
    elif name == "non_finite":
        gt["samples"][0]["elements"][1]["points"][2] = [float("nan"), 1.0]
        needle = "sample 's00001' (samples[0]): elements[1].points: non-finite coordinate at points[2]"
    elif name == "missing_score":
        del pred["samples"][0]["predictions"][1]["score"]
        needle = "sample 's00001' (samples[0]): predictions[1].score: missing score"
    elif name == "missing_samples":
        gt = {"frames": []}
        needle = 'malformed file: expected an object with a "samples" list'
    elif name == "missing_points":
        del gt["samples"][1]["elements"][0]["points"]
        needle = "sample 's00002' (samples[1]): elements[0].points: missing field"
    gt_path, pred_path = write(tmp_path / "gt.json", gt), write(tmp_path / "pred.json.gz", pred)
    return gt_path, pred_path, needle


@pytest.mark.parametrize(
    "name",
    [
        "token_only_in_gt",
        "token_only_in_pred",
        "unknown_label",
        "non_finite",
        "missing_score",
        "missing_samples",
        "missing_points",
    ],
)
def test_eval_bad_input_exits_2_naming_the_field(tmp_path, name):
    gt, pred, needle = _bad_case(tmp_path, name)
    res = run("eval", "--gt", str(gt), "--pred", str(pred))
    assert_clear_error(res, needle)
    assert needle in res.stderr, res.stderr
    assert "Traceback" not in res.stderr and res.stdout == ""


def test_eval_malformed_json_and_missing_file(files, tmp_path):
    gt, pred = files
    broken = tmp_path / "broken.json"
    broken.write_text('{"samples": [')
    res = run("eval", "--gt", str(broken), "--pred", str(pred))
    assert_clear_error(res, "broken.json: malformed file: invalid JSON at line 1")
    res = run("eval", "--gt", str(tmp_path / "nope.json"), "--pred", str(pred))
    assert_clear_error(res, "nope.json: no such file")
    res = run("eval", "--gt", str(gt), "--pred", str(pred), "--thresholds", "0.5,x")
    assert_clear_error(res, "--thresholds")


def test_eval_as_a_real_process(tmp_path):
    """Exit status and stderr of the installed entry point's module, without the test runner in between."""
    gt, pred, _ = _bad_case(tmp_path, "token_only_in_gt")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "cli", "eval", "--gt", str(gt), "--pred", str(pred)]
    bad = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=REPO)
    assert bad.returncode == 2 and "'s00003'" in bad.stderr and "Traceback" not in bad.stderr
    good_gt = write(tmp_path / "gt2.json.gz", GT_DOC)
    cmd[cmd.index(str(gt))] = str(good_gt)
    cmd[cmd.index(str(pred))] = str(write(tmp_path / "pred2.json", PRED_DOC))
    ok = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=REPO)
    assert ok.returncode == 0 and json.loads(ok.stdout)["mAP"] == 1.0


def _plot(gt: Path, pred: Path, out: Path, *extra: str):
    return run("plot", "--gt", str(gt), "--pred", str(pred), "--token", "s00001", "--out", str(out), *extra)


def test_plot_writes_a_png(files, tmp_path):
    gt, pred = files
    priors = write(
        tmp_path / "priors.json",
        {
            "layers": {
                "sd": [{"class": "centerline", "points": [[-30, 1], [30, 1]]}],
                "hd": [{"class": "divider", "points": [[-30, 3], [30, 3]]}],
                "local": [{"elements": [{"class": "boundary", "points": [[-30, -6], [30, -6]]}]}],
            }
        },
    )
    sweep = tmp_path / "sweep.npy"
    np.save(sweep, np.random.default_rng(0).uniform(-30, 30, (2000, 4)))
    out = tmp_path / "frame.png"
    res = _plot(gt, pred, out, "--priors", str(priors), "--points", str(sweep))
    assert res.exit_code == 0, res.stderr
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    # two prediction files: a panel each beside the GT, three panels wide
    three = tmp_path / "three.png"
    res = run("plot", "--gt", str(gt), "--pred", str(pred), "--pred", str(pred), "--label", "baseline",
              "--label", "PriorDrive", "--token", "s00001", "--out", str(three))  # fmt: skip
    assert res.exit_code == 0, res.stderr
    from PIL import Image

    with Image.open(out) as a, Image.open(three) as b:
        assert b.size[1] == a.size[1] and abs(b.size[0] / a.size[0] - 1.5) < 0.01
    res = run("plot", "--gt", str(gt), "--pred", str(pred), "--label", "a", "--label", "b", "--token", "s00001",
              "--out", str(tmp_path / "x.png"))  # fmt: skip
    assert_clear_error(res, "--label")


def test_plot_bad_input_exits_2(files, tmp_path):
    gt, pred = files
    out = tmp_path / "frame.png"
    res = run("plot", "--gt", str(gt), "--pred", str(pred), "--token", "zzz", "--out", str(out))
    assert_clear_error(res, "sample token 'zzz' not found")
    assert not out.exists()
    priors = write(tmp_path / "priors.json", {"layers": {"osm": []}})
    res = _plot(gt, pred, out, "--priors", str(priors))
    assert_clear_error(res, "layers.osm: unknown layer")
