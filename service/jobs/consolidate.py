"""``consolidate``: the crowd consensus layer of a region rebuilt from the newest maps of its uploads.

One item (0: the region). The newest map of every upload whose pose lies in the region (optimized if a reencode
job made one, else raw) goes to ``model.priors.consensus`` in a local metric frame; the result replaces the
crowd elements meeting the region in a new version of map source ``crowd`` (layer ``crowd``; the elements
elsewhere are carried over), with provenance in each element's attributes. The version is written and the item
marked done in one unit of work.
"""

from __future__ import annotations

import time
from datetime import UTC, datetime
from typing import Any

import numpy as np
import shapely
from sqlalchemy import Connection

from model.conventions import LAYER_CROWD, RING_CLASSES
from model.geometry import GeoPose, ego_to_wgs84, lines_to_ego
from model.priors.consensus import ConsensusConfig, Observation, consensus
from service.jobs.repository import JobRepository
from service.jobs.service import regions
from service.repositories import Store
from service.settings import Settings
from service.store.geometry import decode_lines
from service.store.records import BBox, NewElement

KIND = "consolidate"
SOURCE = LAYER_CROWD  # the map source holding the layer
REGION_ITEM = 0
_WORLD = BBox(-180.0, -90.0, 180.0, 90.0)


def plan(conn: Connection, jobs: JobRepository, spec: dict[str, Any]) -> list[int]:
    return [REGION_ITEM]


def config(settings: Settings) -> ConsensusConfig:
    return ConsensusConfig(match_m=settings.crowd_match_m, min_vehicles=settings.crowd_min_vehicles,
                           vehicle_weight_cap=settings.crowd_vehicle_weight_cap,
                           half_life_days=settings.crowd_half_life_days)  # fmt: skip


def observations(conn: Connection, store: Store, jobs: JobRepository, box: BBox, origin: GeoPose) -> list[Observation]:
    """The newest map of every upload posed in ``box``, as observations in ``origin``'s ego frame (metres)."""
    ups = jobs.uploads_in(conn, box, None, with_sweep=False)
    meta = {u.pk: u for u in ups}
    obs: list[Observation] = []
    for lo in range(0, len(ups), 500):
        els, _ = store.uploads.served_maps(conn, [u.pk for u in ups[lo : lo + 500]])
        lines = decode_lines([e.wkb for e in els])
        if not lines:
            continue
        ego = lines_to_ego(origin, lines)
        for e, pts in zip(els, ego, strict=True):
            assert e.upload_pk is not None
            u = meta[e.upload_pk]
            obs.append(Observation(e.cls, pts, 1.0 if e.score is None else float(e.score), u.ts.timestamp(),
                                   u.vehicle_id, e.cls in RING_CLASSES))  # fmt: skip
    return obs


def consensus_elements(
    conn: Connection, store: Store, jobs: JobRepository, box: BBox, cfg: ConsensusConfig
) -> list[NewElement]:
    """The region's consensus elements (lon/lat) with provenance attributes."""
    origin = GeoPose((box.minlat + box.maxlat) / 2, (box.minlon + box.maxlon) / 2, 0.0)
    fused = consensus(observations(conn, store, jobs, box, origin), cfg, now=datetime.now(UTC).timestamp())
    out = []
    for el in fused:
        lon, lat = ego_to_wgs84(origin, el.points[:, 0], el.points[:, 1])
        attrs = {"observations": el.observations, "vehicles": el.vehicles,
                 "first_seen": _iso(el.first_seen), "last_seen": _iso(el.last_seen),
                 "mean_score": round(el.mean_score, 5)}  # fmt: skip
        out.append(NewElement(el.cls, np.stack([lon, lat], axis=1), round(el.mean_score, 5), attrs))
    return out


def _iso(ts: float) -> str:
    return datetime.fromtimestamp(ts, UTC).isoformat()


def _meets(e: NewElement, box: BBox) -> bool:
    x0, y0 = e.lonlat.min(axis=0)
    x1, y1 = e.lonlat.max(axis=0)
    return bool(x1 >= box.minlon and x0 <= box.maxlon and y1 >= box.minlat and y0 <= box.maxlat)


def run(conn: Connection, store: Store, jobs: JobRepository, job_id: int, spec: dict[str, Any],
        settings: Settings) -> int:  # fmt: skip
    """Rebuild the region in the caller's unit of work (which also marks the item done); elements written."""
    t0 = time.perf_counter()
    (box,) = regions(spec)
    new = [e for e in consensus_elements(conn, store, jobs, box, config(settings)) if _meets(e, box)]
    kept = []
    for row in store.maps.map_elements(conn, _WORLD, [LAYER_CROWD]):
        ll = np.asarray(shapely.get_coordinates(shapely.from_wkb(row.wkb)))
        e = NewElement(row.cls, ll, row.score, row.attributes)
        if not _meets(e, box):
            kept.append(e)
    store.maps.import_map(conn, SOURCE, LAYER_CROWD, f"job-{job_id}", kept + new)
    jobs.finish_item(conn, job_id, REGION_ITEM, time.perf_counter() - t0)
    return len(new)
