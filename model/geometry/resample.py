"""Arc-length resampling and per-point direction vectors of polylines."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]


def polyline_length(points: ArrayLike) -> float:
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def resample_polyline(points: ArrayLike, num: int) -> F64:
    """``num`` points evenly spaced by arc length, ``linspace(0, length, num)``, linear interpolation.

    A closed ring (last point equal to the first) stays closed. A zero-length polyline repeats its point.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or len(p) == 0:
        raise ValueError("points must be a non-empty (N, D) array")
    if len(p) == 1:
        return np.repeat(p, num, axis=0)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if cum[-1] <= 0.0:
        return np.repeat(p[:1], num, axis=0)
    # Drop repeated points so that interpolation abscissae are strictly increasing.
    keep = np.concatenate([[True], seg > 0.0])
    cum, p = cum[keep], p[keep]
    t = np.linspace(0.0, cum[-1], num)
    return np.stack([np.interp(t, cum, p[:, d]) for d in range(p.shape[1])], axis=1)


def direction_vectors(points: ArrayLike) -> F64:
    """Unit vector from each point to the next; the last point repeats the previous direction. (N, 2)."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 2:
        return np.zeros_like(p)
    d = np.diff(p, axis=0)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    d = np.divide(d, n, out=np.zeros_like(d), where=n > 0)
    return np.concatenate([d, d[-1:]], axis=0)
