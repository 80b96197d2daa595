"""MapWorld: the HD and SD elements of one map in one metric frame with a WGS84 georeference.

The metric frame is the East-North-Up tangent plane at the world origin, i.e. the ego frame of
``GeoPose(origin_lat, origin_lon, yaw=0)`` in ``model.geometry.frames`` (x true east, y true north, metres), so
lon/lat <-> world metres go through exactly the same conversion as everything else in the project.
Each element keeps its lon/lat as read (the canonical form, written to the store) and its world metres.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray
from pyproj import Geod

from model.conventions import LAYER_HD, LAYER_SD, RING_CLASSES
from model.geometry.frames import GeoPose, ego_to_wgs84, lines_to_ego, lines_to_wgs84, wgs84_to_ego
from model.geometry.resample import polyline_length
from model.worlds.records import MapElementRecord

F64 = NDArray[np.float64]

# Long elements are indexed in pieces of about this length, so that a window only touches the pieces it
# overlaps (a whole synthesized road contour can be kilometres long).
CHUNK_M = 25.0
# Distance of the probe point used to carry a heading from one tangent plane to another.
_HEADING_PROBE_M = 10.0
_GEOD = Geod(ellps="WGS84")

SURVEYED = "surveyed HD"
SYNTHESIZED = "synthesized HD"
DESIGNED = "designed HD"  # drawn as an HD map for a simulator (OpenDRIVE towns), not surveyed
NO_HD = "no HD"


@dataclass(frozen=True)
class WorldMeta:
    name: str
    source: str  # "av2" | "lanelet2" | "opendrive" | "osm" | "nuscenes" | "test"
    licence: str
    version: str
    hd_provenance: str = SURVEYED  # SURVEYED, DESIGNED, SYNTHESIZED or NO_HD
    # What the source holds that the loader did not turn into elements: (reason, count), sorted by reason.
    skipped: tuple[tuple[str, int], ...] = ()
    # Decisions the loader made about this source (tagging style, coordinates used, georeference caveats).
    notes: tuple[str, ...] = ()


@dataclass
class Trajectory:
    """Ego poses of a log: timestamps (ns), lat/lon (degrees), yaw (radians, ENU, true north)."""

    timestamps_ns: NDArray[np.int64]
    lat: F64
    lon: F64
    yaw: F64

    def __len__(self) -> int:
        return len(self.timestamps_ns)

    def pose(self, i: int) -> GeoPose:
        return GeoPose(float(self.lat[i]), float(self.lon[i]), float(self.yaw[i]))


@dataclass
class AgentTracks:
    """Other road users of a scenario (AV2 motion forecasting): one row per (track, timestep) observation.

    Positions in WGS84, yaw ENU with true north (as ``Trajectory``); ``object_type`` as the source spells
    it (AV2: vehicle, pedestrian, cyclist, motorcyclist, bus, static, background, construction,
    riderless_bicycle, unknown). The sources give no object sizes. Rows are sorted by (timestamp, track).
    """

    track_id: NDArray[np.str_]
    object_type: NDArray[np.str_]
    timestamps_ns: NDArray[np.int64]
    lat: F64
    lon: F64
    yaw: F64
    observed: NDArray[np.bool_]

    def __len__(self) -> int:
        return len(self.timestamps_ns)

    def select(self, mask: NDArray[np.bool_]) -> AgentTracks:
        return AgentTracks(
            self.track_id[mask], self.object_type[mask], self.timestamps_ns[mask],
            self.lat[mask], self.lon[mask], self.yaw[mask], self.observed[mask],
        )  # fmt: skip

    def at(self, timestamp_ns: int) -> AgentTracks:
        """The observations of one timestamp (empty when none has it)."""
        return self.select(self.timestamps_ns == timestamp_ns)

    @property
    def stamps(self) -> NDArray[np.int64]:
        return np.unique(self.timestamps_ns)

    def in_world(self, world: MapWorld) -> tuple[F64, F64, F64]:
        """(x, y, yaw) of every row in the world's metric frame."""
        return world.geo_to_world(self.lat, self.lon, self.yaw)


@dataclass
class MapElement:
    layer: str
    cls: str
    lonlat: F64
    xy: F64
    attributes: dict[str, Any] = field(default_factory=dict)

    @property
    def length_m(self) -> float:
        return polyline_length(self.xy)


def _close(points: F64) -> F64:
    return points if np.array_equal(points[0], points[-1]) else np.concatenate([points, points[:1]])


