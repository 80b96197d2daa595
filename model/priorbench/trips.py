"""Fleet trips through a world: routes along lane centerlines driven several times, and AV2 logs replayed.

- Routes are seeded random walks over the lane graph: the source's successor links where it has them (AV2,
  Lanelet2), else a geometric graph (a lane start within ``connect_m`` of a lane end, turning at most
  ``connect_max_deg``; synthesized OpenStreetMap lanes have no links). A walk never re-enters a lane.
- Every route is driven by ``trips_per_route`` trips, days apart, each at its own cruise speed (uniform in
  ``speed_mps``), slowed in curves to ``sqrt(lateral_accel_mps2 / curvature)`` (not below the lowest speed),
  starting up to ``start_spread_m`` into the route; poses every 1 / ``rate_hz`` s, yaw along the lane.
  Each trip has its own ``seed`` (for occluders and anything else drawn per trip).
- An AV2 world's real ego poses are replayed as a trip of their own, downsampled to ``replay_rate_hz``.

Poses are given both ways: WGS84 (lat, lon, ENU yaw at the pose, ``model.geometry.frames.GeoPose``) and the world
frame (x, y, yaw in ``MapWorld``'s tangent plane).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pyproj import Geod
from scipy.spatial import cKDTree

from model.conventions import CENTERLINE, LAYER_SD
from model.geometry.frames import GeoPose, ego_to_wgs84, wgs84_to_ego
from model.geometry.resample import polyline_length, resample_polyline
from model.priorbench.common import F64, car_lanes, rng_for
from model.worlds.world import MapWorld

_GEOD = Geod(ellps="WGS84")
_PROBE_M = 10.0
REPLAYED, SYNTHESIZED = "replayed log", "synthesized route"


@dataclass(frozen=True)
class TripConfig:
    """Every parameter of the trips of a world."""

    seed: int = 0
    num_routes: int = 4
    trips_per_route: int = 3
    route_length_m: float = 400.0  # a walk stops once this long
    min_route_m: float = 100.0  # shorter walks (dead ends) are retried, the longest kept
    rate_hz: float = 2.0  # poses per second
    speed_mps: tuple[float, float] = (5.0, 15.0)  # cruise speed per trip, uniform
    lateral_accel_mps2: float = 2.5  # curve speed limit sqrt(a / curvature)
    start_spread_m: float = 10.0  # a trip starts U(0, this) into its route
    connect_m: float = 8.0  # geometric graph: a lane start this close to a lane end is a successor
    connect_max_deg: float = 100.0  # ... if the heading turns at most this much
    step_m: float = 0.5  # route resampling step
    heading_window_m: float = 2.0  # yaw = direction of the chord over +-this
    curve_window_m: float = 10.0  # curvature (for the speed limit) = heading change over +-this
    start_time_s: float = 1_700_000_000.0  # first trip's start (2023-11-14), Unix seconds
    trip_gap_s: float = 86_400.0  # trips are this far apart ...
    trip_jitter_s: float = 43_200.0  # ... plus U(0, this)
    replay_log: bool = True  # AV2: replay the recorded ego poses as a trip
    replay_rate_hz: float = 10.0


@dataclass(frozen=True)
class Trip:
    """One drive: ``timestamps_ns`` (int64), WGS84 poses (lat, lon degrees; yaw radians, ENU at the pose) and
    the same poses in the world frame (x, y metres; yaw_world radians)."""

    trip_id: str
    world: str
    timestamps_ns: NDArray[np.int64]
    lat: F64
    lon: F64
    yaw: F64
    x: F64
    y: F64
    yaw_world: F64
    seed: int  # per-trip seed: occluders and other per-trip draws
    source: str  # REPLAYED or SYNTHESIZED
    route: int = -1  # route index (-1: a replayed log)

    def __len__(self) -> int:
        return len(self.timestamps_ns)

    def pose(self, i: int) -> GeoPose:
        return GeoPose(float(self.lat[i]), float(self.lon[i]), float(self.yaw[i]))

    def world_pose(self, i: int) -> tuple[float, float, float]:
        return float(self.x[i]), float(self.y[i]), float(self.yaw_world[i])

    @property
    def times_s(self) -> F64:
        return self.timestamps_ns.astype(np.float64) / 1e9


def world_to_wgs84(world: MapWorld, x: F64, y: F64, yaw: F64) -> tuple[F64, F64, F64]:
    """World-frame poses -> (lat, lon, ENU yaw at the pose), vectorized ``MapWorld.world_to_pose``."""
    lon, lat = ego_to_wgs84(world.origin_pose, x, y)
    plon, plat = ego_to_wgs84(world.origin_pose, x + _PROBE_M * np.cos(yaw), y + _PROBE_M * np.sin(yaw))
    az, _, _ = _GEOD.inv(lon, lat, plon, plat)
    az = np.radians(np.asarray(az))
    return lat, lon, np.arctan2(np.cos(az), np.sin(az))  # azimuth (clockwise from north) -> ENU yaw


def wgs84_to_world(world: MapWorld, lat: F64, lon: F64, yaw: F64) -> tuple[F64, F64, F64]:
    """WGS84 poses -> world (x, y, yaw), vectorized ``MapWorld.pose_to_world``."""
    x, y = wgs84_to_ego(world.origin_pose, lon, lat)
    plon, plat, _ = _GEOD.fwd(lon, lat, 90.0 - np.degrees(yaw), np.full(len(lat), _PROBE_M))
    px, py = wgs84_to_ego(world.origin_pose, np.asarray(plon), np.asarray(plat))
    return x, y, np.arctan2(py - y, px - x)


def lane_graph(world: MapWorld, cfg: TripConfig) -> tuple[list[F64], list[list[int]], str]:
    """Lane polylines, successors (indices) per lane, and the graph's kind (``successors`` / ``geometric``).
    Worlds without HD lanes use their SD road lines (geometric)."""
    lanes = car_lanes(world)
    lines = [e.xy for e in lanes]
    if not lines:
        lines = [e.xy for e in world.of(LAYER_SD, CENTERLINE) if len(e.xy) >= 2 and polyline_length(e.xy) > 0]
    ids = [e.attributes.get("lane_id", e.attributes.get("lanelet_id")) for e in lanes]
    if lanes and any(e.attributes.get("successors") for e in lanes):
        where = {i: k for k, i in enumerate(ids) if i is not None}
        succ = [[where[s] for s in e.attributes.get("successors", []) if s in where] for e in lanes]
        return lines, succ, "successors"
    starts = np.array([ln[0] for ln in lines]).reshape(-1, 2)
    tree = cKDTree(starts) if len(lines) else None
    cos_max = math.cos(math.radians(cfg.connect_max_deg))
    succ = []
    for k, ln in enumerate(lines):
        d_end = _unit(ln[-1] - ln[-2])
        near = tree.query_ball_point(ln[-1], cfg.connect_m) if tree is not None else []
        succ.append(sorted(j for j in near if j != k and _unit(lines[j][1] - lines[j][0]) @ d_end >= cos_max))
    return lines, succ, "geometric"


def _unit(v: F64) -> F64:
    return v / max(float(np.linalg.norm(v)), 1e-12)


def random_route(lines: list[F64], succ: list[list[int]], rng: np.random.Generator, cfg: TripConfig) -> F64:
    """A seeded walk over the lane graph as one polyline (the longest of the tries when walks dead-end)."""
    lengths = np.array([polyline_length(ln) for ln in lines])
    best: list[int] = []
    best_len = -1.0
    for _ in range(20):
        path = [int(rng.choice(len(lines), p=lengths / lengths.sum()))]
        total = lengths[path[0]]
        while total < cfg.route_length_m:
            nxt = [j for j in succ[path[-1]] if j not in path]
            if not nxt:
                break
            path.append(nxt[int(rng.integers(len(nxt)))])
            total += lengths[path[-1]]
        if total > best_len:
            best, best_len = path, total
        if total >= cfg.min_route_m:
            break
    parts = [lines[best[0]]]
    for j in best[1:]:
        ln = lines[j]
        gap = np.linalg.norm(ln[0] - parts[-1][-1])
        parts.append(ln[1:] if gap < 1e-3 else ln)  # a geometric link is driven as a straight chord
    return np.concatenate(parts)


def _drive(route: F64, speed: float, start_m: float, cfg: TripConfig) -> tuple[F64, F64, F64, F64]:
    """(t_s, x, y, yaw) of poses at ``rate_hz`` along ``route``, cruising at ``speed``, slower in curves."""
    length = polyline_length(route)
    n = max(int(math.ceil(length / cfg.step_m)) + 1, 2)
    pts = resample_polyline(route, n)
    s = np.linspace(0.0, length, n)
    h = cfg.heading_window_m

    def at(q: F64) -> F64:
        return np.stack([np.interp(q, s, pts[:, 0]), np.interp(q, s, pts[:, 1])], axis=1)

    chord = at(np.minimum(s + h, length)) - at(np.maximum(s - h, 0.0))
    heading = np.unwrap(np.arctan2(chord[:, 1], chord[:, 0]))
    w = cfg.curve_window_m  # curvature over a longer span: lane joints are kinks, not curves
    curvature = np.abs(np.interp(s + w, s, heading) - np.interp(s - w, s, heading)) / (2.0 * w)
    v = np.minimum(speed, np.sqrt(cfg.lateral_accel_mps2 / np.maximum(curvature, 1e-9)))
    v = np.maximum(v, min(cfg.speed_mps[0], speed))
    t_of_s = np.concatenate([[0.0], np.cumsum(np.diff(s) / ((v[1:] + v[:-1]) / 2.0))])
    t0 = float(np.interp(min(start_m, length), s, t_of_s))
    t = np.arange(t0, t_of_s[-1] + 1e-9, 1.0 / cfg.rate_hz)
    q = np.interp(t, t_of_s, s)
    xy = at(q)
    return t - t0, xy[:, 0], xy[:, 1], np.interp(q, s, heading)


def _trip(world: MapWorld, trip_id: str, t_ns: NDArray[np.int64], x: F64, y: F64, yaw_w: F64, **kw: object) -> Trip:
    yaw_w = (yaw_w + math.pi) % (2 * math.pi) - math.pi
    lat, lon, yaw = world_to_wgs84(world, x, y, yaw_w)
    return Trip(trip_id, world.meta.name, t_ns, lat, lon, yaw, x, y, yaw_w, **kw)  # type: ignore[arg-type]


def replay_trip(world: MapWorld, cfg: TripConfig) -> Trip | None:
    """The world's recorded ego poses (AV2) downsampled to ``replay_rate_hz``; None without a log."""
    tr = world.trajectory
    if tr is None or len(tr) == 0:
        return None
    t = tr.timestamps_ns
    period = int(round(1e9 / cfg.replay_rate_hz))
    grid = np.arange(t[0], t[-1] + 1, period)
    idx = np.unique(np.clip(np.searchsorted(t, grid), 0, len(t) - 1))
    x, y, yaw_w = wgs84_to_world(world, tr.lat[idx], tr.lon[idx], tr.yaw[idx])
    seed = int(rng_for(cfg.seed, "trip", world.meta.name, "log").integers(2**31))
    return Trip(f"{world.meta.name}/log", world.meta.name, t[idx].astype(np.int64), tr.lat[idx].copy(),
                tr.lon[idx].copy(), tr.yaw[idx].copy(), x, y, yaw_w, seed, REPLAYED)  # fmt: skip


