"""LiDAR frames simulated from the map: rays from a roof rig onto a flat road with raised sidewalks, several
sweeps accumulated into one ego frame.

API (everything in the ego frame of the frame's pose: x forward, y left, z up from the road surface)::

    from model.priorbench.lidar import SweepAt, accumulation_poses, simulate_frame, simulate_sweep, simulate
    from model.priorbench.lidar_config import LidarConfig, lidar_preset
    from model.priorbench.occluders import frame_occluders, load_av2_tracks

    tracks = load_av2_tracks(log_dir, world)            # None when the log has no annotations.feather
    occ = frame_occluders(world, pose, rng, tracks, timestamp_ns)   # real cuboids, else sampled on lanes
    poses = accumulation_poses(times_s, x, y, yaw, i, cfg)          # (world pose, lag) of frame i's sweeps
    frame = simulate_frame(world, [SweepAt(f, lag, occ.moved(-lag)) for f, lag in poses], cfg, rng)
    frame.cloud                                         # (N, 5) float32 x y z intensity lag
    pts = simulate_sweep(world, pose, occ, LidarConfig(weather="rain"), rng)   # one sweep, (N, 4)
    sweep = simulate(world, pose, occ, cfg, seed)       # the same points plus surface / beam / column / lag

``pose`` is a WGS84 ``GeoPose`` or a world-frame ``(x, y, yaw)``; occluders are world-frame boxes; ``rng`` is
a ``numpy.random.Generator`` (its state advances) or an int seed; equal inputs give identical arrays.

One ray per (sweep, unit, beam, azimuth step), directions fixed per config and turned / shifted per sweep
into the frame's ego frame. Per ray, analytically: the hit with the raised plane z = curb height (a return
there if that point is on the non-drivable side of its nearest boundary), else the hit with the road plane
z = 0 (a return there if it is on the road side; if it is on the raised side the ray met the curb's vertical
face in between, placed where the ray crosses the boundary), and the nearest entry into any occluder box
(slab test over the rays within the box's angular extent only). The nearest of these wins, so nothing behind
a box returns. Then range noise, weather (clutter near the sensor, dropout, Beer-Lambert extinction),
intensity from the material, and one point per voxel (the newest). docs/priorbench.md ("LiDAR simulator")
lists the numbers and the simplifications.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from model.geometry.frames import GeoPose
from model.priorbench.ground import FrameGround, WorldPose
from model.priorbench.lidar_config import LidarConfig, WeatherParams
from model.priorbench.occluders import KINDS, Occluders
from model.worlds.world import MapWorld

F64 = NDArray[np.float64]

SURFACES = ("asphalt", "paint", "crossing", "sidewalk", "curb", *KINDS, "clutter")
SURFACE_IDS = {name: i for i, name in enumerate(SURFACES)}
_BOX0 = SURFACE_IDS[KINDS[0]]  # box kinds follow KINDS order
_MIN_CROSSING_COS = 0.1  # a ray nearly parallel to a curb: cap the back-off to the curb face


@dataclass(frozen=True)
class Sweep:
    """Simulated returns: ``points`` (N, 4) float32 x, y, z, intensity in the ego frame (x forward, y left,
    ground z = 0); per point the ``surface`` it came from (index into SURFACES), its ``beam`` (unit u's beam j is
    u * beams_per_unit + j, 0 = top of the top unit), azimuth ``column`` (0 = straight ahead of its sensor,
    counter-clockwise) and time ``lag`` (seconds before the frame's own sweep; 0 for it)."""

    points: NDArray[np.float32]
    surface: NDArray[np.int8]
    beam: NDArray[np.int16]
    column: NDArray[np.int16]
    lag: NDArray[np.float32]

    @property
    def cloud(self) -> NDArray[np.float32]:
        """(N, 5) float32 x, y, z, intensity, lag: what a frame stores."""
        return np.concatenate([self.points, self.lag[:, None]], axis=1)


@dataclass(frozen=True)
class SweepAt:
    """One sweep of an accumulated frame: the sensor's world-frame pose then, its lag behind the frame (s) and
    the world-frame occluders then."""

    frame: WorldPose
    lag_s: float
    occluders: Occluders | None = None


@dataclass(frozen=True)
class _Rays:
    """One unit's rays (azimuth phase not applied): elevations (B,) top first, azimuths (A,) from 0."""

    cos_e: F64  # (B,)
    sin_e: F64
    cos_a: F64  # (A,)
    sin_a: F64
    step: float  # azimuth step, radians


@dataclass(frozen=True)
class _Rig:
    """All units' rays stacked unit-major: per beam (B_all,) elevation and mount height, per ray (B_all, A)
    the horizontal direction with the unit's azimuth phase."""

    unit: _Rays
    cos_e: F64  # (B_all,)
    sin_e: F64
    height: F64
    cos_a: F64  # (B_all, A)
    sin_a: F64
    offsets: F64  # (U,) radians


@lru_cache(maxsize=16)
def _rig(cfg: LidarConfig) -> _Rig:
    e = np.radians(np.asarray(cfg.elevations_deg()))
    n = cfg.azimuth_steps
    a = np.arange(n) * (2.0 * math.pi / n)
    unit = _Rays(np.cos(e), np.sin(e), np.cos(a), np.sin(a), 2.0 * math.pi / n)
    u, bu = cfg.num_units, len(e)
    off = np.radians(np.asarray(cfg.unit_azimuth_offsets_deg, dtype=np.float64))
    az = a[None, :] + np.repeat(off, bu)[:, None]  # (B_all, A)
    return _Rig(unit, np.tile(unit.cos_e, u), np.tile(unit.sin_e, u),
                np.repeat(np.asarray(cfg.unit_heights_m, dtype=np.float64), bu), np.cos(az), np.sin(az), off)  # fmt: skip


def _safe(d: F64) -> F64:
    return np.where(np.abs(d) < 1e-12, np.copysign(1e-12, d), d)


def _box_hits(boxes: Occluders, group: NDArray[np.int64], h: F64, rays: _Rays,
              cfg: LidarConfig) -> tuple[NDArray[np.int64], F64, NDArray[np.int8]]:  # fmt: skip
    """Every (box, ray) pair where the ray enters the box: the ray as a flat index into (G, B, A), the range
    of the entry and that box's surface id (the nearest entry per ray is the caller's to pick).

    A group is one (sweep, unit): box b is in the frame of its group's sensor (column 0 along x), which
    stands ``h[b]`` above the ground. Each box is tested only against the rays of its angular window
    (azimuth interval of its bounding circle, elevations from its bottom to its top): all (box, ray) pairs of
    all windows of all groups in one vectorized slab test.
    """
    nb, na = len(rays.cos_e), len(rays.cos_a)
    none = np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0, dtype=np.int8)
    cx, cy = boxes.xy[:, 0], boxes.xy[:, 1]
    length, width, height = boxes.size[:, 0], boxes.size[:, 1], boxes.size[:, 2]
    dist, half_diag = np.hypot(cx, cy), np.hypot(length, width) / 2
    use = np.flatnonzero((dist - half_diag <= cfg.max_range_m) & (dist > half_diag))  # sensor inside: skip
    if not len(use):
        return none
    cx, cy, length, width, height = cx[use], cy[use], length[use], width[use], height[use]
    dist, half_diag, yaw, h, group = dist[use], half_diag[use], boxes.yaw[use], h[use], group[use]
    centre, spread = np.arctan2(cy, cx), np.arcsin(half_diag / dist)
    c_lo = np.floor((centre - spread) / rays.step).astype(np.int64)
    c_cnt = np.ceil((centre + spread) / rays.step).astype(np.int64) - c_lo + 1
    dmin = np.maximum(dist - half_diag, 1e-3)
    e_lo = np.arctan2(-h, dmin)
    e_hi = np.arctan2(height - h, np.where(height > h, dmin, dist + half_diag))
    elev = np.arctan2(rays.sin_e, rays.cos_e)  # descending from beam 0
    b_lo = np.searchsorted(-elev, -e_hi - 1e-9)
    b_cnt = np.searchsorted(-elev, -e_lo + 1e-9, side="right") - b_lo
    # The slab test factorised: the horizontal slabs per (box, column), the vertical one per (box, beam) as a
    # horizontal-distance interval; a ray is in the box where both intervals overlap (d: horizontal distance).
    ok = b_cnt > 0
    c_cnt = np.where(ok, c_cnt, 0)
    owner = np.repeat(np.arange(len(use)), c_cnt)  # (P,) one (box, column) pair each
    col = (c_lo[owner] + np.arange(c_cnt.sum()) - np.repeat(np.cumsum(c_cnt) - c_cnt, c_cnt)) % na
    c, s = np.cos(yaw), np.sin(yaw)
    ox, oy = -cx * c - cy * s, cx * s - cy * c  # the sensor (0, 0) in each box's frame
    ca, sa, co, so = rays.cos_a[col], rays.sin_a[col], c[owner], s[owner]
    lx, ly = _safe(ca * co + sa * so), _safe(-ca * so + sa * co)
    hl, hw, oxo, oyo = length[owner] / 2, width[owner] / 2, ox[owner], oy[owner]
    tx1, tx2 = (-hl - oxo) / lx, (hl - oxo) / lx
    ty1, ty2 = (-hw - oyo) / ly, (hw - oyo) / ly
    d_in = np.maximum(np.minimum(tx1, tx2), np.minimum(ty1, ty2))
    d_out = np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2))
    live = np.flatnonzero((d_in <= d_out) & (d_out > 0.0))
    owner, col, d_in, d_out = owner[live], col[live], d_in[live], d_out[live]
    tan = _safe(rays.sin_e / rays.cos_e)[None, :]  # (1, B)
    hb, top = h[:, None], height[:, None]
    down = tan < 0
    z_lo = np.where(down, (hb - top) / -tan, -np.inf)  # (boxes, B): horizontal distances where 0 <= z <= top
    z_hi = np.where(down, hb / -tan, (top - hb) / tan)
    bc = b_cnt[owner]
    pq = np.repeat(np.arange(len(owner)), bc)  # (Q,) one (box, column, beam) each
    beam = b_lo[owner][pq] + np.arange(bc.sum()) - np.repeat(np.cumsum(bc) - bc, bc)
    ob = owner[pq]
    d_e = np.maximum(d_in[pq], z_lo[ob, beam])
    hit = np.flatnonzero((d_e <= np.minimum(d_out[pq], z_hi[ob, beam])) & (d_e > 0.0))
    pq, beam, ob, d_e = pq[hit], beam[hit], ob[hit], d_e[hit]
    ray, t = (group[ob] * nb + beam) * na + col[pq], d_e / rays.cos_e[beam]
    kind = boxes.kind[use]
    kind_id = np.full(len(use), -1, dtype=np.int8)
    for i, name in enumerate(KINDS):
        kind_id[kind == name] = _BOX0 + i
    if (kind_id < 0).any():
        raise ValueError(f"occluder kind {str(kind[np.argmax(kind_id < 0)])!r} is not one of {KINDS}")
    return ray, t, kind_id[ob]


