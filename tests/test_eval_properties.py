"""Properties of the evaluator (hypothesis) and agreement with a plain per-pair reference implementation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from model.evaluation import Sample, evaluate
from model.evaluation import evaluator as evaluator_module
from model.evaluation.chamfer import Elements, buffers_intersect, chamfer_distance, chamfer_pairs
from model.evaluation.constants import NUM_EVAL_POINTS
from model.evaluation.synthetic import synthetic_set
from model.geometry.resample import resample_polyline
from tests.eval_reference import reference_evaluate

CLASSES = ("ped_crossing", "divider", "boundary")
SQUARE_RING = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0], [0.0, 0.0]]
NEAR_THRESHOLD = 1e-6


def _scene(seed: int, n_samples: int, noise: float, short: bool) -> tuple[list[Sample], list[Sample]]:
    """Random frames: GT polylines, noisy copies of them and strays; generic (continuous) coordinates."""
    rng = np.random.default_rng(seed)
    gts, preds = [], []
    for i in range(n_samples):
        g_lab, g_pts, p_lab, p_pts = [], [], [], []
        for _ in range(int(rng.integers(0, 5))):
            length = rng.uniform(0.5, 4.0) if short else rng.uniform(3.0, 30.0)
            n = int(rng.integers(2, 6))
            pts = np.cumsum(rng.normal(size=(n, 2)), axis=0)
            pts *= length / max(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum(), 1e-9)
            pts += rng.uniform(-15, 15, 2)
            cls = str(rng.choice(CLASSES))
            if cls == "ped_crossing":
                pts = np.concatenate([pts, pts[:1]])  # closed ring
            g_lab.append(cls)
            g_pts.append(pts)
            for _ in range(int(rng.integers(0, 3))):  # 0-2 noisy copies (duplicates included)
                p_lab.append(cls)
                p_pts.append(resample_polyline(pts, 20) + rng.normal(0, noise, 2) + rng.normal(0, noise / 3, (20, 2)))
        for _ in range(int(rng.integers(0, 3))):  # strays
            p_lab.append(str(rng.choice(CLASSES)))
            p_pts.append(rng.uniform(-15, 15, (int(rng.integers(2, 8)), 2)))
        gts.append(Sample(f"t{i}", g_lab, g_pts))
        preds.append(Sample(f"t{i}", p_lab, p_pts, rng.uniform(0, 1, len(p_lab)).tolist()))
    return gts, preds


def _generic(gts: list[Sample], preds: list[Sample], thresholds=(0.5, 1.0, 1.5)) -> bool:
    """No pair within rounding of a threshold, and no near-tie between a prediction's candidates."""
    by = {s.token: s for s in preds}
    for g in gts:
        p = by[g.token]
        for pl, raw in zip(p.labels, p.points, strict=True):
            pp = np.asarray(raw, dtype=np.float64)
            if len(pp) < 2:
                continue
            pr = pp if len(pp) == NUM_EVAL_POINTS else resample_polyline(pp, NUM_EVAL_POINTS)
            cds = [
                chamfer_distance(pr, resample_polyline(gp, NUM_EVAL_POINTS))
                for gl, gp in zip(g.labels, g.points, strict=True)
                if gl == pl
            ]
            if any(abs(c - t) < NEAR_THRESHOLD for c in cds for t in thresholds):
                return False
            if len(cds) > 1 and np.min(np.diff(np.sort(cds))) < NEAR_THRESHOLD:
                return False
    return True


def _flat(doc: dict, prefix: str = "") -> dict[str, float]:
    """Nested result dict -> {"AP_per_threshold.0.5.divider": value, ...} (pytest.approx is flat-only)."""
    out: dict[str, float] = {}
    for k, v in doc.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out


def _shift(samples: list[Sample], d: np.ndarray) -> list[Sample]:
    return [Sample(s.token, s.labels, [np.asarray(p) + d for p in s.points], s.scores) for s in samples]


scenes = st.tuples(st.integers(0, 2**32 - 1), st.integers(1, 5), st.sampled_from([0.05, 0.3, 0.8, 2.0]), st.booleans())


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scene=scenes, dx=st.floats(-500, 500), dy=st.floats(-500, 500))
def test_translation_changes_nothing(scene, dx, dy):
    gts, preds = _scene(*scene)
    assume(_generic(gts, preds))
    d = np.array([dx, dy])
    shifted = evaluate(_shift(gts, d), _shift(preds, d)).to_dict()
    base = evaluate(gts, preds).to_dict()
    assert _flat(shifted) == pytest.approx(_flat(base), abs=1e-12)


@settings(max_examples=40, deadline=None)
@given(scene=scenes, data=st.data())
def test_sample_permutation_changes_nothing(scene, data):
    gts, preds = _scene(*scene)  # scores are continuous, so no ties across samples
    order = data.draw(st.permutations(range(len(gts))))
    p_order = data.draw(st.permutations(range(len(preds))))
    base = evaluate(gts, preds).to_dict()
    permuted = evaluate([gts[i] for i in order], [preds[i] for i in p_order]).to_dict()
    assert _flat(permuted) == pytest.approx(_flat(base), abs=1e-12)


@settings(max_examples=25, deadline=None)
@given(scene=scenes)
def test_agrees_with_plain_reference(scene):
    gts, preds = _scene(*scene)
    fast = evaluate(gts, preds).to_dict()
    ref = reference_evaluate(gts, preds)
    assert _flat(fast["AP_per_threshold"]) == pytest.approx(_flat(ref["AP_per_threshold"]), abs=1e-12)
    assert fast["mAP"] == pytest.approx(ref["mAP"], abs=1e-12)


