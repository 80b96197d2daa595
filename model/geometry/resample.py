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


def resample_many(parts: list[NDArray[np.float64]], num: int) -> NDArray[np.float64]:
    """Resample many polylines at once: (K, num, 2), each as :func:`resample_polyline` would.

    All parts are laid end to end on one arc-length axis with a gap of 1 between them, so a single
    ``np.interp`` per coordinate serves every part (the targets of a part never fall into a gap).
    """
    if not parts:
        return np.zeros((0, num, 2))
    pts = np.concatenate(parts).astype(np.float64, copy=False)
    counts = np.fromiter((len(p) for p in parts), dtype=np.intp, count=len(parts))
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    seg = np.concatenate([[0.0], seg])
    seg[starts] = 0.0  # no length across part boundaries
    cum = np.cumsum(seg)
    part_len = np.add.reduceat(seg, starts)
    offset = cum[starts] + np.arange(len(parts))  # shift each part by its index: the 1-unit gaps
    axis = cum + np.repeat(np.arange(len(parts)), counts)
    targets = (offset[:, None] + part_len[:, None] * np.linspace(0.0, 1.0, num)[None, :]).ravel()
    out = np.stack([np.interp(targets, axis, pts[:, d]) for d in range(2)], axis=1)
    return out.reshape(len(parts), num, 2)