def _ground_hits(
    ground: FrameGround, rig: _Rig, cfg: LidarConfig, origin: F64, yaw: F64
) -> tuple[F64, NDArray[np.int8]]:
    """Per ray of every sweep (K, B_all, A): range of the ground / sidewalk / curb-face return (inf: none in
    range) and its surface. Sweep k's sensor stands at ``origin[k]`` (x, y) turned by ``yaw[k]`` in the frame
    of ``ground``: all K sweeps look up the one frame's rasters."""
    k_n, na = len(origin), rig.cos_a.shape[1]
    t_out = np.full((k_n, len(rig.cos_e), na), np.inf)
    surf = np.full(t_out.shape, -1, dtype=np.int8)
    hc = cfg.curb_height_m
    down = np.flatnonzero(rig.sin_e < 0)
    t1 = (rig.height[down] - hc) / -rig.sin_e[down]  # range to the raised plane, per beam
    down, t1 = down[t1 <= cfg.max_range_m], t1[t1 <= cfg.max_range_m]
    if not len(down):
        return t_out, surf
    t0 = rig.height[down] / -rig.sin_e[down]
    r1, r0 = t1 * rig.cos_e[down], t0 * rig.cos_e[down]
    cd, sd = np.cos(yaw)[:, None, None], np.sin(yaw)[:, None, None]
    ca, sa = rig.cos_a[down][None], rig.sin_a[down][None]  # (1, D, A)
    # (K, D, A) ray directions in the frame's ego frame (ca cd - sa sd, sa cd + ca sd), in place.
    ux3, tmp = ca * cd, sa * sd
    ux3 -= tmp
    uy3 = sa * cd
    np.multiply(ca, sd, out=tmp)
    uy3 += tmp
    shape = ux3.shape
    ox3, oy3 = origin[:, 0, None, None], origin[:, 1, None, None]
    x3, y3 = np.multiply(r1[:, None], ux3, out=tmp), r1[:, None] * uy3  # where each ray meets the raised plane
    x3 += ox3
    y3 += oy3
    raised1 = ground.raised_mask(x3.ravel(), y3.ravel()).reshape(shape)
    np.multiply(r0[:, None], ux3, out=x3)  # now where it meets the road plane
    np.multiply(r0[:, None], uy3, out=y3)
    x3 += ox3
    y3 += oy3
    # Raised-plane hits; every other ray first taken as a road-plane hit (where that is in range), the curb
    # faces among them corrected below.
    t_flat = np.where(raised1, t1[:, None], np.where(t0 <= cfg.max_range_m, t0, np.inf)[:, None]).ravel()
    s_flat = np.where(raised1, np.int8(SURFACE_IDS["sidewalk"]), np.int8(-1)).ravel()
    rest_mask = ~raised1
    if (t0 > cfg.max_range_m).any():
        rest_mask &= (t0 <= cfg.max_range_m)[:, None]
    rest = np.flatnonzero(rest_mask)
    x0, y0 = x3.ravel()[rest], y3.ravel()[rest]
    k0 = ground.curb_cells(x0, y0)
    raised0 = ground.raised_mask(x0, y0, k0)
    # On the road: paint, crossing or asphalt.
    on = ~raised0
    road, x_on, y_on = rest[on], x0[on], y0[on]
    kind = np.where(ground.paint_at(x_on, y_on), np.int8(SURFACE_IDS["paint"]), np.int8(SURFACE_IDS["asphalt"]))
    s_flat[road] = np.where(ground.crossing_at(x_on, y_on, k0[on]), np.int8(SURFACE_IDS["crossing"]), kind)
    # Road plane point on the raised side: the ray met the curb face where it crossed the boundary.
    face = rest[raised0]
    if len(face):
        b_f = face // shape[2] % shape[1]
        _, dist0, nx, ny = ground.raised_at(x0[raised0], y0[raised0], k0[raised0])
        cos_in = np.maximum(ux3.ravel()[face] * nx + uy3.ravel()[face] * ny, _MIN_CROSSING_COS)
        back = np.minimum(dist0 / cos_in, r0[b_f] - r1[b_f])
        t_flat[face] = (r0[b_f] - back) / rig.cos_e[down[b_f]]
        s_flat[face] = SURFACE_IDS["curb"]
    t_out[:, down] = t_flat.reshape(shape)
    surf[:, down] = s_flat.reshape(shape)
    return t_out, surf


