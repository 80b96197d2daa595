"""Per-sample, per-class greedy matching of predictions to ground truth (MapTRv2 protocol), batched.

All samples of a chunk are handled at once: elements are keyed by (sample, class), every prediction is
paired with every GT of its key, and the per-sample greedy loop becomes sorts over those pairs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from model.conventions import HD_CLASSES
from model.evaluation.chamfer import Elements, buffers_intersect, chamfer_pairs, prune_pairs
from model.evaluation.constants import MIN_PRED_POINTS, NUM_EVAL_POINTS, PRUNE_SLACK_M
from model.evaluation.samples import Checked
from model.geometry.resample import resample_polyline

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
B = NDArray[np.bool_]

NUM_CLASSES = len(HD_CLASSES)


@dataclass(frozen=True)
class Matched:
    """Outcome of a chunk: one row per ranked prediction, in the order given (sample, then list order)."""

    label: I64  # (M,)
    score: F64  # (M,)
    tp: B  # (M, T): true positive at each threshold
    num_gt: I64  # (NUM_CLASSES,)
    fast_proofs: int = 0  # eligibility settled by the fast proof
    shapely_tests: int = 0  # eligibility settled by shapely buffers

    @staticmethod
    def concat(parts: Sequence[Matched], num_thresholds: int) -> Matched:
        if not parts:
            return Matched(
                np.zeros(0, np.int64),
                np.zeros(0),
                np.zeros((0, num_thresholds), bool),
                np.zeros(NUM_CLASSES, np.int64),
            )
        return Matched(
            np.concatenate([p.label for p in parts]),
            np.concatenate([p.score for p in parts]),
            np.concatenate([p.tp for p in parts]),
            np.sum([p.num_gt for p in parts], axis=0),
            sum(p.fast_proofs for p in parts),
            sum(p.shapely_tests for p in parts),
        )


def _stack(points: list[F64]) -> F64:
    return np.stack(points) if points else np.zeros((0, NUM_EVAL_POINTS, 2))


def _gather(pairs: Sequence[tuple[Checked, Checked]]) -> tuple[F64, I64, F64, I64, F64]:
    """Resampled GT (sorted by key, stable) and predictions (order given) with their keys and scores."""
    g_pts: list[F64] = []
    g_key: list[int] = []
    p_pts: list[F64] = []
    p_key: list[int] = []
    p_score: list[float] = []
    for s, (gt, pred) in enumerate(pairs):
        for lab, pts in zip(gt.labels.tolist(), gt.points, strict=True):
            g_pts.append(resample_polyline(pts, NUM_EVAL_POINTS))
            g_key.append(s * NUM_CLASSES + lab)
        for lab, pts, score in zip(pred.labels.tolist(), pred.points, pred.scores.tolist(), strict=True):
            if len(pts) < MIN_PRED_POINTS:
                continue  # too short to be a polyline: neither TP nor FP
            # A prediction already at the evaluation resolution is used as given (MapTRv2).
            p_pts.append(pts if len(pts) == NUM_EVAL_POINTS else resample_polyline(pts, NUM_EVAL_POINTS))
            p_key.append(s * NUM_CLASSES + lab)
            p_score.append(score)
    gk = np.asarray(g_key, dtype=np.int64)
    order = np.argsort(gk, kind="stable")  # lowest index within a (sample, class) group stays first
    gp = _stack(g_pts)[order]
    return gp, gk[order], _stack(p_pts), np.asarray(p_key, dtype=np.int64), np.asarray(p_score)


def _all_pairs(g_key: I64, p_key: I64) -> tuple[I64, I64]:
    """Every (prediction, GT) index pair sharing a key; ``g_key`` must be sorted."""
    lo = np.searchsorted(g_key, p_key, side="left")
    cnt = np.searchsorted(g_key, p_key, side="right") - lo
    pi = np.repeat(np.arange(len(p_key), dtype=np.int64), cnt)
    offset = np.arange(len(pi), dtype=np.int64) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    return pi, np.repeat(lo, cnt) + offset


def _first_per_group(group: I64) -> B:
    """For an array sorted by group: True at the first row of each group."""
    first = np.ones(len(group), dtype=bool)
    first[1:] = group[1:] != group[:-1]
    return first


def match_chunk(
    pairs: Sequence[tuple[Checked, Checked]], thresholds: Sequence[float], fast_buffers: bool = True
) -> Matched:
    """TP/FP of every prediction of ``pairs`` (one sample each) at every threshold."""
    gp, g_key, pp, p_key, p_score = _gather(pairs)
    num_gt = np.bincount(g_key % NUM_CLASSES, minlength=NUM_CLASSES).astype(np.int64)
    n_pred, n_thr = len(p_key), len(thresholds)
    tp = np.zeros((n_pred, n_thr), dtype=bool)
    label = p_key % NUM_CLASSES
    if n_pred == 0 or len(g_key) == 0:
        return Matched(label, p_score, tp, num_gt)
    gt, pred = Elements.from_points(gp), Elements.from_points(pp)
    limit = max(thresholds)
    pi, gi = _all_pairs(g_key, p_key)

    # Only pairs that can be <= the largest threshold are computed exactly; the rest can neither be a TP
    # nor displace a nearer candidate that is.
    keep = prune_pairs(pred, gt, pi, gi, limit + PRUNE_SLACK_M)
    pi, gi = pi[keep], gi[keep]
    cd, proven = chamfer_pairs(pred, gt, pi, gi, limit)
    close = cd <= limit
    pi, gi, cd, proven = pi[close], gi[close], cd[close], proven[close]
    if not fast_buffers:
        proven[:] = False  # reference mode: shapely decides every pair
    # Buffers are built only where the fast proof did not settle eligibility.
    eligible = proven.copy()
    todo = np.nonzero(~proven)[0]
    eligible[todo] = buffers_intersect(pred, gt, pi[todo], gi[todo])
    pi, gi, cd = pi[eligible], gi[eligible], cd[eligible]

    # Candidate of each prediction: its nearest eligible GT, lowest GT index on ties. GTs farther than the
    # largest threshold are absent, which changes nothing: such a candidate is an FP at every threshold.
    order = np.lexsort((gi, cd, pi))
    first = order[_first_per_group(pi[order])]
    cand_p, cand_g, cand_cd = pi[first], gi[first], cd[first]
    # Greedy by descending score (stable: order given) within each sample and class. Without fallback a
    # prediction competes only with those sharing its candidate; the first of them within the threshold
    # takes the GT, the others and all beyond the threshold are FPs.
    rank = np.lexsort((cand_p, -p_score[cand_p], cand_g))
    for t, thr in enumerate(thresholds):
        within = rank[cand_cd[rank] <= thr]
        winners = within[_first_per_group(cand_g[within])]
        tp[cand_p[winners], t] = True
    return Matched(label, p_score, tp, num_gt, int(proven.sum()), len(todo))
