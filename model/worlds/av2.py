"""Argoverse 2 map crops and poses, in both of the dataset's layouts:

- a sensor log: ``<log>/map/log_map_archive_*____<CITY>_city_<n>.json`` (city code in the name) and the ego
  poses ``<log>/city_SE3_egovehicle.feather``;
- a motion-forecasting scenario: ``<scenario>/log_map_archive_<scenario>.json`` (no city in the name) and
  ``<scenario>/scenario_<scenario>.parquet`` (every track at 10 Hz; the city in its ``city`` column; the ego
  vehicle is track ``AV``, the others become the world's ``agents``).

- dividers: lane-segment boundaries whose mark type is painted (not ``NONE``); a boundary shared by two
  neighbouring lanes is taken once; pieces that continue each other with the same mark type are joined;
- boundaries: contours of the union of the drivable areas, without the straight cuts the crop makes along
  its 30 m tiles (those are the end of the data, not a kerb);
- ped crossings: the crossing polygons (edge1, then edge2 reversed);
- lane centerlines: the segment's own ``centerline`` where the map has one (forecasting maps), else the
  midline of the left and right boundaries; with successor ids.

City frames are UTM offsets (ATX 14N; DTW, MIA, PIT 17N; PAO 10N; WDC 18N): city + UTM(city origin) -> WGS84.
Poses: SE(3) -> position -> WGS84; the yaw is the geodesic azimuth of a point 1 m ahead, so the UTM grid
convergence (about 0.6 deg in Pittsburgh) is removed and yaw is ENU with true north.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass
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
from model.worlds.world import AgentTracks, MapWorld, Trajectory, WorldMeta

F64 = NDArray[np.float64]

LICENCE = "CC BY-NC-SA 4.0, (c) 2022 Argo AI, LLC; non-commercial research and evaluation only (Argoverse Terms of Use)"
# City origins (lat, lon) and UTM zones as published with the av2 API (see the data README).
CITY_ORIGINS: dict[str, tuple[float, float, int]] = {
    "ATX": (30.27464237939507, -97.7404457407424, 14),
    "DTW": (42.29993066912924, -83.17555750783717, 17),
    "MIA": (25.77452579915163, -80.19656914449405, 17),
    "PAO": (37.416065, -122.13571963362166, 10),
    "PIT": (40.44177902989321, -80.01294377242584, 17),
    "WDC": (38.889377, -77.0355047439081, 18),
}
# The forecasting parquet's ``city`` column spells the cities out.
FORECASTING_CITIES: dict[str, str] = {
    "austin": "ATX",
    "detroit": "DTW",
    "miami": "MIA",
    "palo-alto": "PAO",
    "pittsburgh": "PIT",
    "washington-dc": "WDC",
}
SENSOR, FORECASTING = "sensor", "forecasting"
EGO_TRACK = "AV"
FORECASTING_STEP_NS = 100_000_000  # the scenarios are sampled at 10 Hz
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
    return np.array([[p["x"], p["y"]] for p in points], dtype=np.float64).reshape(-1, 2)


def av2_layout(folder: Path) -> str | None:
    """``"sensor"`` or ``"forecasting"`` for an AV2 folder, None for any other folder."""
    if any((folder / "map").glob("log_map_archive_*.json")):
        return SENSOR
    if any(folder.glob("log_map_archive_*.json")) and any(folder.glob("scenario_*.parquet")):
        return FORECASTING
    return None


def find_archive(log_dir: Path) -> Path:
    found = sorted((log_dir / "map").glob("log_map_archive_*.json")) or sorted(log_dir.glob("log_map_archive_*.json"))
    if not found:
        raise WorldSourceError(
            f"{log_dir}: not an Argoverse 2 log folder (no map/log_map_archive_*.json) nor a forecasting scenario "
            "folder (no log_map_archive_*.json beside a scenario_*.parquet)"
        )
    return found[0]


def _count(unread: dict[str, int], reason: str, n: int = 1) -> None:
    if n:
        unread[reason] = unread.get(reason, 0) + n


def _dividers(lanes: dict[str, Any], unread: dict[str, int]) -> list[tuple[F64, dict[str, Any]]]:
    seen: set[bytes] = set()
    pieces: list[tuple[F64, str]] = []
    for lane in lanes.values():
        for side in ("left", "right"):
            mark = lane[f"{side}_lane_mark_type"]
            if mark == UNPAINTED:
                _count(unread, "lane boundary marked NONE (unpainted: no divider)")
                continue
            pts = _xy(lane[f"{side}_lane_boundary"])
            if len(pts) < 2:
                _count(unread, "lane boundary with < 2 points")
                continue
            key = line_key(pts)
            if key not in seen:  # a neighbour's shared boundary is the same paint: once
                seen.add(key)
                pieces.append((pts, mark))
    out: list[tuple[F64, dict[str, Any]]] = []
    for mark in sorted({m for _, m in pieces}):
        for line in merge_lines([p for p, m in pieces if m == mark]):
            out.append((line, {"mark_type": mark}))
    return out


def _crossing_ring(c: dict[str, Any]) -> F64 | None:
    e1, e2 = _xy(c["edge1"]), _xy(c["edge2"])
    if len(e1) < 2 or len(e2) < 2:
        return None
    ring = np.concatenate([e1, e2[::-1]])
    if not shapely.Polygon(ring).is_valid:  # edges given in opposite directions
        ring = np.concatenate([e1, e2])
    return orient_ring(ring)


def _grid_to_geo(frame: CityFrame, pos: F64, yaw_grid: F64) -> tuple[F64, F64, F64]:
    """City-frame positions and UTM-grid headings -> (lat, lon, ENU yaw with true north).

    The yaw is the geodesic azimuth of a point 1 m ahead, which removes the UTM grid convergence."""
    ahead = pos + np.stack([np.cos(yaw_grid), np.sin(yaw_grid)], axis=1)
    ll, ll_ahead = frame.to_lonlat(pos), frame.to_lonlat(ahead)
    az, _, _ = _GEOD.inv(ll[:, 0], ll[:, 1], ll_ahead[:, 0], ll_ahead[:, 1])
    yaw = np.arctan2(np.cos(np.radians(az)), np.sin(np.radians(az)))  # azimuth (cw from north) -> ENU
    return ll[:, 1], ll[:, 0], yaw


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
    lat, lon, yaw = _grid_to_geo(frame, np.stack([col["tx_m"], col["ty_m"]], axis=1), yaw_grid)
    order = np.argsort(col["timestamp_ns"], kind="stable")
    return Trajectory(col["timestamp_ns"][order].astype(np.int64), lat[order], lon[order], yaw[order])


_SCENARIO_COLUMNS = ("track_id", "object_type", "timestep", "position_x", "position_y", "heading", "observed")


@dataclass
class Scenario:
    """The parts of a forecasting scenario's parquet the loader uses."""

    city: str  # AV2 city code
    ego: Trajectory
    agents: AgentTracks


