"""Evaluation subsets: the sweep-shadow occlusion measure, the far-range clip, and `priordrive bench subsets`
on the small build (its stand-in predictions)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.app import app
from model.conventions import HD_CLASSES, LABEL_IDS
from model.evaluation.io import load_samples
from model.evaluation.samples import Checked
from model.priorbench.loader import BenchReader
from model.priorbench.subsets import WORLD_PREFIX, SubsetConfig, clip_far, shadow_fraction
from tests.cli_checks import assert_clear_error

runner = CliRunner()
CFG = SubsetConfig()


def _wall(x: float, z: float, half_width: float = 6.0) -> np.ndarray:
    """Obstacle returns across the road at ``x`` (a truck side), height ``z``."""
    y = np.linspace(-half_width, half_width, 200)
    return np.stack([np.full_like(y, x), y, np.full_like(y, z), np.full_like(y, 0.3)], axis=1).astype(np.float32)


def _line(x: float) -> np.ndarray:
    return np.array([[x, -3.0], [x, 3.0]])


def test_shadow_hides_only_what_lies_behind_and_below_the_obstacle() -> None:
    ground = np.array([[5.0, 0.0, 0.0, 0.1]], dtype=np.float32)
    assert shadow_fraction(ground, [_line(20.0)]) == 0.0  # no obstacle
    wall = np.concatenate([ground, _wall(10.0, 1.0)])
    # A 1 m high return at 10 m hides the ground up to 10 / (1 - 1 / 1.8) = 22.5 m.
    assert shadow_fraction(wall, [_line(20.0)]) == 1.0
    assert shadow_fraction(wall, [_line(25.0)]) == 0.0  # beyond the shadow
    assert shadow_fraction(wall, [_line(5.0)]) == 0.0  # in front of it
    assert shadow_fraction(wall, [_line(-20.0)]) == 0.0  # behind the sensor, other azimuths
    assert shadow_fraction(wall, [_line(20.0), _line(-20.0)]) == pytest.approx(0.5)
    curb = np.concatenate([ground, _wall(10.0, 0.12)])  # curbs and paint are not obstacles
    assert shadow_fraction(curb, [_line(11.0)]) == 0.0
    tall = np.concatenate([ground, _wall(10.0, 2.5)])  # above the sensor: hides everything behind
    assert shadow_fraction(tall, [_line(29.0)]) == 1.0
    assert shadow_fraction(wall, []) == 0.0


def test_clip_far_keeps_the_parts_at_range_with_their_scores() -> None:
    div, ped = LABEL_IDS["divider"], LABEL_IDS["ped_crossing"]
    through = np.array([[-30.0, 1.0], [30.0, 1.0]])
    near = np.array([[-10.0, 2.0], [10.0, 2.0]])
    ring = np.array([[15.0, -2.0], [25.0, -2.0], [25.0, 2.0], [15.0, 2.0], [15.0, -2.0]])
    s = Checked("t", np.array([div, div, ped]), [through, near, ring], np.array([0.9, 0.8, 0.7]))
    out = clip_far(s, CFG)
    assert out.labels.tolist() == [div, div, ped] and out.scores.tolist() == [0.9, 0.9, 0.7]
    xs = sorted((float(p[:, 0].min()), float(p[:, 0].max())) for p in out.points[:2])
    assert xs == [(-30.0, -20.0), (20.0, 30.0)]
    r = out.points[2]
    assert np.allclose(r[0], r[-1]) and r[:, 0].min() == pytest.approx(20.0) and r[:, 0].max() == pytest.approx(25.0)
    gt = clip_far(Checked("t", np.array([div]), [near], np.zeros(0)), CFG)
    assert len(gt.points) == 0 and len(gt.scores) == 0


def test_subsets_command_on_the_small_build(small_bench: Path, tmp_path: Path) -> None:
    gt, pred = tmp_path / "gt.json", tmp_path / "pred.json"
    r = runner.invoke(app, ["bench", "export-gt", "--data", str(small_bench), "--split", "test", "--out", str(gt),
                            "--pred-out", str(pred)])  # fmt: skip
    assert r.exit_code == 0, r.output
    r = runner.invoke(
        app, ["eval", "--gt", str(gt), "--pred", str(pred), "--workers", "1", "--out", str(tmp_path / "e.json")]
    )
    assert r.exit_code == 0, r.output
    overall = json.loads((tmp_path / "e.json").read_text())["mAP"]
    r = runner.invoke(app, ["bench", "subsets", "--data", str(small_bench), "--pred", str(pred), "--split", "test",
                            "--out", str(tmp_path / "s.json")])  # fmt: skip
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert doc == json.loads((tmp_path / "s.json").read_text())
    worlds = {k for k in doc if k.startswith(WORLD_PREFIX)}
    assert set(doc) - worlds == {"all", "occluded", "rain", "fog", "far"}
    n = len(load_samples(gt, is_pred=False))
    reader = BenchReader(small_bench)
    trips = reader.manifest["trips"]
    expected: dict[str, int] = {}
    for fid in reader.frame_ids("test"):
        name = WORLD_PREFIX + trips[reader.meta(int(fid))[2]]["world"]
        expected[name] = expected.get(name, 0) + 1
    assert {k: doc[k]["frames"] for k in worlds} == expected and sum(expected.values()) == n
    assert doc["all"]["frames"] == doc["far"]["frames"] == n
    assert doc["all"]["mAP"] == pytest.approx(100 * overall, abs=0.01)
    counted = {c: sum(1 for s in load_samples(gt, is_pred=False) for lab in s.labels if HD_CLASSES[lab] == c)
               for c in HD_CLASSES}  # fmt: skip
    assert doc["all"]["num_gt"] == counted
    assert sum(doc[k]["num_gt"]["divider"] for k in worlds) == counted["divider"]
    for v in doc.values():  # beside the three-class mAP: the mean over the classes with GT in that subset
        if v["frames"]:
            present = [v["AP"][c] for c in HD_CLASSES if v["num_gt"][c] > 0]
            assert v["mAP_classes_with_gt"] == pytest.approx(sum(present) / len(present), abs=0.01)
            assert (v["mAP_classes_with_gt"] == pytest.approx(v["mAP"], abs=0.01)) == (len(present) == len(HD_CLASSES))
    # Weather subsets: counted independently from the manifest's per-trip split counts (52 rain, 0 fog).
    trips = json.loads((small_bench / "manifest.json").read_text())["trips"]
    for name in ("rain", "fog"):
        assert doc[name]["frames"] == sum(t["frames"].get("test", 0) for t in trips if t["weather"] == name)
    assert doc["rain"]["frames"] == 52
    # Occlusion has no second source: pinned to the seed-0 small build's value (72 of 245 frames at least
    # half in the shadow of the accumulated 5-sweep frame; 16 with the single 32-beam sweep of format 1); a
    # change in the LiDAR simulation or shadow test moves it.
    assert doc["occluded"]["frames"] == 72


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--pred", "{tmp}/missing.json"], "missing.json"),
        (["--pred", "{tmp}/one.json"], "not in"),
        (["--pred", "{tmp}/one.json", "--split", "holdout"], "--split"),
    ],
)
def test_subsets_bad_input_is_a_clear_error(small_bench: Path, tmp_path: Path, args: list[str], needle: str) -> None:
    (tmp_path / "one.json").write_text(json.dumps({"samples": [{"token": "f0000000", "predictions": []}]}))
    r = runner.invoke(app, ["bench", "subsets", "--data", str(small_bench), *[a.format(tmp=tmp_path) for a in args]])
    assert_clear_error(r, "error:")
    assert needle in r.output