def _reflectivity(cfg: LidarConfig) -> F64:
    return np.array([getattr(cfg, f"reflectivity_{name}") for name in SURFACES])


def _frame(world: MapWorld, pose: GeoPose | WorldPose) -> WorldPose:
    if isinstance(pose, GeoPose):
        return world.pose_to_world(pose)
    x, y, yaw = pose
    return float(x), float(y), float(yaw)


def simulate(
    world: MapWorld,
    pose: GeoPose | WorldPose,
    occluders: Occluders | None = None,
    cfg: LidarConfig | None = None,
    rng: np.random.Generator | int | None = None,
) -> Sweep:
    """One sweep at ``pose`` (WGS84 ``GeoPose`` or world-frame ``(x, y, yaw)``) with world-frame ``occluders``
    (no accumulation, whatever ``cfg.sweeps``; ``cfg.voxel_m`` still applies).

    ``rng``: a Generator (used and advanced) or a seed; None is seed 0. Same inputs, same points."""
    return simulate_frame(world, [SweepAt(_frame(world, pose), 0.0, occluders)], cfg, rng)


def simulate_frame(
    world: MapWorld,
    sweeps: Sequence[SweepAt],
    cfg: LidarConfig | None = None,
    rng: np.random.Generator | int | None = None,
) -> Sweep:
    """An accumulated frame: every sweep of ``sweeps`` (the first is the frame's own, lag 0) simulated from
    its own pose and occluders, all carried into the ego frame of the first; newest points first, then one
    point per ``cfg.voxel_m`` voxel (the newest) when that is > 0. The ground rasters are built once, for the
    first pose, reaching as far as the farthest earlier sensor stood."""
    cfg = cfg or LidarConfig()
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(0 if rng is None else rng)
    rig = _rig(cfg)
    x0, y0, yaw0 = sweeps[0].frame
    c0, s0 = math.cos(yaw0), math.sin(yaw0)
    rel = np.array([[(f.frame[0] - x0) * c0 + (f.frame[1] - y0) * s0,
                     -(f.frame[0] - x0) * s0 + (f.frame[1] - y0) * c0,
                     f.frame[2] - yaw0] for f in sweeps])  # fmt: skip  # (K, 3) sensor poses, frame ego
    origin, dyaw = rel[:, :2], rel[:, 2]
    reach = float(np.hypot(origin[:, 0], origin[:, 1]).max())
    t, surf = _ground_hits(FrameGround(world, sweeps[0].frame, cfg, reach), rig, cfg, origin, dyaw)  # (K, B, A)
    # Boxes of every (sweep, unit) in that sensor's frame, its column 0 along x: one slab test for all.
    parts, group, height = [], [], []
    for k, sw in enumerate(sweeps):
        if sw.occluders is None or not len(sw.occluders):
            continue
        for u, off in enumerate(rig.offsets):
            x, y, yaw = sw.frame
            parts.append(sw.occluders.transformed(x, y, yaw + float(off)))
            group.append(np.full(len(sw.occluders), k * cfg.num_units + u))
            height.append(np.full(len(sw.occluders), cfg.unit_heights_m[u]))
    if parts:
        ray, t_box, s_box = _box_hits(Occluders.concat(parts), np.concatenate(group), np.concatenate(height),
                                      rig.unit, cfg)  # fmt: skip
        t_flat, s_flat = t.reshape(-1), surf.reshape(-1)  # (K, U * B, A) flat: groups are unit-major beams
        t_ground = t_flat[ray]
        np.minimum.at(t_flat, ray, t_box)  # the nearest of the ground and every box entry, per ray
        win = (t_box == t_flat[ray]) & (t_box < t_ground)  # a box entry nearer than the ground, no box nearer
        s_flat[ray[win]] = s_box[win]
    wp = cfg.weather_params
    if wp.clutter_fraction > 0:
        _add_clutter(t, surf, wp, cfg.min_range_m, rng)
    k_n, n_beams, na = t.shape
    flat = np.flatnonzero((t >= cfg.min_range_m) & (t <= cfg.max_range_m))
    r = t.ravel()[flat]
    if wp.dropout > 0 or wp.extinction_per_m > 0:  # survival with the Beer-Lambert factor exp(-2 alpha r)
        kept = np.flatnonzero(rng.random(len(r)) < (1.0 - wp.dropout) * np.exp(-2.0 * wp.extinction_per_m * r))
        flat, r = flat[kept], r[kept]
    s = surf.ravel()[flat]
    n = len(r)
    r_noisy = rng.standard_normal(n)  # r + sd * N(0, 1), at least 0, in place
    r_noisy *= math.hypot(cfg.range_noise_m, wp.range_noise_m)
    r_noisy += r
    np.maximum(r_noisy, 0.0, out=r_noisy)
    # Every draw is taken for all n returns (the stream stays that of one draw per return), but only the
    # points that the voxel grid keeps get an intensity.
    rel = rng.standard_normal(n)
    extra = rng.standard_normal(n) if wp.intensity_noise > 0 else None  # the draws of normal(0, sd, n), unscaled
    # The returns come sweep by sweep (flat is ascending): sweep k's are first[k]:first[k + 1]. From here
    # flat holds the ray within its sweep.
    first = np.searchsorted(flat, np.arange(k_n + 1) * (n_beams * na))
    cd, sd = np.cos(dyaw), np.sin(dyaw)
    for k in range(1, k_n):
        flat[first[k] : first[k + 1]] -= k * (n_beams * na)
    ray = flat
    beam = ray // na
    pts = np.empty((n, 4), dtype=np.float32)
    horiz = rig.cos_e[beam]
    horiz *= r_noisy
    ca, sa = rig.cos_a.ravel()[ray], rig.sin_a.ravel()[ray]
    for k in range(k_n):  # the ray's direction in the frame's ego frame, scaled and shifted by its sensor's
        part = slice(first[k], first[k + 1])
        c_k, s_k, h_k = ca[part], sa[part], horiz[part]
        ux, uy = c_k * cd[k], s_k * cd[k]
        ux -= s_k * sd[k]
        uy += c_k * sd[k]
        ux *= h_k
        uy *= h_k
        ux += origin[k, 0]
        uy += origin[k, 1]
        pts[part, 0], pts[part, 1] = ux, uy
    z = rig.sin_e[beam]
    z *= r_noisy
    z += rig.height[beam]
    pts[:, 2] = z
    sel: NDArray[np.int64] | slice = slice(None)
    if cfg.voxel_m > 0 and n:
        sel = _newest_per_voxel(pts, cfg.voxel_m, cfg.max_range_m + reach + max(cfg.unit_heights_m))
        pts, s, ray, r = pts[sel], s[sel], ray[sel], r[sel]
        first = np.searchsorted(sel, first)
    intensity = _reflectivity(cfg)[s] * (1.0 + cfg.reflectivity_rel_sd * rel[sel])
    intensity *= (1.0 - cfg.intensity_range_falloff / cfg.max_range_m * r) * wp.intensity_scale
    if wp.extinction_per_m > 0:  # the survival draw's factor, for the kept points only
        intensity *= np.exp(-2.0 * wp.extinction_per_m * r)
    if extra is not None:
        intensity += wp.intensity_noise * extra[sel]
    pts[:, 3] = np.clip(intensity, 0.0, 1.0)
    beam, col = np.divmod(ray, na)
    lag = np.repeat(np.asarray([sw.lag_s for sw in sweeps], dtype=np.float32), np.diff(first))
    return Sweep(pts, s.astype(np.int8), beam.astype(np.int16), col.astype(np.int16), lag)


