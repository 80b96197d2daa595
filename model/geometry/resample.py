"""Arc-length resampling and per-point direction vectors of polylines."""

from __future__ import annotations

from collections.abc import Sequence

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


def resample_polylines(polylines: Sequence[ArrayLike], num: int) -> F64:
    """:func:`resample_polyline` of many polylines at once, (K, num, D): one interpolation over all of them.

    The polylines are laid end to end on one arc-length axis, each shifted past the previous one, so a
    single ``np.interp`` per dimension serves them all (the per-call overhead dominates small polylines).
    """
    ps = [np.asarray(p, dtype=np.float64) for p in polylines]
    if not ps:
        return np.zeros((0, num, 2))
    if any(p.ndim != 2 or len(p) == 0 for p in ps):
        raise ValueError("points must be non-empty (N, D) arrays")
    flat = np.concatenate(ps, axis=0)
    n = np.array([len(p) for p in ps])
    start = np.concatenate([[0], np.cumsum(n)[:-1]])
    seg = np.linalg.norm(np.diff(flat, axis=0), axis=1)
    seg[start[1:] - 1] = 0.0  # no segment between one polyline's end and the next one's start
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    base = cum[start]
    length = cum[start + n - 1] - base
    # Shift each polyline past the previous one by a gap of 1, then drop repeated points as the single
    # version does (interpolation abscissae must be strictly increasing).
    axis = cum + np.repeat(np.arange(len(ps)) * 1.0, n)
    keep = np.concatenate([[True], np.diff(cum) > 0.0])
    keep[start] = True
    t = base[:, None] + np.linspace(0.0, 1.0, num)[None, :] * length[:, None]
    t = t + np.arange(len(ps))[:, None] * 1.0
    t[:, 0], t[:, -1] = axis[start], axis[start + n - 1]  # exact ends: closed rings stay closed
    out = np.stack([np.interp(t.ravel(), axis[keep], flat[keep, d]) for d in range(flat.shape[1])], axis=1)
    return out.reshape(len(ps), num, flat.shape[1])


def direction_vectors(points: ArrayLike) -> F64:
    """Unit vector from each point to the next; the last point repeats the previous direction. (N, 2)."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 2:
        return np.zeros_like(p)
    d = np.diff(p, axis=0)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    d = np.divide(d, n, out=np.zeros_like(d), where=n > 0)
    return np.concatenate([d, d[-1:]], axis=0)
