"""Online local prior retrieval, the paper's rules, in ONE implementation (PriorBench's retrieval keys and the
service's ``rank_uploads`` both call it).

Candidates are maps predicted on earlier drives, each with the pose it was predicted at (a position in one
metric frame), its trip and its time. :func:`rank_local` picks, for a query pose:

1. candidates whose position lies within ``radius_m`` of the query (inclusive; the paper's best: 5 m);
2. first those of other trips, nearest first;
3. then those of the query's own trip, latest first (with a query time: only strictly earlier ones);
4. at most ``max_maps`` (the paper: 3-5 maps work best).

Ties are broken by ``tiebreak`` (ascending among other trips, descending within the own trip, as the service
orders by primary key) and then by candidate index. The official code (MIV-XJTU/PriorDrive) differs in two
ways (docs/priorbench.md): it orders the own trip farthest first, and it uses the stored maps in their
own ego frame without a transform; here a retrieved map is carried into the query's ego frame
(:func:`to_query_frame`, :func:`to_query_frame_wgs84`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from model.conventions import LOCAL_MAX_MAPS, LOCAL_SEARCH_RADIUS_M
from model.geometry.frames import GeoPose, ego_to_ego

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class RetrievalConfig:
    radius_m: float = LOCAL_SEARCH_RADIUS_M  # 5 m
    max_maps: int = LOCAL_MAX_MAPS  # 5
    causal: bool = False  # True: other trips' maps too must be strictly older than the query


@dataclass(frozen=True)
class Ranked:
    index: NDArray[np.intp]  # candidate indices, in retrieval order
    distance: F64  # their distances from the query (metres)


def rank_local(
    query_xy: ArrayLike,
    query_trip: str | None,
    cand_xy: ArrayLike,
    cand_trip: Sequence[str] | NDArray[np.object_],
    cand_time: ArrayLike,
    *,
    query_time: float | None = None,
    radius_m: float = LOCAL_SEARCH_RADIUS_M,
    max_maps: int = LOCAL_MAX_MAPS,
    causal: bool = False,
    tiebreak: ArrayLike | None = None,
) -> Ranked:
    """The paper's local-prior retrieval over candidate arrays (see the module docstring).

    ``query_xy`` (2,) and ``cand_xy`` (N, 2) in one metric frame (world metres, or the query's ego frame with
    the query at the origin); ``cand_time`` (N,) in any one unit (seconds), as ``query_time``. A
    ``query_trip`` of None makes every candidate another trip's. ``causal`` also restricts other trips to
    candidates older than ``query_time``.
    """
    xy = np.asarray(cand_xy, dtype=np.float64).reshape(-1, 2)
    n = len(xy)
    if n == 0 or max_maps <= 0:
        return Ranked(np.zeros(0, np.intp), np.zeros(0))
    t = np.asarray(cand_time, dtype=np.float64).reshape(n)
    trips = np.asarray(cand_trip, dtype=object).reshape(n)
    tb = np.arange(n, dtype=np.float64) if tiebreak is None else np.asarray(tiebreak, dtype=np.float64)
    dist = np.hypot(*(xy - np.asarray(query_xy, dtype=np.float64).reshape(2)).T)
    near = dist <= radius_m
    same = (trips == query_trip) if query_trip is not None else np.zeros(n, dtype=bool)
    earlier = t < query_time if query_time is not None else np.ones(n, dtype=bool)
    other = near & ~same & (earlier if causal else True)
    own = near & same & earlier
    idx = np.arange(n)
    o = np.flatnonzero(other)
    o = o[np.lexsort((idx[o], tb[o], dist[o]))]  # nearest first, then tiebreak, then index
    s = np.flatnonzero(own)
    s = s[np.lexsort((-idx[s], -tb[s], -t[s]))]  # latest first, then the larger tiebreak
    picked = np.concatenate([o, s])[:max_maps].astype(np.intp)
    return Ranked(picked, dist[picked])


def to_query_frame(points: ArrayLike, src: tuple[float, float, float], dst: tuple[float, float, float]) -> F64:
    """Points (..., 2) in the ego frame of world pose ``src`` (x, y, yaw in one world tangent plane, as
    ``MapWorld.pose_to_world`` gives) -> the ego frame of ``dst``: a 2-D rigid transform."""
    p = np.asarray(points, dtype=np.float64)
    (sx, sy, syaw), (dx, dy, dyaw) = src, dst
    cs, ss = math.cos(syaw), math.sin(syaw)
    wx = sx + cs * p[..., 0] - ss * p[..., 1]
    wy = sy + ss * p[..., 0] + cs * p[..., 1]
    cd, sd = math.cos(dyaw), math.sin(dyaw)
    ex, ey = wx - dx, wy - dy
    return np.stack([cd * ex + sd * ey, -sd * ex + cd * ey], axis=-1)


def to_query_frame_wgs84(points: ArrayLike, src: GeoPose, dst: GeoPose) -> F64:
    """The same for WGS84 poses, through ``model.geometry.frames.ego_to_ego`` (what the service does)."""
    p = np.asarray(points, dtype=np.float64)
    x, y = ego_to_ego(src, dst, p[..., 0], p[..., 1])
    return np.stack([x, y], axis=-1)