_DOUBLE_BITS = 53  # numpy's next_double: (64-bit word >> 11) * 2**-53


def _add_clutter(
    t: F64, surf: NDArray[np.int8], wp: WeatherParams, min_range_m: float, rng: np.random.Generator
) -> None:
    """Droplet returns, in place (t and surf are the frame's own (K, B, A) arrays): a ray whose
    ``random() < clutter_fraction`` returns at ``uniform(min_range_m, clutter_max_range_m)`` where that is nearer.

    The draws are those of ``rng.random(t.shape)`` then ``rng.uniform(..., t.shape)``, taken as raw words of the
    same stream: the threshold is compared on the words, and a uniform is only made for the few rays that drew a
    droplet. With numpy's 64-bit generators (``default_rng``'s PCG64), whose doubles are ``word >> 11``, the points
    and the stream after them are those of the two calls."""
    size, shift = t.size, 64 - _DOUBLE_BITS
    raw = rng.bit_generator.random_raw(2 * size)
    # k * 2**-53 < f  <=>  k < ceil(f * 2**53)  <=>  word < ceil(f * 2**53) << 11, for the word's k = word >> 11
    cut = np.uint64(math.ceil(wp.clutter_fraction * 2.0**_DOUBLE_BITS) << shift)
    ray = np.flatnonzero(raw[:size] < cut)
    lo, hi = min_range_m, max(wp.clutter_max_range_m, min_range_m)
    t_c = (raw[size + ray] >> np.uint64(shift)).astype(np.float64)
    t_c *= 1.0 / 2.0**_DOUBLE_BITS
    t_c *= hi - lo  # numpy's uniform: low + (high - low) * next_double
    t_c += lo
    t_flat, s_flat = t.reshape(-1), surf.reshape(-1)
    near = t_c < t_flat[ray]
    ray = ray[near]
    t_flat[ray] = t_c[near]
    s_flat[ray] = SURFACE_IDS["clutter"]


