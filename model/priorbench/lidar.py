"""A LiDAR sweep simulated from the map: rays from a roof sensor onto a flat road with raised sidewalks.

API (everything in the ego frame of the pose: x forward, y left, z up from the road surface)::

    from model.priorbench.lidar import simulate_sweep, simulate
    from model.priorbench.lidar_config import LidarConfig
    from model.priorbench.occluders import frame_occluders, load_av2_tracks

    tracks = load_av2_tracks(log_dir, world)            # None when the log has no annotations.feather
    occ = frame_occluders(world, pose, rng, tracks, timestamp_ns)   # real cuboids, else sampled on lanes
    pts = simulate_sweep(world, pose, occ, LidarConfig(weather="rain"), rng)   # (N, 4) float32 x y z i
    sweep = simulate(world, pose, occ, cfg, seed)       # the same points plus surface / beam / column

``pose`` is a WGS84 ``Pose`` or a world-frame ``(x, y, yaw)``; occluders are world-frame boxes; ``rng`` is
a ``numpy.random.Generator`` (its state advances) or an int seed; equal inputs give identical arrays.

One ray per (beam, azimuth step), directions fixed per config. Per ray, analytically: the hit with the
raised plane z = curb height (a return there if that point is on the non-drivable side of its nearest
boundary), else the hit with the road plane z = 0 (a return there if it is on the road side; if it is on the
raised side the ray met the curb's vertical face in between, placed where the ray crosses the boundary), and
the nearest entry into any occluder box (slab test over the rays within the box's angular extent only). The
nearest of these wins, so nothing behind a box returns. Then range noise, weather (clutter near the sensor,
dropout, Beer-Lambert extinction) and intensity from the material. docs/priorbench.md ("LiDAR simulator")
lists the numbers and the simplifications.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from model.geometry.frames import Pose
from model.priorbench.ground import Frame, FrameGround
from model.priorbench.lidar_config import LidarConfig
from model.priorbench.occluders import KINDS, Occluders
from model.worlds.world import MapWorld

F64 = NDArray[np.float64]

SURFACES = ("asphalt", "paint", "crossing", "sidewalk", "curb", *KINDS, "clutter")
SURFACE_IDS = {name: i for i, name in enumerate(SURFACES)}
_BOX0 = SURFACE_IDS[KINDS[0]]  # box kinds follow KINDS order
_MIN_CROSSING_COS = 0.1  # a ray nearly parallel to a curb: cap the back-off to the curb face


@dataclass(frozen=True)
class Sweep:
    """One simulated sweep: ``points`` (N, 4) float32 x, y, z, intensity in the ego frame (x forward,
    y left, ground z = 0, sensor at z = sensor height); per point the ``surface`` it came from (index into
    SURFACES), its ``beam`` (0 = top) and azimuth ``column`` (0 = straight ahead, counter-clockwise)."""

    points: NDArray[np.float32]
    surface: NDArray[np.int8]
    beam: NDArray[np.int16]
    column: NDArray[np.int16]


@dataclass(frozen=True)
class _Rays:
    cos_e: F64  # (B,)
    sin_e: F64
    cos_a: F64  # (A,)
    sin_a: F64
    step: float  # azimuth step, radians


@lru_cache(maxsize=16)
def _rays(cfg: LidarConfig) -> _Rays:
    e = np.radians(np.asarray(cfg.elevations_deg()))
    n = cfg.azimuth_steps
    a = np.arange(n) * (2.0 * math.pi / n)
    return _Rays(np.cos(e), np.sin(e), np.cos(a), np.sin(a), 2.0 * math.pi / n)


def _safe(d: F64) -> F64:
    return np.where(np.abs(d) < 1e-12, np.copysign(1e-12, d), d)


def _box_hits(boxes: Occluders, rays: _Rays, cfg: LidarConfig) -> tuple[F64, NDArray[np.int8]]:
    """Per ray: range of the nearest box entry (inf: none) and the surface id of that box.

    Each box is tested only against the rays of its angular window (azimuth interval of its bounding circle,
    elevations from its bottom to its top): all (box, ray) pairs of all windows in one vectorized slab test.
    """
    nb, na = len(rays.cos_e), len(rays.cos_a)
    t_best = np.full(nb * na, np.inf)
    surf = np.full(nb * na, -1, dtype=np.int8)
    h = cfg.sensor_height_m
    cx, cy = boxes.xy[:, 0], boxes.xy[:, 1]
    length, width, height = boxes.size[:, 0], boxes.size[:, 1], boxes.size[:, 2]
    dist, half_diag = np.hypot(cx, cy), np.hypot(length, width) / 2
    use = np.flatnonzero((dist - half_diag <= cfg.max_range_m) & (dist > half_diag))  # sensor inside: skip
    if not len(use):
        return t_best.reshape(nb, na), surf.reshape(nb, na)
    cx, cy, length, width, height = cx[use], cy[use], length[use], width[use], height[use]
    dist, half_diag, yaw = dist[use], half_diag[use], boxes.yaw[use]
    centre, spread = np.arctan2(cy, cx), np.arcsin(half_diag / dist)
    c_lo = np.floor((centre - spread) / rays.step).astype(np.int64)
    c_cnt = np.ceil((centre + spread) / rays.step).astype(np.int64) - c_lo + 1
    dmin = np.maximum(dist - half_diag, 1e-3)
    e_lo = np.arctan2(-h, dmin)
    e_hi = np.arctan2(height - h, np.where(height > h, dmin, dist + half_diag))
    elev = np.arctan2(rays.sin_e, rays.cos_e)  # descending from beam 0
    b_lo = np.searchsorted(-elev, -e_hi - 1e-9)
    b_cnt = np.searchsorted(-elev, -e_lo + 1e-9, side="right") - b_lo
    total = np.maximum(b_cnt, 0) * c_cnt
    owner = np.repeat(np.arange(len(use)), total)
    k = np.arange(total.sum()) - np.repeat(np.cumsum(total) - total, total)
    beam = b_lo[owner] + k // c_cnt[owner]
    col = (c_lo[owner] + k % c_cnt[owner]) % na
    ce = rays.cos_e[beam]
    dx, dy, dz = ce * rays.cos_a[col], ce * rays.sin_a[col], rays.sin_e[beam]
    c, s = np.cos(yaw)[owner], np.sin(yaw)[owner]
    bx, by = cx[owner], cy[owner]
    ox, oy = -bx * c - by * s, bx * s - by * c  # the sensor (0, 0) in the box frame
    lx, ly, lz = _safe(dx * c + dy * s), _safe(-dx * s + dy * c), _safe(dz)
    hl, hw = length[owner] / 2, width[owner] / 2
    tx1, tx2 = (-hl - ox) / lx, (hl - ox) / lx
    ty1, ty2 = (-hw - oy) / ly, (hw - oy) / ly
    tz1, tz2 = -h / lz, (height[owner] - h) / lz
    t_in = np.maximum(np.maximum(np.minimum(tx1, tx2), np.minimum(ty1, ty2)), np.minimum(tz1, tz2))
    t_out = np.minimum(np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2)), np.maximum(tz1, tz2))
    hit = np.flatnonzero((t_in <= t_out) & (t_in > 0.0))
    ray, t = beam[hit] * na + col[hit], t_in[hit]
    np.minimum.at(t_best, ray, t)
    kind_id = np.array([_BOX0 + KINDS.index(str(k)) for k in boxes.kind[use]], dtype=np.int8)
    win = t == t_best[ray]
    surf[ray[win]] = kind_id[owner[hit][win]]
    return t_best.reshape(nb, na), surf.reshape(nb, na)


def _ground_hits(ground: FrameGround, rays: _Rays, cfg: LidarConfig) -> tuple[F64, NDArray[np.int8]]:
    """Per ray: range of the ground / sidewalk / curb-face return (inf: none in range) and its surface."""
    nb, na = len(rays.cos_e), len(rays.cos_a)
    t_out = np.full((nb, na), np.inf)
    surf = np.full((nb, na), -1, dtype=np.int8)
    h, hc = cfg.sensor_height_m, cfg.curb_height_m
    down = np.flatnonzero(rays.sin_e < 0)
    t1 = (h - hc) / -rays.sin_e[down]  # range to the raised plane, per beam
    down, t1 = down[t1 <= cfg.max_range_m], t1[t1 <= cfg.max_range_m]
    if not len(down):
        return t_out, surf
    t0 = h / -rays.sin_e[down]
    r1, r0 = t1 * rays.cos_e[down], t0 * rays.cos_e[down]
    bi = np.repeat(np.arange(len(down)), na)  # flat (beam among ``down``, column)
    ci = np.tile(np.arange(na), len(down))
    ux, uy = rays.cos_a[ci], rays.sin_a[ci]
    raised1, _, _, _ = ground.raised_at(r1[bi] * ux, r1[bi] * uy)
    t_flat = np.where(raised1, t1[bi], np.inf)
    s_flat = np.where(raised1, SURFACE_IDS["sidewalk"], -1).astype(np.int8)
    rest = np.flatnonzero(~raised1 & (t0[bi] <= cfg.max_range_m))
    x0, y0 = r0[bi[rest]] * ux[rest], r0[bi[rest]] * uy[rest]
    raised0, dist0, nx, ny = ground.raised_at(x0, y0)
    # On the road: paint, crossing or asphalt.
    road, on = rest[~raised0], ~raised0
    t_flat[road] = t0[bi[road]]
    kind = np.where(ground.paint_at(x0[on], y0[on]), SURFACE_IDS["paint"], SURFACE_IDS["asphalt"])
    s_flat[road] = np.where(ground.crossing_at(x0[on], y0[on]), SURFACE_IDS["crossing"], kind)
    # Road plane point on the raised side: the ray met the curb face where it crossed the boundary.
    face, up = rest[raised0], raised0
    if len(face):
        cos_in = np.maximum(ux[face] * nx[up] + uy[face] * ny[up], _MIN_CROSSING_COS)
        back = np.minimum(dist0[up] / cos_in, r0[bi[face]] - r1[bi[face]])
        t_flat[face] = (r0[bi[face]] - back) / rays.cos_e[down[bi[face]]]
        s_flat[face] = SURFACE_IDS["curb"]
    t_out[down] = t_flat.reshape(len(down), na)
    surf[down] = s_flat.reshape(len(down), na)
    return t_out, surf


def _reflectivity(cfg: LidarConfig) -> F64:
    return np.array([getattr(cfg, f"reflectivity_{name}") for name in SURFACES])


def _frame(world: MapWorld, pose: Pose | Frame) -> Frame:
    if isinstance(pose, Pose):
        return world.pose_to_world(pose)
    x, y, yaw = pose
    return float(x), float(y), float(yaw)


def simulate(
    world: MapWorld,
    pose: Pose | Frame,
    occluders: Occluders | None = None,
    cfg: LidarConfig | None = None,
    rng: np.random.Generator | int | None = None,
) -> Sweep:
    """One sweep at ``pose`` (WGS84 ``Pose`` or world-frame ``(x, y, yaw)``) with world-frame ``occluders``.

    ``rng``: a Generator (used and advanced) or a seed; None is seed 0. Same inputs, same points."""
    cfg = cfg or LidarConfig()
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(0 if rng is None else rng)
    rays = _rays(cfg)
    frame = _frame(world, pose)
    t, surf = _ground_hits(FrameGround(world, frame, cfg), rays, cfg)
    if occluders is not None and len(occluders):
        t_box, s_box = _box_hits(occluders.transformed(*frame), rays, cfg)
        nearer = t_box < t
        t, surf = np.where(nearer, t_box, t), np.where(nearer, s_box, surf)
    wp = cfg.weather_params
    if wp.clutter_fraction > 0:
        droplet = rng.random(t.shape) < wp.clutter_fraction
        t_c = rng.uniform(cfg.min_range_m, max(wp.clutter_max_range_m, cfg.min_range_m), t.shape)
        hit = droplet & (t_c < t)
        t, surf = np.where(hit, t_c, t), np.where(hit, SURFACE_IDS["clutter"], surf)
    beam, col = np.nonzero((t >= cfg.min_range_m) & (t <= cfg.max_range_m))
    r, s = t[beam, col], surf[beam, col]
    survive = (1.0 - wp.dropout) * np.exp(-2.0 * wp.extinction_per_m * r)
    keep = rng.random(len(r)) < survive
    beam, col, r, s = beam[keep], col[keep], r[keep], s[keep]
    n = len(r)
    r_noisy = np.maximum(r + rng.normal(0.0, math.hypot(cfg.range_noise_m, wp.range_noise_m), n), 0.0)
    ce, se = rays.cos_e[beam], rays.sin_e[beam]
    intensity = _reflectivity(cfg)[s] * (1.0 + cfg.reflectivity_rel_sd * rng.standard_normal(n))
    intensity *= (1.0 - cfg.intensity_range_falloff * r / cfg.max_range_m) * wp.intensity_scale
    intensity *= np.exp(-2.0 * wp.extinction_per_m * r)
    if wp.intensity_noise > 0:
        intensity += rng.normal(0.0, wp.intensity_noise, n)
    pts = np.empty((n, 4), dtype=np.float32)
    pts[:, 0] = r_noisy * ce * rays.cos_a[col]
    pts[:, 1] = r_noisy * ce * rays.sin_a[col]
    pts[:, 2] = cfg.sensor_height_m + r_noisy * se
    pts[:, 3] = np.clip(intensity, 0.0, 1.0)
    return Sweep(pts, s.astype(np.int8), beam.astype(np.int16), col.astype(np.int16))


def simulate_sweep(
    world: MapWorld,
    pose: Pose | Frame,
    occluders: Occluders | None = None,
    cfg: LidarConfig | None = None,
    rng: np.random.Generator | int | None = None,
) -> NDArray[np.float32]:
    """(N, 4) float32 x, y, z, intensity in the ego frame; see ``simulate`` for the per-point labels."""
    return simulate(world, pose, occluders, cfg, rng).points
