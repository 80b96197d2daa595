"""The Chamfer-AP evaluator on in-memory samples: ``evaluate(gt, pred) -> EvalResult``."""

from __future__ import annotations

import math
import multiprocessing
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from model.conventions import HD_CLASSES
from model.evaluation.constants import DEFAULT_THRESHOLDS, PARALLEL_MIN_SAMPLES
from model.evaluation.matching import Matched, match_chunk
from model.evaluation.samples import Checked, EvalInputError, Sample, check_sample, pair_by_token

F64 = NDArray[np.float64]


def threshold_key(threshold: float) -> str:
    """JSON key of a threshold: ``0.5 -> "0.5"``, ``1 -> "1.0"``."""
    return repr(float(threshold))


@dataclass(frozen=True)
class EvalResult:
    """AP per class (mean over thresholds), mAP over the three classes, and the counts behind them."""

    thresholds: tuple[float, ...]
    ap_per_threshold: dict[float, dict[str, float]]
    ap: dict[str, float]
    map: float
    num_gt: dict[str, int]
    num_pred: dict[str, int]
    samples: int
    # Where eligibility was settled (diagnostics, not part of the JSON result).
    stats: dict[str, int] = field(default_factory=dict, compare=False)

    @property
    def map_with_gt(self) -> float | None:
        """The mean AP over the classes that have GT here (None: no GT at all). ``map`` (the protocol) averages
        all three, so a subset without one class's GT (a place with no crossing) stays below 2/3; this is the
        per-subset figure COCO reports, given beside it."""
        aps = [self.ap[c] for c, n in self.num_gt.items() if n > 0]
        return sum(aps) / len(aps) if aps else None

    def to_dict(self) -> dict[str, Any]:
        """The OUT format of docs/evaluation.md."""
        return {
            "AP": dict(self.ap),
            "mAP": self.map,
            "AP_per_threshold": {threshold_key(t): dict(v) for t, v in self.ap_per_threshold.items()},
            "num_gt": dict(self.num_gt),
            "num_pred": dict(self.num_pred),
            "samples": self.samples,
        }


def voc_area_ap(recall: F64, precision: F64) -> float:
    """VOC "area" AP: precision made monotone from the right, summed over the steps of recall."""
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[0.0], precision, [0.0]])
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    steps = np.nonzero(mrec[1:] != mrec[:-1])[0]
    return float(np.sum((mrec[steps + 1] - mrec[steps]) * mpre[steps + 1]))


def class_ap(score: F64, tp: NDArray[np.bool_], num_gt: int) -> list[float]:
    """AP at each threshold of one class; rows are in the order given, ties in score keep that order."""
    if num_gt == 0 or len(score) == 0:
        return [0.0] * tp.shape[1]
    order = np.argsort(-score, kind="stable")
    hits = tp[order].astype(np.float64)
    ctp = np.cumsum(hits, axis=0)
    cfp = np.cumsum(1.0 - hits, axis=0)
    recall = ctp / num_gt
    precision = ctp / (ctp + cfp)
    return [voc_area_ap(recall[:, t], precision[:, t]) for t in range(tp.shape[1])]


def check_thresholds(thresholds: Sequence[float]) -> tuple[float, ...]:
    values = tuple(float(t) for t in thresholds)
    if not values:
        raise EvalInputError("thresholds: at least one threshold is needed")
    for t in values:
        if not math.isfinite(t) or t <= 0.0:
            raise EvalInputError(f"thresholds: {t!r} is not a positive finite distance in metres")
    if len(set(values)) != len(values):
        raise EvalInputError(f"thresholds: duplicate values in {values}")
    return values


def _default_workers() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


# Chunks handed to forked workers (inherited, not pickled).
_FORK_STATE: tuple[list[list[tuple[Checked, Checked]]], tuple[float, ...], bool] | None = None


def _run_forked(i: int) -> Matched:
    assert _FORK_STATE is not None
    chunks, thresholds, fast = _FORK_STATE
    return match_chunk(chunks[i], thresholds, fast)


def _match_all(
    pairs: list[tuple[Checked, Checked]], thresholds: tuple[float, ...], workers: int, fast: bool
) -> Matched:
    """Match every sample; with ``workers > 1`` contiguous chunks go to forked processes (order kept)."""
    global _FORK_STATE
    if workers <= 1 or len(pairs) < PARALLEL_MIN_SAMPLES or "fork" not in multiprocessing.get_all_start_methods():
        return match_chunk(pairs, thresholds, fast)
    bounds = np.linspace(0, len(pairs), workers + 1).astype(int)
    chunks = [pairs[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    _FORK_STATE = (chunks, thresholds, fast)
    try:
        with multiprocessing.get_context("fork").Pool(workers) as pool:
            parts = pool.map(_run_forked, range(len(chunks)))
    finally:
        _FORK_STATE = None
    return Matched.concat(parts, len(thresholds))


def evaluate(
    gt: Sequence[Sample],
    pred: Sequence[Sample],
    thresholds: Sequence[float] = DEFAULT_THRESHOLDS,
    *,
    workers: int | None = 1,
    fast_buffers: bool = True,
    sources: tuple[str, str] = ("", ""),
) -> EvalResult:
    """Chamfer AP of predictions against ground truth, samples paired by token.

    ``workers``: processes for the per-sample matching (``None``: one per available core; 1: none).
    ``fast_buffers=False`` settles every eligibility with shapely (reference mode, same answers, slower).
    ``sources`` name the two inputs in error messages. Raises :class:`EvalInputError` on bad input.
    """
    thr = check_thresholds(thresholds)
    checked_gt = [check_sample(s, False, i, sources[0]) for i, s in enumerate(gt)]
    checked_pred = [check_sample(s, True, i, sources[1]) for i, s in enumerate(pred)]
    return evaluate_checked(checked_gt, checked_pred, thr, workers=workers, fast_buffers=fast_buffers, sources=sources)


def evaluate_checked(
    gt: Sequence[Checked],
    pred: Sequence[Checked],
    thresholds: tuple[float, ...] = DEFAULT_THRESHOLDS,
    *,
    workers: int | None = 1,
    fast_buffers: bool = True,
    sources: tuple[str, str] = ("", ""),
) -> EvalResult:
    """:func:`evaluate` on already validated samples (what the file loader produces)."""
    thr = check_thresholds(thresholds)
    pairs = pair_by_token(gt, pred, sources)
    matched = _match_all(pairs, thr, _default_workers() if workers is None else workers, fast_buffers)
    per_thr: dict[float, dict[str, float]] = {t: {} for t in thr}
    ap: dict[str, float] = {}
    num_gt: dict[str, int] = {}
    num_pred: dict[str, int] = {}
    for c, name in enumerate(HD_CLASSES):
        rows = matched.label == c
        num_gt[name] = int(matched.num_gt[c])
        num_pred[name] = int(rows.sum())
        aps = class_ap(matched.score[rows], matched.tp[rows], num_gt[name])
        for t, value in zip(thr, aps, strict=True):
            per_thr[t][name] = value
        ap[name] = float(np.mean(aps))
    # A class without any GT keeps AP 0 and still counts in the mean (the issue's and MapTRv2's mAP).
    return EvalResult(
        thresholds=thr,
        ap_per_threshold=per_thr,
        ap=ap,
        map=float(np.mean([ap[name] for name in HD_CLASSES])),
        num_gt=num_gt,
        num_pred=num_pred,
        samples=len(pairs),
        stats={"fast_proofs": matched.fast_proofs, "shapely_tests": matched.shapely_tests},
    )