_INDEX_BITS = 20  # a frame's rays number below 2^20 (5 sweeps x 64 beams x 1800 columns = 576k)


def _newest_per_voxel(pts: NDArray[np.float32], voxel_m: float, reach_m: float) -> NDArray[np.int64]:
    """Indices (ascending) of the first point of every voxel; points come newest first, so the newest.

    Every point lies within ``reach_m`` of the origin on each axis. One sort of int64 words (voxel number << 20
    | point index): the first word of each voxel's run holds its smallest index. Where the voxel numbers do
    not fit beside the index (tiny voxels), ``np.unique`` instead."""
    half = int(math.ceil(reach_m / voxel_m)) + 1
    span = 2 * half + 1
    inv = np.float32(1.0 / voxel_m)
    # (qx * span + qy) * span + qz, each q = floor(coordinate / voxel) + half, in place in int64 (exact), the
    # three q through one float32 buffer.
    q = np.multiply(pts[:, 0], inv)
    vox = np.floor(q, out=q).astype(np.int64)
    for a in (1, 2):
        vox *= span
        np.multiply(pts[:, a], inv, out=q)
        vox += np.floor(q, out=q).astype(np.int64)
    vox += (half * span + half) * span + half
    n = len(pts)
    if n < (1 << _INDEX_BITS) and span**3 < (1 << (62 - _INDEX_BITS)):
        word = vox
        word <<= _INDEX_BITS
        word |= np.arange(n)
        word.sort()
        first = np.ones(n, dtype=bool)
        np.greater_equal(word[1:] ^ word[:-1], 1 << _INDEX_BITS, out=first[1:])  # a new voxel number
        keep = np.zeros(n, dtype=bool)
        keep[word[first] & ((1 << _INDEX_BITS) - 1)] = True
        return np.flatnonzero(keep)
    _, idx = np.unique(vox, return_index=True)
    return np.sort(idx)


