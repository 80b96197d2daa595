"""Argoverse 2 map crops (log_map_archive_*.json) and ego poses (city_SE3_egovehicle.feather).

- dividers: lane-segment boundaries whose mark type is painted (not ``NONE``); a boundary shared by two
  neighbouring lanes is taken once; pieces that continue each other with the same mark type are joined;
- boundaries: contours of the union of the drivable areas, without the straight cuts the crop makes along
  its 30 m tiles (those are the end of the data, not a kerb);
- ped crossings: the crossing polygons (edge1, then edge2 reversed);
- lane centerlines: midline of the left and right boundaries, with successor ids.

City frames are UTM offsets (PIT, MIA: zone 17N; ATX: 14N): city + UTM(city origin) -> WGS84 with pyproj.
Poses: SE(3) -> position -> WGS84; the yaw is the geodesic azimuth of a point 1 m ahead, so the UTM grid
convergence (about 0.6 deg in Pittsburgh) is removed and yaw is ENU with true north.
"""

from __future__ import annotations

import hashlib
import json
import re
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray
from pyproj import Geod, Transformer

from model.conventions import BOUNDARY, CENTERLINE, DIVIDER, LAYER_HD, PED_CROSSING
from model.worlds.errors import WorldSourceError
from model.worlds.geom import line_key, merge_lines, midline, orient_ring, split_at_crop_edges, union_contours
from model.worlds.records import MapElementRecord
from model.worlds.world import MapWorld, Trajectory, WorldMeta

F64 = NDArray[np.float64]

LICENCE = "CC BY-NC-SA 4.0, (c) 2022 Argo AI, LLC; non-commercial research and evaluation only (Argoverse Terms of Use)"
# City origins (lat, lon) and UTM zones as published with the av2 API (see the data README).
CITY_ORIGINS: dict[str, tuple[float, float, int]] = {
    "PIT": (40.44177902989321, -80.01294377242584, 17),
    "MIA": (25.77452579915163, -80.19656914449405, 17),
    "ATX": (30.27464237939507, -97.7404457407424, 14),
}
CROP_TILE_M = 30.0
UNPAINTED = "NONE"
_ARCHIVE_RE = re.compile(r"log_map_archive_.*____([A-Z]{3})_city_(\d+)\.json$")
_GEOD = Geod(ellps="WGS84")


@lru_cache(maxsize=4)
def _utm(zone: int) -> tuple[Transformer, Transformer]:
    crs = f"EPSG:{32600 + zone}"
    return (
        Transformer.from_crs(crs, "EPSG:4326", always_xy=True),
        Transformer.from_crs("EPSG:4326", crs, always_xy=True),
    )


class CityFrame:
    """AV2 city frame <-> WGS84 (city = UTM - UTM(city origin))."""

    def __init__(self, city: str) -> None:
        if city not in CITY_ORIGINS:
            raise WorldSourceError(f"unknown AV2 city {city!r} (known: {', '.join(sorted(CITY_ORIGINS))})")
        lat, lon, zone = CITY_ORIGINS[city]
        self.city = city
        self._to_geo, to_utm = _utm(zone)
        e, n = to_utm.transform(lon, lat)
        self.offset = np.array([e, n])

    def to_lonlat(self, xy: F64) -> F64:
        xy = np.asarray(xy, dtype=np.float64)
        lon, lat = self._to_geo.transform(xy[:, 0] + self.offset[0], xy[:, 1] + self.offset[1])
        return np.stack([np.asarray(lon), np.asarray(lat)], axis=1)


def _xy(points: list[dict[str, float]]) -> F64:
    return np.array([[p["x"], p["y"]] for p in points], dtype=np.float64)


def find_archive(log_dir: Path) -> Path:
    found = sorted((log_dir / "map").glob("log_map_archive_*.json"))
    if not found:
        raise WorldSourceError(f"{log_dir}: not an Argoverse 2 log folder (no map/log_map_archive_*.json)")
    return found[0]


def _dividers(lanes: dict[str, Any]) -> list[tuple[F64, dict[str, Any]]]:
    seen: set[bytes] = set()
    pieces: list[tuple[F64, str]] = []
    for lane in lanes.values():
        for side in ("left", "right"):
            mark = lane[f"{side}_lane_mark_type"]
            if mark == UNPAINTED:
                continue
            pts = _xy(lane[f"{side}_lane_boundary"])
            key = line_key(pts)
            if key not in seen:  # a neighbour's shared boundary is the same paint: once
                seen.add(key)
                pieces.append((pts, mark))
    out: list[tuple[F64, dict[str, Any]]] = []
    for mark in sorted({m for _, m in pieces}):
        for line in merge_lines([p for p, m in pieces if m == mark]):
            out.append((line, {"mark_type": mark}))
    return out


