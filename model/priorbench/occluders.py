"""Occluders for the LiDAR simulator: oriented boxes standing on the ground, in a world's metric frame.

Two sources: the real tracked objects of an AV2 log (``annotations.feather``: cuboids in the ego frame of each
timestamp, carried into the world frame with the log's own poses), and boxes sampled along lane centerlines
near a pose for worlds without tracks. World-frame boxes can be used for any pose through the same place.

    tracks = load_av2_tracks(log_dir, world)                 # OccluderTracks, or None without annotations
    occ = frame_occluders(world, pose, rng, tracks, t_ns)    # tracks.at(t_ns), else sample_occluders(...)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from numpy.typing import NDArray

from model.conventions import CENTERLINE, LAYER_HD, LAYER_SD
from model.geometry.frames import GeoPose
from model.priorbench.ground import WorldPose, is_road_lane
from model.worlds.world import MapWorld

F64 = NDArray[np.float64]

KINDS = ("vehicle", "pedestrian", "bus", "other")
# AV2 categories -> kinds; the rest (animals, strollers, wheelchairs, message boards, ...) are left out.
AV2_KIND = {
    "REGULAR_VEHICLE": "vehicle", "LARGE_VEHICLE": "vehicle", "BOX_TRUCK": "vehicle", "TRUCK": "vehicle",
    "TRUCK_CAB": "vehicle", "VEHICULAR_TRAILER": "vehicle", "MOTORCYCLE": "vehicle",
    "BUS": "bus", "SCHOOL_BUS": "bus", "ARTICULATED_BUS": "bus",
    "PEDESTRIAN": "pedestrian", "BICYCLIST": "pedestrian", "MOTORCYCLIST": "pedestrian",
    "BOLLARD": "other", "SIGN": "other", "CONSTRUCTION_CONE": "other", "CONSTRUCTION_BARREL": "other",
    "BICYCLE": "other", "STOP_SIGN": "other",
}  # fmt: skip


@dataclass(frozen=True)
class Occluders:
    """B boxes: centre ``xy`` (B, 2) and ``yaw`` (B,) in some 2-D frame, ``size`` (B, 3) length, width, height
    (metres), ``kind`` (B,) from KINDS, ``speed`` (B,) m/s along the heading (None: all standing). Boxes stand
    on the ground (z from 0 to height)."""

    xy: F64
    yaw: F64
    size: F64
    kind: NDArray[np.str_]
    speed: F64 | None = None

    def __len__(self) -> int:
        return len(self.yaw)

    @property
    def speeds(self) -> F64:
        return np.zeros(len(self)) if self.speed is None else self.speed

    @staticmethod
    def empty() -> Occluders:
        return Occluders(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 3)), np.zeros(0, dtype="<U10"))

    @staticmethod
    def concat(parts: list[Occluders]) -> Occluders:
        parts = [p for p in parts if len(p)] or [Occluders.empty()]
        return Occluders(
            np.concatenate([p.xy for p in parts]),
            np.concatenate([p.yaw for p in parts]),
            np.concatenate([p.size for p in parts]),
            np.concatenate([p.kind for p in parts]).astype("<U10"),
            np.concatenate([p.speeds for p in parts]) if any(p.speed is not None for p in parts) else None,
        )

    def transformed(self, x0: float, y0: float, yaw0: float, inverse: bool = False) -> Occluders:
        """Into the frame of a pose (x0, y0, yaw0) given in this frame (``inverse``: out of it)."""
        c, s = math.cos(yaw0), math.sin(yaw0)
        rot = np.array([[c, -s], [s, c]])
        if inverse:
            return Occluders(self.xy @ rot.T + (x0, y0), self.yaw + yaw0, self.size, self.kind, self.speed)
        return Occluders((self.xy - (x0, y0)) @ rot, self.yaw - yaw0, self.size, self.kind, self.speed)

    def moved(self, dt_s: float) -> Occluders:
        """Where the boxes are ``dt_s`` seconds later (negative: earlier), each driving straight along its
        heading at its speed; standing boxes stay."""
        if self.speed is None or dt_s == 0.0 or not len(self):
            return self
        step = (self.speed * dt_s)[:, None] * np.stack([np.cos(self.yaw), np.sin(self.yaw)], axis=1)
        return Occluders(self.xy + step, self.yaw, self.size, self.kind, self.speed)

    def footprints(self) -> NDArray[np.float64]:
        """(B, 4, 2) corners."""
        hl, hw = self.size[:, 0] / 2, self.size[:, 1] / 2
        local = np.stack(
            [np.stack([hl, hw], 1), np.stack([-hl, hw], 1), np.stack([-hl, -hw], 1), np.stack([hl, -hw], 1)], 1
        )
        c, s = np.cos(self.yaw)[:, None], np.sin(self.yaw)[:, None]
        x = local[..., 0] * c - local[..., 1] * s
        y = local[..., 0] * s + local[..., 1] * c
        return np.stack([x, y], axis=-1) + self.xy[:, None, :]


# ------------------------------------------------------------------------------------------ real (AV2)
@dataclass(frozen=True)
class OccluderTracks:
    """Boxes per timestamp (ns), world frame; ``at(t)`` gives the annotated sweep nearest in time."""

    timestamps_ns: NDArray[np.int64]
    frames: tuple[Occluders, ...]

    def at(self, t_ns: int) -> Occluders:
        if not len(self.frames):
            return Occluders.empty()
        i = min(int(np.searchsorted(self.timestamps_ns, t_ns)), len(self.frames) - 1)
        if i > 0 and abs(int(self.timestamps_ns[i - 1]) - t_ns) <= abs(int(self.timestamps_ns[i]) - t_ns):
            i -= 1
        return self.frames[i]


def occluders_from_av2(
    log_dir: str | Path, world: MapWorld | None = None, kinds: tuple[str, ...] = KINDS
) -> OccluderTracks:
    """The tracked objects of an AV2 log in the frame of its world (``load_av2(log_dir)`` when not given)."""
    import pyarrow.feather as feather

    log_dir = Path(log_dir)
    if world is None:
        from model.worlds.av2 import load_av2

        world = load_av2(log_dir)
    traj = world.trajectory
    if traj is None or not len(traj):
        raise ValueError(f"{log_dir}: the world has no ego poses to carry the annotations into its frame")
    t = feather.read_table(log_dir / AV2_ANNOTATIONS)
    col = {n: t.column(n).to_numpy(zero_copy_only=False) for n in t.column_names}
    kind = np.array([AV2_KIND.get(str(c), "") for c in col["category"]], dtype="<U10")
    keep = np.isin(kind, list(kinds))
    ts = col["timestamp_ns"][keep].astype(np.int64)
    qw, qx, qy, qz = (col[k][keep] for k in ("qw", "qx", "qy", "qz"))
    yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    ego = Occluders(
        np.stack([col["tx_m"][keep], col["ty_m"][keep]], axis=1),
        yaw,
        np.stack([col["length_m"][keep], col["width_m"][keep], col["height_m"][keep]], axis=1),
        kind[keep],
    )
    stamps = np.unique(ts)
    frames: list[Occluders] = []
    for stamp in stamps:
        i = int(np.clip(np.searchsorted(traj.timestamps_ns, stamp), 0, len(traj) - 1))
        if i > 0 and abs(int(traj.timestamps_ns[i - 1]) - int(stamp)) < abs(int(traj.timestamps_ns[i]) - int(stamp)):
            i -= 1
        sel = ts == stamp
        part = Occluders(ego.xy[sel], ego.yaw[sel], ego.size[sel], ego.kind[sel])
        frames.append(part.transformed(*world.pose_to_world(traj.pose(i)), inverse=True))
    return OccluderTracks(stamps, tuple(frames))


AV2_ANNOTATIONS = "annotations.feather"


def load_av2_tracks(log_dir: str | Path, world: MapWorld | None = None) -> OccluderTracks | None:
    """``occluders_from_av2`` for a log that has ``annotations.feather``; None for one that has not."""
    if not (Path(log_dir) / AV2_ANNOTATIONS).is_file():
        return None
    return occluders_from_av2(log_dir, world)


# ------------------------------------------------------------------------------------------ sampled
@dataclass(frozen=True)
class OccluderConfig:
    """Boxes per 100 m of lane centerline near the pose, their sizes (length, width, height) and jitter."""

    radius_m: float = 60.0
    vehicles_per_100m: float = 3.0
    buses_per_100m: float = 0.15
    pedestrians_per_100m: float = 1.0
    vehicle_size: tuple[float, float, float] = (4.6, 1.9, 1.6)
    bus_size: tuple[float, float, float] = (12.0, 2.55, 3.2)
    pedestrian_size: tuple[float, float, float] = (0.6, 0.6, 1.75)
    size_jitter: float = 0.1  # relative, uniform +-
    yaw_jitter_rad: float = 0.05
    pedestrian_offset_m: tuple[float, float] = (2.5, 5.0)  # beside the lane centre, either side
    ego_clearance_m: float = 3.5  # no box footprint within this distance of the ego position
    # Motion within a frame's accumulated sweeps: this share of vehicles and buses is parked (still), the
    # others drive along their heading at U(vehicle_speed_mps); pedestrians walk at U(walk_speed_mps).
    parked_fraction: float = 0.5
    vehicle_speed_mps: tuple[float, float] = (3.0, 14.0)
    walk_speed_mps: tuple[float, float] = (0.8, 1.8)


def sample_occluders(
    world: MapWorld, pose: GeoPose | WorldPose, rng: np.random.Generator, cfg: OccluderConfig | None = None
) -> Occluders:
    """Vehicles and buses on lane centerlines (SD centerlines where there are none), pedestrians beside them,
    within ``cfg.radius_m`` of the pose, not overlapping each other or the ego; world frame."""
    cfg = cfg or OccluderConfig()
    x0, y0, _ = world.pose_to_world(pose) if isinstance(pose, GeoPose) else pose
    r = cfg.radius_m
    box = (x0 - r, y0 - r, x0 + r, y0 + r)
    hd = world.query_chunks(box, [f"{LAYER_HD}/{CENTERLINE}"])
    chunks = [c for c in hd if is_road_lane(world.elements[world.chunk_owner[c]].attributes)]
    if not chunks:
        chunks = list(world.query_chunks(box, [f"{LAYER_SD}/{CENTERLINE}"]))
    lines = [world.chunk_xy[c] for c in chunks if len(world.chunk_xy[c]) >= 2]
    if not lines:
        return Occluders.empty()
    a = np.concatenate([xy[:-1] for xy in lines])
    b = np.concatenate([xy[1:] for xy in lines])
    mid = (a + b) / 2 - (x0, y0)
    near = (mid * mid).sum(axis=1) <= r**2
    a, b = a[near], b[near]
    seg = np.linalg.norm(b - a, axis=1)
    if not len(seg) or seg.sum() <= 0:
        return Occluders.empty()
    per100 = seg.sum() / 100.0
    counts = {
        "vehicle": rng.poisson(cfg.vehicles_per_100m * per100),
        "bus": rng.poisson(cfg.buses_per_100m * per100),
        "pedestrian": rng.poisson(cfg.pedestrians_per_100m * per100),
    }
    sizes = {"vehicle": cfg.vehicle_size, "bus": cfg.bus_size, "pedestrian": cfg.pedestrian_size}
    parts: list[Occluders] = []
    for kind in ("bus", "vehicle", "pedestrian"):  # big ones first: they win the overlap test
        n = int(counts[kind])
        pick = rng.choice(len(seg), size=n, p=seg / seg.sum())
        t = rng.random(n)
        d = b[pick] - a[pick]
        xy = a[pick] + t[:, None] * d
        yaw = np.arctan2(d[:, 1], d[:, 0]) + rng.normal(0.0, cfg.yaw_jitter_rad, n)
        if kind == "pedestrian":
            off = rng.uniform(*cfg.pedestrian_offset_m, n) * rng.choice([-1.0, 1.0], n)
            xy = xy + off[:, None] * np.stack([-np.sin(yaw), np.cos(yaw)], axis=1)
            yaw = rng.uniform(-math.pi, math.pi, n)
        size = np.asarray(sizes[kind]) * rng.uniform(1 - cfg.size_jitter, 1 + cfg.size_jitter, (n, 3))
        parts.append(Occluders(xy, yaw, size, np.full(n, kind, dtype="<U10")))
    cand = Occluders.concat(parts)
    polys = shapely.polygons(cand.footprints())
    ego = shapely.Point(x0, y0).buffer(cfg.ego_clearance_m)
    keep: list[int] = []
    for i, poly in enumerate(polys):
        if shapely.intersects(poly, ego) or (keep and shapely.intersects(poly, polys[keep]).any()):
            continue
        keep.append(i)
    k = np.asarray(keep, dtype=np.int64)
    kinds = cand.kind[k]
    # Speeds drawn last, so the boxes' places are those that the same seed gave before boxes moved.
    walker = kinds == "pedestrian"
    moving = walker | (rng.random(len(k)) >= cfg.parked_fraction)
    speed = np.where(walker, rng.uniform(*cfg.walk_speed_mps, len(k)), rng.uniform(*cfg.vehicle_speed_mps, len(k)))
    return Occluders(cand.xy[k], cand.yaw[k], cand.size[k], kinds, np.where(moving, speed, 0.0))


def frame_occluders(
    world: MapWorld,
    pose: GeoPose | WorldPose,
    rng: np.random.Generator,
    tracks: OccluderTracks | None = None,
    timestamp_ns: int | None = None,
    cfg: OccluderConfig | None = None,
) -> Occluders:
    """The occluders of one frame, world frame: the real tracked boxes nearest in time when the log has
    tracks (``tracks`` and ``timestamp_ns`` given), otherwise boxes sampled along the lanes with ``rng``."""
    if tracks is not None and timestamp_ns is not None and len(tracks.frames):
        return tracks.at(timestamp_ns)
    return sample_occluders(world, pose, rng, cfg)