@pytest.mark.parametrize("seed", [0, 1])
def test_synthetic_set_agrees_with_reference_and_with_shapely_only(seed):
    gts, preds = synthetic_set(60, seed)
    fast = evaluate(gts, preds)
    assert fast.stats["fast_proofs"] > 0
    slow = evaluate(gts, preds, fast_buffers=False)
    assert slow.stats["fast_proofs"] == 0 and slow.stats["shapely_tests"] > 0
    ref = reference_evaluate(gts, preds)
    assert fast.to_dict() == slow.to_dict()
    assert _flat(fast.to_dict()["AP_per_threshold"]) == pytest.approx(_flat(ref["AP_per_threshold"]), abs=1e-12)
    assert 0.3 < fast.map < 0.8  # noisy predictions: neither trivial nor broken


def test_parallel_matches_single_process(monkeypatch):
    monkeypatch.setattr(evaluator_module, "PARALLEL_MIN_SAMPLES", 1)
    gts, preds = synthetic_set(40, 3)
    assert evaluate(gts, preds, workers=2).to_dict() == evaluate(gts, preds, workers=1).to_dict()


def _adversarial_shape(rng: np.random.Generator, kind: int) -> np.ndarray:
    if kind == 0:  # short lines
        return np.cumsum(rng.normal(size=(int(rng.integers(2, 5)), 2)), 0) * rng.uniform(0.1, 2)
    if kind == 1:  # sharp zigzags
        return np.cumsum(rng.normal(size=(int(rng.integers(3, 20)), 2)) * rng.uniform(0.2, 5), 0)
    if kind == 2:  # small rings
        w, h = rng.uniform(0.2, 6, 2)
        return np.array([[0, 0], [w, 0], [w, h], [0, h], [0, 0]], dtype=float)
    if kind == 3:  # out and back: closed (a degenerate ring), open, or exactly retracing along the x axis
        tip = rng.normal(size=2) * rng.uniform(0.5, 6)
        if rng.random() < 0.3:
            return np.array([[0.0, 0.0], [abs(tip[0]) + 2, 0.0], [rng.uniform(0, 2), 0.0]])
        return np.array([[0.0, 0.0], tip, [0.0, 0.0] if rng.random() < 0.5 else [1e-3, 0.0]])
    if kind == 4:  # self-intersecting closed walks
        walk = np.cumsum(rng.normal(size=(int(rng.integers(3, 9)), 2)) * rng.uniform(0.3, 4), 0)
        return np.vstack([walk, walk[:1]])
    t = np.linspace(0, 1, 20)[:, None]  # jittered 20-point predictions
    return t * rng.normal(size=2) * rng.uniform(2, 30) + rng.normal(size=(20, 2)) * rng.uniform(0.01, 1)


def test_shapes_geos_buffers_oddly_are_kept_out_of_fast_proofs():
    zigzag = [[0, 0], [3, 0.2], [0.5, 0.4], [3.5, 0.6]]  # sharp turns, but no exact reversal
    shapes = [
        [[0, 0], [3, 0], [0, 0]],  # degenerate ring: GEOS's ring buffer misses part of the line
        [[0, 0], [4, 4], [4, 0], [0, 4], [0, 0]],  # self-intersecting ring
        [[-10, 0], [0, 0], [-5, 0]],  # exactly collinear reversal: flat bevel through the tip
        SQUARE_RING,
        [[0, 0], [3, 0]],
        zigzag,
    ]
    trusted = Elements.from_points(np.stack([resample_polyline(s, NUM_EVAL_POINTS) for s in shapes])).trusted
    assert trusted.tolist() == [False, False, False, True, True, True]
    # The reversal case: two collinear out-and-back lines whose tips face each other 0.3 m apart. Their
    # buffers end flat at the tips and do not meet; a proof that ignored the bevel would claim they do.
    p = Elements.from_points(resample_polyline([[-10.0, 0.0], [0.0, 0.0], [-5.0, 0.0]], NUM_EVAL_POINTS)[None])
    g = Elements.from_points(resample_polyline([[10.3, 0.0], [0.3, 0.0], [5.3, 0.0]], NUM_EVAL_POINTS)[None])
    one = np.arange(1)
    assert not buffers_intersect(p, g, one, one)[0]
    assert not chamfer_pairs(p, g, one, one, np.inf)[1][0]


def test_fast_buffer_proof_never_contradicts_shapely():
    rng = np.random.default_rng(7)
    n = 3000
    a = np.stack([resample_polyline(_adversarial_shape(rng, k % 6), NUM_EVAL_POINTS) for k in range(n)])
    b = np.stack([resample_polyline(_adversarial_shape(rng, int(rng.integers(6))), NUM_EVAL_POINTS) for _ in range(n)])
    # Bring a point of b (often an end point) next to a point of a (often an end point, where the flat
    # caps decide), at distances from touching to beyond the 4 m contact distance.
    for i in range(n):
        anchor, target = a[i][rng.choice([0, -1, int(rng.integers(100))])], b[i][rng.choice([0, -1, 50])]
        b[i] += anchor - target + rng.normal(size=2) * rng.choice([0.05, 0.5, 2.0, 4.0])
    pa, pb = Elements.from_points(a), Elements.from_points(b)
    idx = np.arange(n)
    _, proven = chamfer_pairs(pa, pb, idx, idx, np.inf)
    truth = buffers_intersect(pa, pb, idx, idx)
    assert proven.sum() > 200  # the proof does fire
    assert not (proven & ~truth).any()
