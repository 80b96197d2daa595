"""Chamfer distances and buffer eligibility of (prediction, GT) pairs, batched over many pairs.

Elements are given as resampled coordinates split into ``x`` and ``y`` arrays of shape (N, P) so that
every batch is a contiguous gather. Pair ``k`` is prediction ``pi[k]`` against GT ``gi[k]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import NDArray

from model.evaluation.constants import (
    BOUND_BATCH_PAIRS,
    BUFFER_CAP_STYLE,
    BUFFER_JOIN_STYLE,
    BUFFER_RADIUS_M,
    CHAMFER_BATCH_PAIRS,
    COLLINEAR_REL_TOL,
    FAST_BUFFER_MARGIN_M,
)

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
B = NDArray[np.bool_]


def chamfer_distance(pred: F64, gt: F64) -> float:
    """Reference Chamfer distance of two (K, 2) point sets: (mean pred->gt + mean gt->pred nearest) / 2."""
    d = np.sqrt(((pred[:, None, :] - gt[None, :, :]) ** 2).sum(-1))
    return float((d.min(axis=1).mean() + d.min(axis=0).mean()) / 2.0)


@dataclass(frozen=True)
class Elements:
    """Resampled elements: coordinates, bounding boxes, end points, and which may enter fast proofs."""

    x: F64  # (N, P)
    y: F64  # (N, P)
    lo: F64  # (N, 2) bounding-box minimum
    hi: F64  # (N, 2) bounding-box maximum
    ends: F64  # (N, 2, 2) first and last point
    # (N,): GEOS's buffer of this element is the textbook one (every point within the radius of an
    # interior point of the line is inside), so it may enter fast proofs. Not so for
    # - a closed line that is no valid ring: GEOS buffers closed lines as rings, and for a degenerate
    #   (self-overlapping) ring it can return a polygon that misses part of the line itself;
    # - a line that reverses direction along itself: at an exactly collinear reversal GEOS joins with a
    #   flat bevel through the tip, even with mitre joins (any other sharp turn gets a mitre, limited
    #   at 5 radii, which covers the round join);
    # - a line with a repeated point (GEOS drops it and sees a turn this test did not).
    trusted: B

    @classmethod
    def from_points(cls, points: F64) -> Elements:
        """``points``: (N, P, 2)."""
        seg = np.diff(points, axis=1)
        a, b = seg[:, :-1], seg[:, 1:]
        dot = (a * b).sum(axis=-1)
        cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
        # Float rounding may blur exact collinearity; any reversal this close to 180 degrees is excluded.
        reversal = (dot < 0.0) & (
            np.abs(cross) <= COLLINEAR_REL_TOL * np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1)
        )
        repeated = (seg == 0.0).all(axis=-1)
        trusted = ~(reversal.any(axis=1) | repeated.any(axis=1))
        closed = np.nonzero((points[:, 0] == points[:, -1]).all(axis=1) & trusted)[0]
        if len(closed):
            trusted[closed] = shapely.is_valid(shapely.polygons(points[closed]))
        x = np.ascontiguousarray(points[:, :, 0])
        y = np.ascontiguousarray(points[:, :, 1])
        ends = points[:, [0, -1], :]
        lo = np.stack([x.min(1), y.min(1)], axis=1) if len(x) else np.zeros((0, 2))
        hi = np.stack([x.max(1), y.max(1)], axis=1) if len(x) else np.zeros((0, 2))
        return cls(x, y, lo, hi, ends, trusted)

    def __len__(self) -> int:
        return len(self.x)

    def linestrings(self, idx: I64) -> NDArray[np.object_]:
        return shapely.linestrings(np.stack([self.x[idx], self.y[idx]], axis=-1))


def _box_distance(x: F64, y: F64, lo: F64, hi: F64) -> F64:
    """Distance of points (k, P) to axis-aligned boxes (k, 2); zero inside."""
    dx = np.maximum(np.maximum(lo[:, :1] - x, x - hi[:, :1]), 0.0)
    dy = np.maximum(np.maximum(lo[:, 1:] - y, y - hi[:, 1:]), 0.0)
    return np.sqrt(dx * dx + dy * dy)


def prune_pairs(pred: Elements, gt: Elements, pi: I64, gi: I64, limit: float) -> B:
    """Pairs whose Chamfer distance may be <= ``limit``.

    Every nearest-point distance is at least the point's distance to the other element's bounding box, so
    the mean of those (and, more coarsely, the gap between the two boxes) is a lower bound of the Chamfer
    distance; a pair is dropped only when the bound exceeds ``limit``.
    """
    gap = np.maximum(np.maximum(gt.lo[gi] - pred.hi[pi], pred.lo[pi] - gt.hi[gi]), 0.0)
    keep = np.hypot(gap[:, 0], gap[:, 1]) <= limit
    cand = np.nonzero(keep)[0]
    for s in range(0, len(cand), BOUND_BATCH_PAIRS):
        k = cand[s : s + BOUND_BATCH_PAIRS]
        p, g = pi[k], gi[k]
        to_gt = _box_distance(pred.x[p], pred.y[p], gt.lo[g], gt.hi[g]).mean(axis=1)
        to_pred = _box_distance(gt.x[g], gt.y[g], pred.lo[p], pred.hi[p]).mean(axis=1)
        keep[k] = (to_gt + to_pred) / 2.0 <= limit
    return keep


def _far_from_ends(x: F64, y: F64, ends: F64, distance: F64 | float) -> B:
    """Points (k, P) farther than ``distance`` (scalar or per point) from both end points (k, 2, 2)."""
    d0 = np.hypot(x - ends[:, :1, 0], y - ends[:, :1, 1])
    d1 = np.hypot(x - ends[:, 1:, 0], y - ends[:, 1:, 1])
    return (d0 > distance) & (d1 > distance)


def _witnesses(own_x: F64, own_y: F64, own_ends: F64, to_other: F64, other_ends: F64) -> B:
    """Pairs (k,) where some point of one polyline provably lies in both buffers.

    A point x whose distance to a line L is d <= radius - margin, and whose distance to each end point of
    L exceeds d + margin, has an interior nearest point on L (also on GEOS's slightly simplified L), so x
    lies in L's rectangle or join: inside the buffer (docs/evaluation.md). A point of the line itself has
    d = 0. ``to_other`` (the nearest resampled point of the other line) bounds d from above.
    """
    m = FAST_BUFFER_MARGIN_M
    ok = (
        (to_other <= BUFFER_RADIUS_M - m)
        & _far_from_ends(own_x, own_y, own_ends, m)
        & _far_from_ends(own_x, own_y, other_ends, to_other + m)
    )
    return np.asarray(ok.any(axis=1), dtype=bool)


def chamfer_pairs(pred: Elements, gt: Elements, pi: I64, gi: I64, limit: float) -> tuple[F64, B]:
    """Exact float64 Chamfer distance of each pair, and a proof flag that the pair's buffers intersect.

    The proof (:func:`_witnesses`) is only attempted for pairs with distance <= ``limit`` (the only ones
    whose eligibility can matter) and never for untrusted elements; ``False`` means "not proven", not
    "disjoint".
    """
    n = len(pi)
    cd = np.empty(n)
    proven = np.zeros(n, dtype=bool)
    for s in range(0, n, CHAMFER_BATCH_PAIRS):
        p, g = pi[s : s + CHAMFER_BATCH_PAIRS], gi[s : s + CHAMFER_BATCH_PAIRS]
        px, py, gx, gy = pred.x[p], pred.y[p], gt.x[g], gt.y[g]
        # Squared distances of the (k, P, P) blocks; sqrt only of the minima (sqrt is monotone, so the
        # minimum distance is bit-identical to the minimum of the square-rooted matrix).
        d2 = px[:, :, None] - gx[:, None, :]
        np.multiply(d2, d2, out=d2)
        dy = py[:, :, None] - gy[:, None, :]
        np.multiply(dy, dy, out=dy)
        d2 += dy
        to_gt = np.sqrt(d2.min(axis=2))  # (k, P): each prediction point to its nearest GT point
        to_pred = np.sqrt(d2.min(axis=1))  # (k, P): each GT point to its nearest prediction point
        block = (to_gt.mean(axis=1) + to_pred.mean(axis=1)) / 2.0
        cd[s : s + len(p)] = block
        sel = np.nonzero(block <= limit)[0]
        if len(sel) == 0:
            continue
        ps, gs = p[sel], g[sel]
        ends_p, ends_g = pred.ends[ps], gt.ends[gs]
        via_pred = _witnesses(px[sel], py[sel], ends_p, to_gt[sel], ends_g)
        via_gt = _witnesses(gx[sel], gy[sel], ends_g, to_pred[sel], ends_p)
        proven[s + sel] = (via_pred | via_gt) & pred.trusted[ps] & gt.trusted[gs]
    return cd, proven


def buffers(elements: Elements, idx: I64) -> NDArray[np.object_]:
    """Shapely buffers (radius 2 m, flat caps, mitre joins) of the resampled polylines ``idx``."""
    # Degenerate rings make GEOS divide by zero internally; its result is still shapely's answer.
    with np.errstate(divide="ignore", invalid="ignore"):
        return shapely.buffer(
            elements.linestrings(idx),
            BUFFER_RADIUS_M,
            cap_style=BUFFER_CAP_STYLE,
            join_style=BUFFER_JOIN_STYLE,
        )


def buffers_intersect(pred: Elements, gt: Elements, pi: I64, gi: I64) -> B:
    """Shapely's answer for each pair, buffering each involved element once."""
    if len(pi) == 0:
        return np.zeros(0, dtype=bool)
    up, inv_p = np.unique(pi, return_inverse=True)
    ug, inv_g = np.unique(gi, return_inverse=True)
    bp, bg = buffers(pred, up), buffers(gt, ug)
    return np.asarray(shapely.intersects(bp[inv_p], bg[inv_g]), dtype=bool)
