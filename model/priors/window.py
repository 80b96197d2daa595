"""Clip + resample into a window, written once: map elements in an ego frame -> the window's parts, each
resampled to a fixed point count. The service's fused priors and PriorBench's local priors both go through it."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from model.conventions import DEFAULT_WINDOW, LABEL_IDS, NUM_POINTS, PED_CROSSING, Window
from model.geometry.clip import clip_elements
from model.geometry.resample import resample_polylines

F64 = NDArray[np.float64]


def clip_resample(
    lines: Sequence[ArrayLike], rings: Sequence[bool], window: Window, num_points: int = NUM_POINTS
) -> tuple[F64, NDArray[np.intp]]:
    """Elements (each (n, 2) ego metres; ``rings``: closed ones stay closed) clipped to ``window``; every part
    left resampled by arc length. Returns the parts (M, P, 2) and the index of the element each came from (M,)."""
    parts = clip_elements([np.asarray(p, dtype=np.float64) for p in lines], list(rings), window)
    owner = np.array([i for i, ps in enumerate(parts) for _ in ps], dtype=np.intp)
    flat = [p for ps in parts for p in ps]
    return resample_polylines(flat, num_points).reshape(len(flat), num_points, 2), owner


def clip_and_resample(
    points: np.ndarray, labels: NDArray[np.int64], scores: np.ndarray, window: Window = DEFAULT_WINDOW
) -> tuple[NDArray[np.float32], NDArray[np.int64], NDArray[np.float32]]:
    """HD elements (K, P, 2) with label ids (``LABEL_IDS``) and scores carried into a frame: :func:`clip_resample`,
    labels and scores following their parts; float32 as PriorBench stores vectors."""
    if not len(points):
        return np.zeros((0, NUM_POINTS, 2), np.float32), np.zeros(0, np.int64), np.zeros(0, np.float32)
    rings = [int(lab) == LABEL_IDS[PED_CROSSING] for lab in labels]
    res, owner = clip_resample(list(points), rings, window, NUM_POINTS)
    return res.astype(np.float32), np.asarray(labels)[owner].astype(np.int64), np.asarray(scores, np.float32)[owner]
