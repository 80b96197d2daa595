"""The StandInPredictor (a stand-in for the online mapper): misses with range and behind occluders, jitter,
false positives, scores, determinism, and the Predictor protocol."""

from __future__ import annotations

import numpy as np
import pytest

from model.conventions import BOUNDARY, DIVIDER, LABEL_IDS, LAYER_HD
from model.geometry.frames import GeoPose
from model.priorbench.common import Vectors
from model.priorbench.predictor import FrameInput, Predictor
from model.priorbench.standin import StandInConfig, StandInPredictor, hidden_fraction
from model.worlds.gt import frame_gt
from tests.priorbench_helpers import AV2_A, real_world
from tests.worlds.worlds_helpers import line, make_world

# Short dividers across the window at x = -28 ... 28 (one every 4 m), each 2 m long, beside the ego.
STRIPES = make_world([(LAYER_HD, DIVIDER, line((x, 5.0), (x + 2.0, 5.0)), {}) for x in np.arange(-28.0, 27.0, 4.0)])
POSE = STRIPES.world_to_pose(0.0, 0.0, 0.0)
GT = frame_gt(STRIPES, POSE)
NO_FP = StandInConfig(fp_rate=0.0)


def _detections(cfg: StandInConfig, occluders: np.ndarray | None = None, frames: int = 300) -> np.ndarray:
    """(frames, K) whether each GT stripe was detected (matched by position within 1.5 m)."""
    pred = StandInPredictor(cfg)
    centres = GT.points.mean(axis=1)
    hits = np.zeros((frames, len(GT)), dtype=bool)
    for f in range(frames):
        v = pred(FrameInput(f"f{f}", POSE, GT, occluders))
        if len(v):
            d = np.linalg.norm(centres[:, None] - v.points.mean(axis=1)[None], axis=2)
            hits[f] = d.min(axis=1) < 1.5
    return hits


def test_is_a_predictor_and_needs_gt() -> None:
    pred = StandInPredictor()
    assert isinstance(pred, Predictor)
    with pytest.raises(ValueError, match="StandIn"):
        pred(FrameInput("x", POSE))


def test_misses_grow_with_range() -> None:
    hits = _detections(NO_FP)
    near = np.linalg.norm(GT.points, axis=2).min(axis=1)
    rate = hits.mean(axis=0)
    close, far = rate[near < 8.0].mean(), rate[near > 24.0].mean()
    assert close > 0.8 and far < 0.65 and close - far > 0.25
    cfg = NO_FP
    expected_far = 1 - (cfg.miss_near + (cfg.miss_far - cfg.miss_near) * np.clip(near / cfg.far_range_m, 0, 1))
    assert np.allclose(rate, expected_far, atol=0.1)


def test_misses_behind_an_occluder() -> None:
    # A bus at x=10 m on the left blocks the stripes behind it (x in 14..30, y = 5 m).
    bus = np.array([[10.0, 3.0, 0.0, 12.0, 2.5]])
    h = hidden_fraction(GT.points, bus)
    behind = h > 0.9
    assert behind.sum() >= 3 and (h[GT.points[:, :, 0].max(axis=1) < 0] == 0).all()
    free, blocked = _detections(NO_FP).mean(axis=0), _detections(NO_FP, bus).mean(axis=0)
    assert blocked[behind].mean() < 0.25 < free[behind].mean()
    assert np.allclose(blocked[h == 0], free[h == 0], atol=0.1)  # elsewhere unchanged


def test_jitter_scores_and_closed_rings() -> None:
    world = real_world(AV2_A)
    assert world.trajectory is not None
    pose = world.trajectory.pose(1000)
    gt = frame_gt(world, pose)
    v = StandInPredictor(NO_FP)(FrameInput("a", pose, gt))
    assert v.points.shape[1:] == (20, 2) and 0 < len(v) <= len(gt)
    assert np.all((v.scores > 0) & (v.scores <= 1))
    assert np.array_equal(v.points[v.closed, 0], v.points[v.closed, -1])
    # Every kept element is a jittered GT element: decimetres off, not metres.
    d = np.linalg.norm(v.points[:, None, :, :] - gt.points[None], axis=3).mean(axis=2).min(axis=1)
    assert np.median(d) < 0.8 and np.max(d) < 3.0


def test_false_positives_per_frame() -> None:
    pred = StandInPredictor(StandInConfig(fp_rate=2.0, miss_near=0.0, miss_far=0.0))
    extra = [len(pred(FrameInput(f"f{i}", POSE, GT))) - len(GT) for i in range(300)]
    assert np.mean(extra) == pytest.approx(2.0, abs=0.3)
    v = pred(FrameInput("f1", POSE, GT))
    fp = v.select(np.arange(len(GT), len(v)))
    assert set(fp.labels.tolist()) <= {LABEL_IDS[c] for c in LABEL_IDS}
    assert np.all(fp.scores <= 0.5)


def test_deterministic_per_frame_key() -> None:
    a = StandInPredictor(StandInConfig(seed=4))
    b = StandInPredictor(StandInConfig(seed=4))
    f1, f2 = FrameInput("trip/1", POSE, GT), FrameInput("trip/2", POSE, GT)
    b(f2)  # order of calls does not matter
    va, vb = a(f1), b(f1)
    assert np.array_equal(va.points, vb.points) and np.array_equal(va.scores, vb.scores)
    vc = StandInPredictor(StandInConfig(seed=5))(f1)
    assert len(vc) != len(va) or not np.array_equal(vc.points, va.points)


def test_vectors_to_evaluator_sample() -> None:
    v = StandInPredictor()(FrameInput("k", POSE, GT))
    s = v.to_sample("k")
    assert s.token == "k" and len(s.points) == len(v)
    assert Vectors.from_gt(GT).labels.tolist() == [LABEL_IDS[DIVIDER]] * len(GT)
    assert LABEL_IDS[BOUNDARY] == 2 and GeoPose(0, 0).yaw == 0