def _crossing_ring(c: dict[str, Any]) -> F64:
    e1, e2 = _xy(c["edge1"]), _xy(c["edge2"])
    ring = np.concatenate([e1, e2[::-1]])
    if not shapely.Polygon(ring).is_valid:  # edges given in opposite directions
        ring = np.concatenate([e1, e2])
    return orient_ring(ring)


def load_poses(log_dir: Path, frame: CityFrame) -> Trajectory | None:
    path = log_dir / "city_SE3_egovehicle.feather"
    if not path.exists():
        return None
    import pyarrow.feather as feather

    t = feather.read_table(path)
    col = {n: t.column(n).to_numpy() for n in ("timestamp_ns", "qw", "qx", "qy", "qz", "tx_m", "ty_m")}
    qw, qx, qy, qz = col["qw"], col["qx"], col["qy"], col["qz"]
    # Heading of the body x axis in the city (UTM grid) frame: first column of the rotation matrix.
    yaw_grid = np.arctan2(2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qy * qy + qz * qz))
    pos = np.stack([col["tx_m"], col["ty_m"]], axis=1)
    ahead = pos + np.stack([np.cos(yaw_grid), np.sin(yaw_grid)], axis=1)
    ll, ll_ahead = frame.to_lonlat(pos), frame.to_lonlat(ahead)
    az, _, _ = _GEOD.inv(ll[:, 0], ll[:, 1], ll_ahead[:, 0], ll_ahead[:, 1])
    yaw = np.arctan2(np.cos(np.radians(az)), np.sin(np.radians(az)))  # azimuth (cw from north) -> ENU
    order = np.argsort(col["timestamp_ns"], kind="stable")
    return Trajectory(col["timestamp_ns"][order].astype(np.int64), ll[order, 1], ll[order, 0], yaw[order])


def av2_records(archive: Path) -> tuple[list[MapElementRecord], CityFrame]:
    m = _ARCHIVE_RE.search(archive.name)
    if not m:
        raise WorldSourceError(f"{archive.name}: unexpected AV2 archive name (no city code)")
    frame = CityFrame(m.group(1))
    try:
        data = json.loads(archive.read_text())
        lanes: dict[str, Any] = data["lane_segments"]
        crossings = list(data["pedestrian_crossings"].values())
        areas = [_xy(a["area_boundary"]) for a in data["drivable_areas"].values()]
    except (ValueError, KeyError, TypeError) as exc:
        raise WorldSourceError(f"{archive}: not a readable AV2 map archive ({exc})") from exc

    items: list[tuple[str, F64, dict[str, Any]]] = []
    for c in crossings:
        items.append((PED_CROSSING, _crossing_ring(c), {"id": int(c["id"])}))
    items.extend((DIVIDER, line, attrs) for line, attrs in _dividers(lanes))
    for ring in union_contours([shapely.Polygon(a) for a in areas if len(a) >= 3]):
        items.extend((BOUNDARY, line, {}) for line in split_at_crop_edges(ring, CROP_TILE_M))
    for lane in lanes.values():
        left, right = _xy(lane["left_lane_boundary"]), _xy(lane["right_lane_boundary"])
        succ = [int(s) for s in lane.get("successors", []) if str(s) in lanes]
        attrs = {
            "lane_id": int(lane["id"]),
            "successors": succ,
            "lane_type": lane.get("lane_type"),
            "is_intersection": bool(lane.get("is_intersection", False)),
        }
        items.append((CENTERLINE, midline(left, right), attrs))
    lonlats = [frame.to_lonlat(xy) for _, xy, _ in items]
    records = []
    for (cls, _, attrs), ll in zip(items, lonlats, strict=True):
        if cls == PED_CROSSING:
            ll[-1] = ll[0]  # keep the ring exactly closed after the projection
        records.append(MapElementRecord(LAYER_HD, cls, ll, attrs))
    return records, frame


def load_av2(log_dir: str | Path) -> MapWorld:
    """An AV2 log folder (``map/log_map_archive_*.json`` and, if present, ``city_SE3_egovehicle.feather``)."""
    log_dir = Path(log_dir)
    archive = find_archive(log_dir)
    records, frame = av2_records(archive)
    m = _ARCHIVE_RE.search(archive.name)
    assert m is not None
    digest = hashlib.sha256(archive.read_bytes()).hexdigest()[:12]
    meta = WorldMeta(
        name=log_dir.name[:64],
        source="av2",
        licence=LICENCE,
        version=f"{m.group(1)}_city_{m.group(2)}-{digest}",
    )
    return MapWorld.from_records(records, meta, trajectory=load_poses(log_dir, frame))
