"""Crowd consensus: many vehicles' maps of a place fused into one map, with provenance.

Observations (elements of vehicles' maps, in one metric frame) are clustered per class, greedily in order of
weight: an observation joins the cluster whose seed is nearest by Chamfer distance if that is under
``match_m``, else it seeds a new cluster. A cluster's geometry is the weighted mean of its members' points after
aligning each to the seed (direction; for rings also the starting vertex). Weights are score x recency
(halved every ``half_life_days`` before ``now``); inside a cluster each vehicle's observations
are first averaged into one, whose weight is capped at ``vehicle_weight_cap``, so a vehicle that uploads the same
place a hundred times counts as one vehicle. A cluster is kept only when ``min_vehicles`` distinct vehicles saw
it: one vehicle alone cannot add an element, and (being capped) can barely move one.

Pure numpy / scipy: the service's ``consolidate`` job (service/jobs/consolidate.py) reads the maps from the store
and writes the result as the ``crowd`` layer.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from model.conventions import NUM_POINTS, SECONDS_PER_DAY
from model.geometry.resample import resample_polylines


@dataclass(frozen=True)
class ConsensusConfig:
    match_m: float = 1.5  # Chamfer distance (mean of both directions' mean nearest-point distances) to match
    min_vehicles: int = 2  # distinct vehicles an element needs
    vehicle_weight_cap: float = 1.0  # at most one fresh, fully confident observation's weight per vehicle
    half_life_days: float = 30.0  # recency: an observation this much older than the newest weighs half
    points: int = NUM_POINTS


@dataclass(frozen=True)
class Observation:
    cls: str
    points: NDArray[np.float64]  # (N, 2) metres in the caller's metric frame
    score: float
    ts: float  # seconds (epoch)
    vehicle: str
    ring: bool = False  # a closed ring (first point == last)


@dataclass(frozen=True)
class ConsensusElement:
    cls: str
    points: NDArray[np.float64]  # (P, 2) metres
    observations: int
    vehicles: int
    first_seen: float  # seconds (epoch)
    last_seen: float
    mean_score: float


def chamfer(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Symmetric Chamfer distance of one (P, 2) line ``a`` to each of (K, P, 2) lines ``b``: (K,)."""
    d = np.linalg.norm(b[:, :, None, :] - a[None, None, :, :], axis=-1)  # (K, P, P)
    return 0.5 * (d.min(axis=2).mean(axis=1) + d.min(axis=1).mean(axis=1))


def _variants(pts: NDArray[np.float64], ring: bool) -> NDArray[np.float64]:
    """The same line as (V, P, 2) point orders a fusion may pair with a seed: both directions; rings also every
    starting vertex (the closing point dropped before the roll and restored after)."""
    if not ring:
        return np.stack([pts, pts[::-1]])
    open_ = pts[:-1]
    rolls = [np.roll(o, -k, axis=0) for o in (open_, open_[::-1]) for k in range(len(open_))]
    return np.stack([np.concatenate([r, r[:1]]) for r in rolls])


def _align(pts: NDArray[np.float64], seed: NDArray[np.float64], ring: bool) -> NDArray[np.float64]:
    v = _variants(pts, ring)
    return v[int(np.argmin(np.linalg.norm(v - seed[None], axis=-1).mean(axis=1)))]  # type: ignore[no-any-return]


def consensus(
    observations: list[Observation], cfg: ConsensusConfig | None = None, now: float | None = None
) -> list[ConsensusElement]:
    """The consensus map of ``observations`` (deterministic for a given input order). Recency is measured back
    from ``now`` (seconds; default: the newest observation; the service passes its clock, so that no vehicle's
    timestamps move everyone's weights); observations after ``now`` weigh as fresh ones."""
    cfg = cfg or ConsensusConfig()
    if not observations:
        return []
    pts = resample_polylines([o.points for o in observations], cfg.points).reshape(len(observations), cfg.points, 2)
    ref = max(o.ts for o in observations) if now is None else now
    age_days = np.array([max(ref - o.ts, 0.0) / SECONDS_PER_DAY for o in observations])
    weight = np.array([max(o.score, 1e-6) for o in observations]) * 0.5 ** (age_days / cfg.half_life_days)
    out: list[ConsensusElement] = []
    by_cls: dict[str, list[int]] = defaultdict(list)
    for i, o in enumerate(observations):
        by_cls[o.cls].append(i)
    for cls in sorted(by_cls):
        idx = np.array(by_cls[cls])
        idx = idx[np.argsort(-weight[idx], kind="stable")]  # heaviest first: the seeds
        out += _cluster_class(cls, idx, pts, weight, observations, cfg)
    return out


def _cluster_class(
    cls: str,
    idx: NDArray[np.intp],
    pts: NDArray[np.float64],
    weight: NDArray[np.float64],
    obs: list[Observation],
    cfg: ConsensusConfig,
) -> list[ConsensusElement]:
    centres = pts[idx].mean(axis=1)  # (n, 2)
    # Chamfer <= match_m needs the centres within match_m + the lines' extent; bound by a KD-tree over centres.
    half_len = np.linalg.norm(pts[idx] - centres[:, None], axis=-1).max(axis=1)  # (n,)
    tree = cKDTree(centres)
    reach = 2.0 * float(half_len.max()) + 2.0 * cfg.match_m
    seed_of = np.full(len(idx), -1, np.intp)  # position (in idx) of each observation's cluster seed
    seeds: list[int] = []
    seed_set: set[int] = set()
    for k in range(len(idx)):
        if seed_of[k] >= 0:
            continue
        seed_of[k] = k
        seeds.append(k)
        seed_set.add(k)
        near = np.array([j for j in tree.query_ball_point(centres[k], reach) if seed_of[j] < 0], np.intp)
        if not len(near):
            continue
        d = chamfer(pts[idx[k]], pts[idx[near]])
        # Greedy by weight: the heaviest seed within reach takes an observation (not the nearest of all seeds).
        seed_of[near[d <= cfg.match_m]] = k
    members: dict[int, list[int]] = defaultdict(list)
    for k, sk in enumerate(seed_of.tolist()):
        members[sk].append(k)
    out: list[ConsensusElement] = []
    for s in seeds:
        m = [int(idx[k]) for k in members[s]]
        vehicles = sorted({obs[i].vehicle for i in m})
        if len(vehicles) < cfg.min_vehicles:
            continue
        seed_pts = pts[idx[s]]
        ring = obs[int(idx[s])].ring
        fused_parts, fused_w = [], []
        for v in vehicles:
            mine = [i for i in m if obs[i].vehicle == v]
            w = weight[mine]
            aligned = np.stack([_align(pts[i], seed_pts, ring) for i in mine])  # (k, P, 2)
            fused_parts.append((w[:, None, None] * aligned).sum(axis=0) / w.sum())
            fused_w.append(min(float(w.sum()), cfg.vehicle_weight_cap))
        wv = np.array(fused_w)
        geom = (wv[:, None, None] * np.stack(fused_parts)).sum(axis=0) / wv.sum()
        if ring:
            geom[-1] = geom[0]
        ts = [obs[i].ts for i in m]
        out.append(ConsensusElement(cls, geom, len(m), len(vehicles), min(ts), max(ts),
                                    float(np.mean([obs[i].score for i in m]))))  # fmt: skip
    return out
