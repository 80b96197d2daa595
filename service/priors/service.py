"""Fused priors for a pose: SD + latest HD map versions + nearby earlier uploads, all in the query's ego frame."""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
from sqlalchemy import Connection

from model.conventions import LAYER_HD, LAYER_LOCAL, LAYER_SD, RING_CLASSES, Window
from model.geometry import Pose, clip_elements, lonlat_bbox_of_window, wgs84_to_ego
from model.geometry.frames import metres_to_degrees_lat, metres_to_degrees_lon
from model.geometry.resample import resample_polylines
from model.priorbench import retrieval
from service.repositories import Store
from service.store import BBox, UploadRow
from service.store.geometry import decode_lines

# Coordinates are served to the millimetre.
_DECIMALS = 3


@dataclass(frozen=True)
class PriorQuery:
    pose: Pose
    window: Window
    layers: frozenset[str]
    points: int
    search_radius_m: float
    max_local: int
    trip_id: str | None
    max_age_s: float | None


def _to_ego(pose: Pose, lonlats: list[np.ndarray]) -> list[np.ndarray]:
    if not lonlats:
        return []
    flat = np.concatenate(lonlats)
    x, y = wgs84_to_ego(pose, flat[:, 0], flat[:, 1])
    return np.split(np.stack([x, y], axis=1), np.cumsum([len(a) for a in lonlats])[:-1])


def rank_local(
    pose: Pose, others: list[UploadRow], same: list[UploadRow], radius_m: float, max_local: int
) -> list[tuple[UploadRow, float]]:
    """The paper's retrieval (``model.priorbench.retrieval.rank_local``, the one implementation): other trips
    nearest first, then the same trip latest first, within the radius; ties by primary key."""
    cands = others + same
    if not cands:
        return []
    x, y = wgs84_to_ego(pose, [u.lon for u in cands], [u.lat for u in cands])
    ranked = retrieval.rank_local(
        (0.0, 0.0),
        same[0].trip_id if same else None,
        np.stack([x, y], axis=1),
        [u.trip_id for u in cands],
        [u.ts.timestamp() for u in cands],
        radius_m=radius_m,
        max_maps=max_local,
        tiebreak=[u.pk for u in cands],
    )
    return [(cands[i], float(d)) for i, d in zip(ranked.index, ranked.distance, strict=True)]


def fused_priors(conn: Connection, store: Store, q: PriorQuery) -> dict[str, Any]:
    now = datetime.now(UTC)
    pose, window = q.pose, q.window
    layers: dict[str, list[Any]] = {name: [] for name in (LAYER_SD, LAYER_HD, LAYER_LOCAL) if name in q.layers}

    map_layers = [name for name in (LAYER_SD, LAYER_HD) if name in q.layers]
    map_rows = (
        store.maps.map_elements(conn, BBox(*lonlat_bbox_of_window(pose, window)), map_layers) if map_layers else []
    )

    picked: list[tuple[UploadRow, float]] = []
    local_rows = []
    if LAYER_LOCAL in q.layers and q.max_local > 0:
        r = q.search_radius_m * 1.01 + 0.01
        dlat = metres_to_degrees_lat(r)
        dlon = metres_to_degrees_lon(r, pose.lat)
        box = BBox(pose.lon - dlon, pose.lat - dlat, pose.lon + dlon, pose.lat + dlat)
        min_ts = now - timedelta(seconds=q.max_age_s) if q.max_age_s is not None else None
        lon_scale = math.cos(math.radians(pose.lat))
        others, same = store.uploads.nearby_uploads(
            conn, box, pose.lon, pose.lat, lon_scale, q.trip_id, min_ts, limit=2 * q.max_local + 4
        )
        picked = rank_local(pose, others, same, q.search_radius_m, q.max_local)
        local_rows = store.uploads.upload_elements(conn, [u.pk for u, _ in picked])

    rows = list(map_rows) + list(local_rows)
    ego = _to_ego(pose, decode_lines([r.wkb for r in rows]))
    clipped = clip_elements(ego, [r.cls in RING_CLASSES for r in rows], window)

    owners = [row for row, parts in zip(rows, clipped, strict=True) for _ in parts]
    # Kept as numpy: orjson serializes (contiguous) arrays natively, far faster than lists of floats.
    resampled = np.round(resample_polylines([p for parts in clipped for p in parts], q.points), _DECIMALS)
    by_upload: dict[int, list[dict[str, Any]]] = {u.pk: [] for u, _ in picked}
    for row, pts in zip(owners, resampled, strict=True):
        if row.upload_pk is not None:
            by_upload[row.upload_pk].append({"class": row.cls, "points": pts, "score": row.score})
        else:
            el: dict[str, Any] = {"class": row.cls, "points": pts, "source": row.source, "version": row.version}
            if row.attributes:
                el["attributes"] = row.attributes
            layers[row.layer].append(el)
    if LAYER_LOCAL in layers:
        layers[LAYER_LOCAL] = [
            {
                "upload_id": u.upload_id, "vehicle_id": u.vehicle_id, "trip_id": u.trip_id, "model": u.model,
                "distance_m": round(d, _DECIMALS), "age_s": round((now - u.ts).total_seconds(), 3),
                "elements": by_upload[u.pk],
            }
            for u, d in picked
        ]  # fmt: skip
    return {
        "pose": {"lat": pose.lat, "lon": pose.lon, "yaw": pose.yaw},
        "frame": {
            "x": "forward",
            "y": "left",
            "range_x": window.range_x,
            "range_y": window.range_y,
            "points": q.points,
        },  # fmt: skip
        "layers": layers,
    }