def accumulation_poses(
    times_s: F64, x: F64, y: F64, yaw: F64, i: int, cfg: LidarConfig
) -> list[tuple[WorldPose, float]]:
    """(world-frame sensor pose, lag) of every sweep of frame ``i`` of a trip (pose arrays at ``times_s``):
    lags 0, 1 / rate_hz, ...; the poses of earlier times interpolated along the trip's own poses (yaw
    unwrapped). Before the trip's first pose there is no sweep: a frame near the start accumulates fewer."""
    t = float(times_s[i]) - np.asarray(cfg.lags_s)
    t = t[t >= float(times_s[0]) - 1e-9]
    lo = max(0, int(np.searchsorted(times_s, t.min())) - 1)
    ts, yw = times_s[lo : i + 1], np.unwrap(yaw[lo : i + 1])
    px, py, pyaw = np.interp(t, ts, x[lo : i + 1]), np.interp(t, ts, y[lo : i + 1]), np.interp(t, ts, yw)
    return [
        ((float(a), float(b), float(c)), float(lag)) for a, b, c, lag in zip(px, py, pyaw, cfg.lags_s, strict=False)
    ]


def simulate_sweep(
    world: MapWorld,
    pose: GeoPose | WorldPose,
    occluders: Occluders | None = None,
    cfg: LidarConfig | None = None,
    rng: np.random.Generator | int | None = None,
) -> NDArray[np.float32]:
    """(N, 4) float32 x, y, z, intensity in the ego frame; see ``simulate`` for the per-point labels."""
    return simulate(world, pose, occluders, cfg, rng).points