def make_trips(world: MapWorld, config: TripConfig | None = None) -> list[Trip]:
    """All trips of a world: ``num_routes`` x ``trips_per_route`` synthesized trips, then the replayed log."""
    cfg = config or TripConfig()
    name = world.meta.name
    lines, succ, _ = lane_graph(world, cfg)
    trips: list[Trip] = []
    if lines:
        for r in range(cfg.num_routes):
            route = random_route(lines, succ, rng_for(cfg.seed, "route", name, r), cfg)
            for k in range(cfg.trips_per_route):
                rng = rng_for(cfg.seed, "trip", name, r, k)
                speed = float(rng.uniform(*cfg.speed_mps))
                start_m = float(rng.uniform(0.0, cfg.start_spread_m))
                start = cfg.start_time_s + (r * cfg.trips_per_route + k) * cfg.trip_gap_s
                start += float(rng.uniform(0.0, cfg.trip_jitter_s))
                t, x, y, yaw = _drive(route, speed, start_m, cfg)
                t_ns = (np.round((start + t) * 1e9)).astype(np.int64)
                seed = int(rng.integers(2**31))
                trips.append(_trip(world, f"{name}/r{r:02d}/t{k:02d}", t_ns, x, y, yaw,
                                   seed=seed, source=SYNTHESIZED, route=r))  # fmt: skip
    if cfg.replay_log:
        log = replay_trip(world, cfg)
        if log is not None:
            trips.append(log)
    return trips


def stack_frames(trips: list[Trip]) -> tuple[F64, NDArray[np.object_], F64, NDArray[np.intp]]:
    """All frames of some trips as retrieval arrays: world xy (N, 2), trip ids (N,), times in seconds (N,),
    and (trip index, frame index) (N, 2) to map back."""
    if not trips:
        return np.zeros((0, 2)), np.zeros(0, dtype=object), np.zeros(0), np.zeros((0, 2), np.intp)
    xy = np.concatenate([np.stack([t.x, t.y], axis=1) for t in trips])
    ids = np.concatenate([np.full(len(t), t.trip_id, dtype=object) for t in trips])
    times = np.concatenate([t.times_s for t in trips])
    where = np.concatenate([np.stack([np.full(len(t), k), np.arange(len(t))], axis=1) for k, t in enumerate(trips)])
    return xy, ids, times, where.astype(np.intp)