def elements_from_records(origin: tuple[float, float], records: Sequence[MapElementRecord]) -> list[MapElement]:
    xys = lines_to_ego(GeoPose(origin[0], origin[1], 0.0), [r.lonlat for r in records])
    return [MapElement(r.layer, r.cls, r.lonlat, xy, dict(r.attributes)) for r, xy in zip(records, xys, strict=True)]


def elements_from_xy(
    origin: tuple[float, float], items: Iterable[tuple[str, str, F64, dict[str, Any]]]
) -> list[MapElement]:
    its = list(items)
    xys = [np.asarray(xy, dtype=np.float64) for _, _, xy, _ in its]
    xys = [_close(xy) if c in RING_CLASSES else xy for (_, c, _, _), xy in zip(its, xys, strict=True)]
    lonlats = lines_to_wgs84(GeoPose(origin[0], origin[1], 0.0), xys)
    return [
        MapElement(layer, c, ll, xy, dict(attrs))
        for (layer, c, _, attrs), ll, xy in zip(its, lonlats, xys, strict=True)
    ]


def chunk_bounds(xy: F64, max_len: float = CHUNK_M) -> list[tuple[int, int]]:
    """Split a polyline at vertices into runs of at most ``max_len`` (a longer single segment stays whole).

    Returns (start, stop) vertex slices; consecutive runs share their end vertex, so merging the clipped
    pieces of one element restores the element's own intersection with a window.
    """
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    out: list[tuple[int, int]] = []
    start, acc = 0, 0.0
    for i, s in enumerate(seg):
        if acc > 0.0 and acc + s > max_len:
            out.append((start, i + 1))
            start, acc = i, 0.0
        acc += s
    out.append((start, len(xy)))
    return out


