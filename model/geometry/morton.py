"""Z-order (Morton) of element boxes: the store writes a map's elements in it (close elements share pages), and
PriorBench's :class:`model.priors.window.MapLayer` keeps a layer in it, so both feed a window's elements in one
order (which decides what survives the model's prior cap)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def morton_order(bounds: NDArray[np.float64]) -> NDArray[np.intp]:
    """Order that puts spatially close elements next to each other on disk (Z-order of bbox centres)."""
    if len(bounds) == 0:
        return np.zeros(0, dtype=np.intp)
    cx = (bounds[:, 0] + bounds[:, 2]) / 2
    cy = (bounds[:, 1] + bounds[:, 3]) / 2
    qx = _quantize(cx)
    qy = _quantize(cy)
    return np.argsort(_spread(qx) | (_spread(qy) << 1), kind="stable")


def _quantize(v: NDArray[np.float64]) -> NDArray[np.uint64]:
    lo, hi = float(v.min()), float(v.max())
    scale = (2**16 - 1) / (hi - lo) if hi > lo else 0.0
    return ((v - lo) * scale).astype(np.uint64)


def _spread(v: NDArray[np.uint64]) -> NDArray[np.uint64]:
    """Insert a zero bit between the low 16 bits of each value."""
    v = v & np.uint64(0xFFFF)
    v = (v | (v << np.uint64(8))) & np.uint64(0x00FF00FF)
    v = (v | (v << np.uint64(4))) & np.uint64(0x0F0F0F0F)
    v = (v | (v << np.uint64(2))) & np.uint64(0x33333333)
    v = (v | (v << np.uint64(1))) & np.uint64(0x55555555)
    return v
