"""PriorBench's retrieval keys: for every frame of a build, the frames whose maps it retrieves, by the one
ranking of :func:`model.priors.retrieval.rank_local` (the paper's rules; see that module)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from model.geometry.frames import GeoPose, wgs84_to_ecef, wgs84_to_ego
from model.priors.retrieval import RetrievalConfig, rank_local

F64 = NDArray[np.float64]


def retrieval_keys(
    xy: ArrayLike, trips: Sequence[str], times: ArrayLike, config: RetrievalConfig | None = None
) -> list[NDArray[np.intp]]:
    """For every frame of a set (world-frame positions, trip ids, times), the frames whose maps it retrieves,
    in order: :func:`rank_local` with the frame as the query (its own time bounds its own trip)."""
    from scipy.spatial import cKDTree

    cfg = config or RetrievalConfig()
    pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    t = np.asarray(times, dtype=np.float64)
    tr = np.asarray(trips, dtype=object)
    tree = cKDTree(pts)
    out = []
    for q, cands in enumerate(tree.query_ball_point(pts, cfg.radius_m * (1 + 1e-9) + 1e-9)):
        c = np.asarray(sorted(cands), dtype=np.intp)
        c = c[c != q]
        r = rank_local(pts[q], str(tr[q]), pts[c], tr[c], t[c], query_time=float(t[q]), radius_m=cfg.radius_m,
                       max_maps=cfg.max_maps, causal=cfg.causal)  # fmt: skip
        out.append(c[r.index])
    return out


def retrieval_keys_wgs84(
    lat: ArrayLike, lon: ArrayLike, trips: Sequence[str], times: ArrayLike, config: RetrievalConfig | None = None
) -> tuple[list[NDArray[np.intp]], list[F64]]:
    """:func:`retrieval_keys` for frames given in WGS84 (any number of worlds: two maps of one place find each
    other's frames). Candidates come from an ECEF ball; distances are taken in the query's ENU plane, as the
    service does. Returns the keys and their distances (metres) per frame."""
    from scipy.spatial import cKDTree

    cfg = config or RetrievalConfig()
    la, lo = np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)
    t = np.asarray(times, dtype=np.float64)
    tr = np.asarray(trips, dtype=object)
    # The ECEF chord is shorter than the ground distance by ~d^3 / (24 R^2): nothing at 5 m; pad by 1 cm.
    balls = cKDTree(wgs84_to_ecef(lo, la)).query_ball_point(wgs84_to_ecef(lo, la), cfg.radius_m + 0.01)
    keys: list[NDArray[np.intp]] = []
    dists: list[F64] = []
    for q, cands in enumerate(balls):
        c = np.asarray(sorted(cands), dtype=np.intp)
        c = c[c != q]
        if not len(c):
            keys.append(c)
            dists.append(np.zeros(0))
            continue
        x, y = wgs84_to_ego(GeoPose(float(la[q]), float(lo[q])), lo[c], la[c])
        r = rank_local((0.0, 0.0), str(tr[q]), np.stack([x, y], axis=1), tr[c], t[c], query_time=float(t[q]),
                       radius_m=cfg.radius_m, max_maps=cfg.max_maps, causal=cfg.causal)  # fmt: skip
        keys.append(c[r.index])
        dists.append(r.distance)
    return keys, dists
