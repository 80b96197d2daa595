"""In-memory samples for the evaluator, their validation, and the error every bad input raises."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from model.conventions import HD_CLASSES, LABEL_IDS
from model.evaluation.constants import MIN_GT_POINTS

F64 = NDArray[np.float64]


class EvalInputError(ValueError):
    """Bad evaluator input. The message names the file (if any), the sample token and the field."""


@dataclass(frozen=True)
class Sample:
    """One frame: its elements (ground truth) or predictions.

    ``labels`` are class names (``"divider"``) or label ids (``model.conventions.LABEL_IDS``);
    ``points`` are (K, 2) ego-frame polylines, one per label; ``scores`` are required for predictions
    and ignored for ground truth.
    """

    token: str
    labels: Sequence[int | str] | NDArray[np.integer]
    points: Sequence[ArrayLike]
    scores: Sequence[float] | NDArray[np.floating] | None = None


@dataclass(frozen=True)
class Checked:
    """A validated sample: label ids, float64 (K, 2) arrays, float64 scores (empty for ground truth)."""

    token: str
    labels: NDArray[np.int64]
    points: list[F64]
    scores: F64


def where(token: str, index: int | None = None, source: str = "") -> str:
    """The location prefix of an error message: ``file: sample 'tok' (samples[3])``."""
    loc = f"sample {token!r}" if index is None else f"sample {token!r} (samples[{index}])"
    return f"{source}: {loc}" if source else loc


def label_id(label: object, loc: str) -> int:
    """Label id of a class name or id; anything else is an :class:`EvalInputError` naming ``loc``."""
    if isinstance(label, str):
        if label in LABEL_IDS:
            return LABEL_IDS[label]
    elif isinstance(label, int | np.integer) and not isinstance(label, bool) and 0 <= label < len(HD_CLASSES):
        return int(label)
    raise EvalInputError(f"{loc}: unknown label {label!r} (expected one of {', '.join(HD_CLASSES)})")


def polyline(points: ArrayLike, loc: str, min_points: int = 0) -> F64:
    """``points`` as a finite float64 (K, 2) array, else an :class:`EvalInputError` naming ``loc``."""
    try:
        raw = np.asarray(points)
    except (TypeError, ValueError):
        raise EvalInputError(f"{loc}: points must be a list of [x, y] pairs") from None
    if raw.size and raw.dtype.kind not in "iuf":  # strings, None, booleans, ragged lists
        raise EvalInputError(f"{loc}: points must be a list of [x, y] pairs of numbers")
    arr = raw.astype(np.float64, copy=False).reshape(0, 2) if raw.size == 0 else raw.astype(np.float64, copy=False)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise EvalInputError(f"{loc}: points must be a list of [x, y] pairs, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        bad = int(np.argwhere(~np.isfinite(arr))[0][0])
        raise EvalInputError(f"{loc}: non-finite coordinate at points[{bad}]")
    if len(arr) < min_points:
        raise EvalInputError(f"{loc}: needs at least {min_points} points, got {len(arr)}")
    return arr


def score_value(score: object, loc: str) -> float:
    if score is None:
        raise EvalInputError(f"{loc}: missing score")
    if isinstance(score, bool) or not isinstance(score, int | float | np.integer | np.floating):
        raise EvalInputError(f"{loc}: score must be a number, got {score!r}")
    value = float(score)
    if not np.isfinite(value):
        raise EvalInputError(f"{loc}: non-finite score {value!r}")
    return value


def check_sample(sample: Sample, is_pred: bool, index: int | None = None, source: str = "") -> Checked:
    """Validate one sample (labels known, coordinates finite, GT >= 2 points, every prediction scored)."""
    token = sample.token
    if not isinstance(token, str) or not token:
        raise EvalInputError(f"{source or 'input'}: samples[{index}]: token must be a non-empty string")
    loc = where(token, index, source)
    field = "predictions" if is_pred else "elements"
    labels, points = list(sample.labels), list(sample.points)
    if len(labels) != len(points):
        raise EvalInputError(f"{loc}: {len(labels)} labels but {len(points)} point lists")
    ids = np.array([label_id(lab, f"{loc}: {field}[{i}].label") for i, lab in enumerate(labels)], dtype=np.int64)
    min_points = 0 if is_pred else MIN_GT_POINTS
    arrays = [polyline(p, f"{loc}: {field}[{i}].points", min_points) for i, p in enumerate(points)]
    if not is_pred:
        return Checked(token, ids, arrays, np.zeros(0))
    if sample.scores is None:
        if labels:
            raise EvalInputError(f"{loc}: {field}[0].score: missing score")
        return Checked(token, ids, arrays, np.zeros(0))
    raw_scores = list(sample.scores)
    if len(raw_scores) != len(labels):
        raise EvalInputError(f"{loc}: {len(raw_scores)} scores for {len(labels)} predictions (missing score)")
    scores = np.array([score_value(s, f"{loc}: {field}[{i}].score") for i, s in enumerate(raw_scores)])
    return Checked(token, ids, arrays, scores.astype(np.float64))


def pair_by_token(
    gt: Sequence[Checked], pred: Sequence[Checked], sources: tuple[str, str] = ("", "")
) -> list[tuple[Checked, Checked]]:
    """(gt, pred) pairs in ground-truth order; a token twice on one side or on one side only is an error."""
    names = (sources[0] or "ground truth", sources[1] or "predictions")
    by_token: list[dict[str, Checked]] = [{}, {}]
    for side, samples in enumerate((gt, pred)):
        for s in samples:
            if s.token in by_token[side]:
                raise EvalInputError(f"{names[side]}: duplicate sample token {s.token!r}")
            by_token[side][s.token] = s
    for side in (0, 1):
        other = by_token[1 - side]
        missing = [t for t in by_token[side] if t not in other]
        if missing:
            shown = ", ".join(repr(t) for t in missing[:5]) + (
                f" and {len(missing) - 5} more" if len(missing) > 5 else ""
            )
            raise EvalInputError(f"sample token {shown} is in {names[side]} but not in {names[1 - side]}")
    return [(s, by_token[1][s.token]) for s in gt]