class MapWorld:
    """HD elements (ped crossings as closed rings, dividers, boundaries, lane centerlines), SD centerlines."""

    def __init__(
        self,
        meta: WorldMeta,
        origin: tuple[float, float],
        elements: list[MapElement],
        trajectory: Trajectory | None = None,
        agents: AgentTracks | None = None,
    ) -> None:
        self.meta = meta
        self.origin = (float(origin[0]), float(origin[1]))  # (lat, lon)
        self.origin_pose = GeoPose(self.origin[0], self.origin[1], 0.0)
        self.elements = elements
        self.trajectory = trajectory
        self.agents = agents  # other road users, where the source records them (AV2 forecasting)
        self._build_index()

    # ----------------------------------------------------------------------------------------- building
    @classmethod
    def from_records(
        cls,
        records: Iterable[MapElementRecord],
        meta: WorldMeta,
        origin: tuple[float, float] | None = None,
        trajectory: Trajectory | None = None,
        agents: AgentTracks | None = None,
    ) -> MapWorld:
        """A world from store records; the origin defaults to the centre of their lon/lat bounding box."""
        recs = list(records)
        if origin is None:
            origin = _bbox_centre([r.lonlat for r in recs])
        return cls(meta, origin, elements_from_records(origin, recs), trajectory, agents)

    @classmethod
    def from_xy(
        cls,
        meta: WorldMeta,
        origin: tuple[float, float],
        items: Iterable[tuple[str, str, F64, dict[str, Any]]],
        trajectory: Trajectory | None = None,
        agents: AgentTracks | None = None,
    ) -> MapWorld:
        """A world from (layer, cls, xy in world metres, attributes); rings are closed if they are not."""
        return cls(meta, origin, elements_from_xy(origin, items), trajectory, agents)

    def to_records(self) -> list[MapElementRecord]:
        return [MapElementRecord(e.layer, e.cls, e.lonlat.copy(), dict(e.attributes)) for e in self.elements]

    def _build_index(self) -> None:
        coords: list[F64] = []
        owner: list[int] = []
        for i, e in enumerate(self.elements):
            spans = [(0, len(e.xy))] if e.cls in RING_CLASSES else chunk_bounds(e.xy)
            for a, b in spans:
                coords.append(e.xy[a:b])
                owner.append(i)
        self.chunk_xy: list[F64] = coords
        self.chunk_owner = np.asarray(owner, dtype=np.int64)
        self.element_layer = np.asarray([e.layer for e in self.elements], dtype=object)
        self.element_cls = np.asarray([e.cls for e in self.elements], dtype=object)
        self.chunk_key = np.asarray([f"{self.elements[i].layer}/{self.elements[i].cls}" for i in owner], dtype=object)
        if coords:
            flat = np.concatenate(coords, axis=0)
            idx = np.repeat(np.arange(len(coords)), [len(c) for c in coords])
            self.chunk_geoms = shapely.linestrings(flat, indices=idx)
        else:
            self.chunk_geoms = np.empty(0, dtype=object)
        self.tree = shapely.STRtree(self.chunk_geoms)

    # ------------------------------------------------------------------------------------------ frames
    def pose_to_world(self, pose: GeoPose) -> tuple[float, float, float]:
        """(x, y, yaw) of a pose in world metres; the yaw is carried across tangent planes by a probe."""
        x, y = wgs84_to_ego(self.origin_pose, pose.lon, pose.lat)
        plon, plat = ego_to_wgs84(pose, np.array([_HEADING_PROBE_M]), np.array([0.0]))
        px, py = wgs84_to_ego(self.origin_pose, plon, plat)
        return float(x), float(y), math.atan2(float(py[0] - y), float(px[0] - x))

    def geo_to_world(self, lat: F64, lon: F64, yaw: F64) -> tuple[F64, F64, F64]:
        """Vectorized ``pose_to_world``: WGS84 positions with ENU yaws -> world (x, y, yaw)."""
        lat, lon, yaw = (np.asarray(a, dtype=np.float64) for a in (lat, lon, yaw))
        x, y = wgs84_to_ego(self.origin_pose, lon, lat)
        plon, plat, _ = _GEOD.fwd(lon, lat, 90.0 - np.degrees(yaw), np.full(lat.shape, _HEADING_PROBE_M))
        px, py = wgs84_to_ego(self.origin_pose, np.asarray(plon), np.asarray(plat))
        return x, y, np.arctan2(py - y, px - x)

    def world_to_pose(self, x: float, y: float, yaw: float) -> GeoPose:
        """The WGS84 pose (yaw ENU at the pose itself) of a world-frame position and heading."""
        lon, lat = ego_to_wgs84(self.origin_pose, np.array([x]), np.array([y]))
        px = x + _HEADING_PROBE_M * math.cos(yaw)
        py = y + _HEADING_PROBE_M * math.sin(yaw)
        plon, plat = ego_to_wgs84(self.origin_pose, np.array([px]), np.array([py]))
        at = GeoPose(float(lat[0]), float(lon[0]), 0.0)
        ex, ey = wgs84_to_ego(at, plon, plat)
        return GeoPose(at.lat, at.lon, math.atan2(float(ey[0]), float(ex[0])))

    # ----------------------------------------------------------------------------------------- queries
    def query_chunks(self, bounds: tuple[float, float, float, float], keys: Sequence[str] | None = None) -> NDArray:
        """Indices of index chunks whose bounding box meets ``bounds`` (world metres), optionally of some
        ``"layer/cls"`` keys only."""
        hits = self.tree.query(shapely.box(*bounds))
        if keys is not None and len(hits):
            hits = hits[np.isin(self.chunk_key[hits], list(keys))]
        return np.sort(hits)

    def near(
        self, pose: GeoPose, radius_m: float, layer: str | None = None, cls: str | None = None
    ) -> list[MapElement]:
        """Elements with any part within ``radius_m`` of the pose, in element order."""
        x, y, _ = self.pose_to_world(pose)
        hits = self.tree.query(shapely.Point(x, y), predicate="dwithin", distance=radius_m)
        owners = np.unique(self.chunk_owner[hits])
        if layer is not None:
            owners = owners[self.element_layer[owners] == layer]
        if cls is not None:
            owners = owners[self.element_cls[owners] == cls]
        return [self.elements[i] for i in owners]

    def of(self, layer: str, cls: str) -> list[MapElement]:
        return [e for e in self.elements if e.layer == layer and e.cls == cls]

    @property
    def hd(self) -> list[MapElement]:
        return [e for e in self.elements if e.layer == LAYER_HD]

    @property
    def sd(self) -> list[MapElement]:
        return [e for e in self.elements if e.layer == LAYER_SD]

    def bbox_m(self) -> tuple[float, float, float, float]:
        return _bbox([e.xy for e in self.elements])

    def bbox_deg(self) -> tuple[float, float, float, float]:
        return _bbox([e.lonlat for e in self.elements])

    def __repr__(self) -> str:
        return f"MapWorld({self.meta.name!r}, {self.meta.source}, {len(self.elements)} elements)"


def _bbox(arrays: Sequence[F64]) -> tuple[float, float, float, float]:
    if not arrays:
        return (math.nan, math.nan, math.nan, math.nan)
    allp = np.concatenate(arrays, axis=0)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


def _bbox_centre(lonlats: Sequence[F64]) -> tuple[float, float]:
    """(lat, lon) of the centre of the lon/lat bounding box."""
    if not lonlats:
        raise ValueError("a world needs at least one element to place its origin")
    b = _bbox(lonlats)
    return ((b[1] + b[3]) / 2.0, (b[0] + b[2]) / 2.0)