def read_scenario(path: Path) -> Scenario:
    """``scenario_*.parquet``: the city, the ``AV`` track as the ego trajectory, every other track as agents.

    Timestamps are ``start_timestamp`` + timestep x 100 ms (the scenarios' 10 Hz)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        t = pq.read_table(path)
        col = {n: t.column(n).to_numpy(zero_copy_only=False) for n in (*_SCENARIO_COLUMNS, "city", "start_timestamp")}
    except (OSError, KeyError, pa.ArrowException) as exc:
        raise WorldSourceError(f"{path}: not a readable AV2 scenario parquet ({exc})") from exc
    cities = sorted({str(c) for c in col["city"]})
    if len(cities) != 1 or cities[0] not in FORECASTING_CITIES:
        raise WorldSourceError(
            f"{path}: city column holds {cities}, expected one of {', '.join(sorted(FORECASTING_CITIES))}"
        )
    frame = CityFrame(FORECASTING_CITIES[cities[0]])
    start_ns = np.round(col["start_timestamp"].astype(np.float64)).astype(np.int64)
    stamps = start_ns + col["timestep"].astype(np.int64) * FORECASTING_STEP_NS
    track = col["track_id"].astype(str)
    order = np.lexsort((track, stamps))  # by time, then track
    pos = np.stack([col["position_x"], col["position_y"]], axis=1).astype(np.float64)[order]
    lat, lon, yaw = _grid_to_geo(frame, pos, col["heading"].astype(np.float64)[order])
    track, stamps = track[order], stamps[order]
    is_ego = track == EGO_TRACK
    if not is_ego.any():
        raise WorldSourceError(f"{path}: no ego track {EGO_TRACK!r}")
    ego = Trajectory(stamps[is_ego], lat[is_ego], lon[is_ego], yaw[is_ego])
    other = ~is_ego
    agents = AgentTracks(
        track[other], col["object_type"].astype(str)[order][other], stamps[other],
        lat[other], lon[other], yaw[other], col["observed"].astype(bool)[order][other],
    )  # fmt: skip
    return Scenario(frame.city, ego, agents)


def av2_records(
    archive: Path, city: str | None = None, unread: dict[str, int] | None = None
) -> tuple[list[MapElementRecord], CityFrame]:
    """Records of a map archive. The city comes from the file name (sensor logs) or ``city`` (forecasting);
    what cannot be read is counted in ``unread`` per reason."""
    unread = {} if unread is None else unread
    m = _ARCHIVE_RE.search(archive.name)
    if m:
        city = m.group(1)
    elif city is None:
        raise WorldSourceError(f"{archive.name}: unexpected AV2 archive name (no city code) and no city given")
    frame = CityFrame(city)
    try:
        data = json.loads(archive.read_text())
        lanes: dict[str, Any] = data["lane_segments"]
        crossings = list(data["pedestrian_crossings"].values())
        areas = [_xy(a["area_boundary"]) for a in data["drivable_areas"].values()]
    except (ValueError, KeyError, TypeError) as exc:
        raise WorldSourceError(f"{archive}: not a readable AV2 map archive ({exc})") from exc
    known = {"drivable_areas", "lane_segments", "pedestrian_crossings"}
    for k in sorted(set(data) - known):
        _count(unread, f"unknown top-level key {k!r}", len(data[k]) if isinstance(data[k], (list, dict)) else 1)

    items: list[tuple[str, F64, dict[str, Any]]] = []
    for c in crossings:
        ring = _crossing_ring(c)
        if ring is None:
            _count(unread, "ped crossing edge with < 2 points")
            continue
        items.append((PED_CROSSING, ring, {"id": int(c["id"])}))
    items.extend((DIVIDER, line, attrs) for line, attrs in _dividers(lanes, unread))
    _count(unread, "drivable area with < 3 points", sum(len(a) < 3 for a in areas))
    for ring in union_contours([shapely.Polygon(a) for a in areas if len(a) >= 3]):
        items.extend((BOUNDARY, line, {}) for line in split_at_crop_edges(ring, CROP_TILE_M))
    for lane in lanes.values():
        left, right = _xy(lane["left_lane_boundary"]), _xy(lane["right_lane_boundary"])
        given = _xy(lane["centerline"]) if "centerline" in lane else np.empty((0, 2))
        if len(given) < 2 and (len(left) < 2 or len(right) < 2):
            _count(unread, "lane segment without a centerline or two bounds")
            continue
        succ = [int(s) for s in lane.get("successors", []) if str(s) in lanes]
        attrs = {
            "lane_id": int(lane["id"]),
            "successors": succ,
            "lane_type": lane.get("lane_type"),
            "is_intersection": bool(lane.get("is_intersection", False)),
        }
        items.append((CENTERLINE, given if len(given) >= 2 else midline(left, right), attrs))
    lonlats = [frame.to_lonlat(xy) for _, xy, _ in items]
    records = []
    for (cls, _, attrs), ll in zip(items, lonlats, strict=True):
        if cls == PED_CROSSING:
            ll[-1] = ll[0]  # keep the ring exactly closed after the projection
        records.append(MapElementRecord(LAYER_HD, cls, ll, attrs))
    return records, frame


def load_av2(log_dir: str | Path) -> MapWorld:
    """An AV2 folder of either layout (module docstring). Forecasting folders also give ``world.agents``."""
    log_dir = Path(log_dir)
    archive = find_archive(log_dir)
    layout = av2_layout(log_dir)
    unread: dict[str, int] = {}
    scenario: Scenario | None = None
    if layout == FORECASTING:
        parquets = sorted(log_dir.glob("scenario_*.parquet"))
        scenario = read_scenario(parquets[0])
        records, frame = av2_records(archive, scenario.city, unread)
        version = f"{frame.city}_forecasting"
    else:
        records, frame = av2_records(archive, unread=unread)
        m = _ARCHIVE_RE.search(archive.name)
        assert m is not None
        version = f"{m.group(1)}_city_{m.group(2)}"
    digest = hashlib.sha256(archive.read_bytes()).hexdigest()[:12]
    meta = WorldMeta(
        name=log_dir.name[:64],
        source="av2",
        licence=LICENCE,
        version=f"{version}-{digest}",
        skipped=tuple(sorted(unread.items())),
        notes=(f"AV2 {layout or SENSOR} layout, city {frame.city}",),
    )
    if scenario is not None:
        return MapWorld.from_records(records, meta, trajectory=scenario.ego, agents=scenario.agents)
    return MapWorld.from_records(records, meta, trajectory=load_poses(log_dir, frame))
