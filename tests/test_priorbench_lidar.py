"""The LiDAR sweep simulator (model/priorbench/lidar.py): paint, curbs, occluder shadows, weather, determinism,
the two-unit 64-beam rig, and accumulation of past sweeps (poses, the lag channel, moving occluders).

Most tests use one hand-made straight road (world x along the road, pose at the origin facing +x); the
real-data tests use the AV2 log with tracked cuboids.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import shapely

from model.conventions import BOUNDARY, CENTERLINE, DIVIDER, LAYER_HD, PED_CROSSING
from model.priorbench.lidar import (
    SURFACE_IDS,
    SweepAt,
    _add_clutter,
    accumulation_poses,
    simulate,
    simulate_frame,
    simulate_sweep,
)
from model.priorbench.lidar_config import HDL32, VLP32C_ELEVATIONS_DEG, LidarConfig, lidar_preset
from model.priorbench.occluders import (
    Occluders,
    frame_occluders,
    load_av2_tracks,
    sample_occluders,
)
from model.worlds.world import MapWorld
from tests.data_required import require_data
from tests.worlds.worlds_helpers import line, make_world, rect

HALF_ROAD = 7.0  # road from y = -7 to 7, kerbs there
CROSSING_X = (15.0, 19.0)
ORIGIN_FRAME = (0.0, 0.0, 0.0)
AV2_TRACKED = "av2/adcf7d18-0510-35b0-a2fa-b4cea13a6d76"
AV2_UNTRACKED = "av2/3bffdcff-c3a7-38b6-a0f2-64196d130958"


def _road_world() -> MapWorld:
    """Straight two-lane road along x in [-120, 120]: solid centre divider at y = 0, kerbs at y = +-7, lane
    centerlines at y = +-1.75 (they tell the line source which side of a kerb is road) and a crossing."""
    xs = (-120.0, 120.0)
    return make_world(
        [
            (LAYER_HD, DIVIDER, line((xs[0], 0.0), (xs[1], 0.0)), {"mark_type": "SOLID_WHITE"}),
            (LAYER_HD, BOUNDARY, line((xs[0], HALF_ROAD), (xs[1], HALF_ROAD)), {}),
            (LAYER_HD, BOUNDARY, line((xs[1], -HALF_ROAD), (xs[0], -HALF_ROAD)), {}),
            (LAYER_HD, CENTERLINE, line((xs[0], -1.75), (xs[1], -1.75)), {}),
            (LAYER_HD, CENTERLINE, line((xs[1], 1.75), (xs[0], 1.75)), {}),
            (LAYER_HD, PED_CROSSING, rect(CROSSING_X[0], -HALF_ROAD, CROSSING_X[1], HALF_ROAD), {}),
        ]
    )


@pytest.fixture(scope="module")
def road() -> MapWorld:
    return _road_world()


@pytest.fixture(scope="module")
def data() -> Path:
    return require_data()


def _bus_ahead(x: float = 12.0, y: float = -1.75) -> Occluders:
    """A bus taller than the sensor, so no ray passes over it."""
    return Occluders(np.array([[x, y]]), np.array([0.0]), np.array([[12.0, 2.55, 3.2]]), np.array(["bus"]))


def _driving(speed: float, cfg: LidarConfig, occ: Occluders | None = None) -> list[SweepAt]:
    """The road driven along +x at ``speed``: the frame at the origin, earlier sweeps behind it."""
    return [SweepAt((-speed * lag, 0.0, 0.0), lag, None if occ is None else occ.moved(-lag)) for lag in cfg.lags_s]


# ------------------------------------------------------------------------------------------ output form
def test_output_is_float32_n_by_4_near_30k_points_with_the_32_beam_unit(road: MapWorld) -> None:
    pts = simulate_sweep(road, ORIGIN_FRAME, cfg=HDL32, rng=0)
    assert pts.dtype == np.float32 and pts.ndim == 2 and pts.shape[1] == 4
    assert 27_000 <= len(pts) <= 33_000, len(pts)
    assert np.isfinite(pts).all()
    r = np.hypot(pts[:, 0], pts[:, 1])
    assert r.max() <= LidarConfig().max_range_m + 0.5
    assert ((pts[:, 3] >= 0) & (pts[:, 3] <= 1)).all()
    assert lidar_preset("hdl32") == HDL32 and (HDL32.total_beams, HDL32.sweeps, HDL32.voxel_m) == (32, 1, 0.0)
    with pytest.raises(ValueError, match="preset"):
        lidar_preset("velodyne")


def test_default_rig_is_two_stacked_vlp32c_units(road: MapWorld) -> None:
    cfg = LidarConfig()
    assert (cfg.num_units, cfg.beams_per_unit, cfg.total_beams, cfg.rate_hz) == (2, 32, 64, 10.0)
    assert cfg.elevations_deg() == list(VLP32C_ELEVATIONS_DEG) and max(VLP32C_ELEVATIONS_DEG) == 15.0
    sweep = simulate(road, ORIGIN_FRAME, cfg=cfg, rng=0)
    assert (sweep.beam < 32).any() and sweep.beam.max() == 63 and (sweep.lag == 0).all()  # both units
    # Each unit's steepest beam (-25 deg) rings the ground at its own mount height / tan(25 deg).
    ground = (sweep.surface == SURFACE_IDS["asphalt"]) | (sweep.surface == SURFACE_IDS["paint"])
    for u, h in enumerate(cfg.unit_heights_m):
        ring = ground & (sweep.beam == u * 32 + 31)
        r = np.hypot(sweep.points[ring, 0], sweep.points[ring, 1])
        assert len(r) > 100 and np.median(r) == pytest.approx(h / math.tan(math.radians(25.0)), rel=0.01)
    # 22 rings on the ground between 20 and 80 m against the 32-beam unit's 3: far more far returns.
    old = simulate_sweep(road, ORIGIN_FRAME, cfg=HDL32, rng=0)
    far = (np.hypot(sweep.points[:, 0], sweep.points[:, 1]) > 20).sum()
    assert far > 3 * (np.hypot(old[:, 0], old[:, 1]) > 20).sum()


def test_pose_and_world_frame_give_the_same_sweep(road: MapWorld) -> None:
    pose = road.world_to_pose(5.0, 1.0, 0.3)
    a = simulate_sweep(road, pose, rng=3)
    b = simulate_sweep(road, road.pose_to_world(pose), rng=3)
    assert np.array_equal(a, b)


def test_beams_and_azimuth_are_configurable(road: MapWorld) -> None:
    cfg = lidar_preset("hdl32", num_beams=16, azimuth_res_deg=0.4)
    sweep = simulate(road, ORIGIN_FRAME, cfg=cfg, rng=0)
    assert sweep.beam.max() < 16 and sweep.column.max() < cfg.azimuth_steps == 900
    assert len(sweep.points) < len(simulate_sweep(road, ORIGIN_FRAME, cfg=HDL32, rng=0)) / 2


def test_bad_weather_name_is_rejected() -> None:
    with pytest.raises(ValueError, match="weather"):
        LidarConfig(weather="snow")


# ---------------------------------------------------------------------------------------------- ground
def test_paint_is_bright_where_paint_is_and_asphalt_dark(road: MapWorld) -> None:
    pts = simulate_frame(road, _driving(8.0, LidarConfig()), rng=1).points  # a frame of 5 sweeps
    x, y, i = pts[:, 0], pts[:, 1], pts[:, 3]
    between = (x > 3.0) & (x < CROSSING_X[0] - 1.0)  # ahead, before the crossing
    on_line = between & (np.abs(y) < 0.06)  # the divider is 15 cm wide around y = 0
    asphalt = between & (np.abs(y) > 1.0) & (np.abs(y) < HALF_ROAD - 1.0)
    assert on_line.sum() >= 20 and asphalt.sum() >= 500
    assert np.median(i[on_line]) > 0.4
    assert np.median(i[asphalt]) < 0.15
    assert np.quantile(i[asphalt], 0.99) < np.median(i[on_line])


def test_crossing_is_bright_across_the_road(road: MapWorld) -> None:
    pts = simulate_sweep(road, ORIGIN_FRAME, rng=1)
    x, y, i = pts[:, 0], pts[:, 1], pts[:, 3]
    inside = (x > CROSSING_X[0] + 0.3) & (x < CROSSING_X[1] - 0.3) & (np.abs(y) < HALF_ROAD - 1.0)
    before = (x > CROSSING_X[0] - 5.0) & (x < CROSSING_X[0] - 1.0) & (np.abs(y) > 1.0) & (np.abs(y) < 5.0)
    assert inside.sum() >= 50
    assert np.median(i[inside]) > 0.4 > np.median(i[before])


def test_dashed_divider_has_gaps() -> None:
    dashed = make_world(
        [
            (LAYER_HD, DIVIDER, line((-100.0, 0.0), (100.0, 0.0)), {"mark_type": "DASHED_WHITE"}),
            (LAYER_HD, CENTERLINE, line((-100.0, -1.75), (100.0, -1.75)), {}),
        ]
    )
    sweep = simulate_frame(dashed, _driving(8.0, LidarConfig()), rng=0)
    x = sweep.points[:, 0]
    paint = sweep.surface == SURFACE_IDS["paint"]
    cfg = LidarConfig()
    phase = np.mod(x[paint] + 100.0, cfg.dash_length_m + cfg.dash_gap_m)  # the line starts at x = -100
    assert paint.sum() > 20
    assert (phase < cfg.dash_length_m + 0.1).mean() > 0.97


def test_curb_step_at_the_boundary(road: MapWorld) -> None:
    pts = simulate_sweep(road, ORIGIN_FRAME, rng=2)
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    along = np.abs(x) < 20.0
    for side in (1.0, -1.0):
        road_z = z[along & (side * y > HALF_ROAD - 2.0) & (side * y < HALF_ROAD - 0.3)]
        walk_z = z[along & (side * y > HALF_ROAD + 0.3) & (side * y < HALF_ROAD + 3.0)]
        assert len(road_z) > 100 and len(walk_z) > 100
        step = float(np.median(walk_z) - np.median(road_z))
        assert 0.10 <= step <= 0.15, step
        assert abs(float(np.median(road_z))) < 0.01


def test_curb_face_returns_stand_on_the_kerb_line(road: MapWorld) -> None:
    sweep = simulate(road, ORIGIN_FRAME, rng=2)
    face = sweep.surface == SURFACE_IDS["curb"]
    p = sweep.points[face]
    assert face.sum() > 10
    assert np.all(np.abs(np.abs(p[:, 1]) - HALF_ROAD) < 0.2)
    assert np.all((p[:, 2] > -0.05) & (p[:, 2] < LidarConfig().curb_height_m + 0.05))


def test_no_curb_without_lanes_beside_it_is_raised_on_its_left() -> None:
    """A lone boundary line keeps the contour convention: road on its right, raised on its left."""
    world = make_world([(LAYER_HD, BOUNDARY, line((-100.0, 5.0), (100.0, 5.0)), {})])
    pts = simulate_sweep(world, ORIGIN_FRAME, rng=0)
    y, z = pts[:, 1], pts[:, 2]
    assert np.median(z[(y > 5.5) & (y < 8)]) > 0.1 > np.median(z[(y < 4.5) & (y > 2)])


# ------------------------------------------------------------------------------------------- occluders
def test_nothing_returns_behind_a_box(road: MapWorld) -> None:
    bus = _bus_ahead()
    corners = bus.footprints()[0]
    az = np.arctan2(corners[:, 1], corners[:, 0])
    far = float(np.hypot(corners[:, 0], corners[:, 1]).max())
    margin = math.radians(0.5)

    def behind(pts: np.ndarray) -> np.ndarray:
        a = np.arctan2(pts[:, 1], pts[:, 0])
        r = np.hypot(pts[:, 0], pts[:, 1])
        return (a > az.min() + margin) & (a < az.max() - margin) & (r > far + 0.2)

    free = simulate_sweep(road, ORIGIN_FRAME, rng=4)
    sweep = simulate(road, ORIGIN_FRAME, bus, rng=4)
    assert behind(free).sum() > 300  # there is ground to hide
    assert behind(sweep.points).sum() == 0
    on_bus = sweep.surface == SURFACE_IDS["bus"]
    assert on_bus.sum() > 300
    noise = 5 * LidarConfig().range_noise_m  # 5 sigma of the range noise
    inside = shapely.contains_xy(shapely.Polygon(corners).buffer(noise), *sweep.points[on_bus, :2].T)
    assert inside.all()


def test_box_in_world_frame_moves_with_the_pose(road: MapWorld) -> None:
    """The same world box seen from a pose 5 m further on is 5 m nearer."""
    bus = _bus_ahead(x=20.0)
    a = simulate(road, ORIGIN_FRAME, bus, rng=0)
    b = simulate(road, (5.0, 0.0, 0.0), bus, rng=0)
    near_a = a.points[a.surface == SURFACE_IDS["bus"], 0].min()
    near_b = b.points[b.surface == SURFACE_IDS["bus"], 0].min()
    assert near_a - near_b == pytest.approx(5.0, abs=0.1)


def test_low_box_lets_high_rays_pass_over_it(road: MapWorld) -> None:
    """A car lower than the sensor hides the ground right behind it only; a far beam still passes."""
    car = Occluders(np.array([[8.0, 0.0]]), np.array([0.0]), np.array([[4.6, 1.9, 0.5]]), np.array(["vehicle"]))
    pts = simulate_sweep(road, ORIGIN_FRAME, car, rng=0)
    ahead = (np.abs(pts[:, 1]) < 0.5) & (pts[:, 0] > 10.5)
    assert ahead.any() and pts[ahead, 0].min() > 12.0  # shadow, then ground again further on


def test_sampled_occluders_are_realistic_and_seeded(road: MapWorld) -> None:
    occ = sample_occluders(road, ORIGIN_FRAME, np.random.default_rng(7))
    again = sample_occluders(road, ORIGIN_FRAME, np.random.default_rng(7))
    assert len(occ) >= 3 and np.array_equal(occ.xy, again.xy) and set(occ.kind) <= {"vehicle", "bus", "pedestrian"}
    dims = {"vehicle": (4.6, 1.9, 1.6), "bus": (12.0, 2.55, 3.2), "pedestrian": (0.6, 0.6, 1.75)}
    for kind, size in zip(occ.kind, occ.size, strict=True):
        assert np.allclose(size, dims[str(kind)], rtol=0.11)
    polys = shapely.polygons(occ.footprints())
    assert not any(shapely.intersects(p, q) for k, p in enumerate(polys) for q in polys[k + 1 :])
    assert shapely.distance(shapely.Point(0, 0), polys).min() > 3.0  # not on top of the ego
    cars = occ.xy[occ.kind != "pedestrian"]
    assert np.all(np.abs(np.abs(cars[:, 1]) - 1.75) < 0.5)  # on the lanes


# --------------------------------------------------------------------------------- determinism, weather
def test_same_seed_same_sweep_other_seed_other_sweep(road: MapWorld) -> None:
    occ = _bus_ahead()
    for weather in ("clear", "rain", "fog"):
        cfg = LidarConfig(weather=weather)
        a = simulate_sweep(road, ORIGIN_FRAME, occ, cfg, rng=11)
        b = simulate_sweep(road, ORIGIN_FRAME, occ, cfg, rng=np.random.default_rng(11))
        assert np.array_equal(a, b)
        c = simulate_sweep(road, ORIGIN_FRAME, occ, cfg, rng=12)
        assert a.shape != c.shape or not np.array_equal(a, c)


def test_rain_and_fog_drop_points_and_add_intensity_noise(road: MapWorld) -> None:
    sweeps = {w: simulate(road, ORIGIN_FRAME, cfg=LidarConfig(weather=w), rng=5) for w in ("clear", "rain", "fog")}
    n = {w: len(s.points) for w, s in sweeps.items()}
    assert n["fog"] < n["rain"] < 0.95 * n["clear"]

    def asphalt_sd(w: str) -> float:
        s = sweeps[w]
        r = np.hypot(s.points[:, 0], s.points[:, 1])
        return float(s.points[(s.surface == SURFACE_IDS["asphalt"]) & (r < 15), 3].std())

    assert asphalt_sd("rain") > 2 * asphalt_sd("clear")
    assert asphalt_sd("fog") > 2 * asphalt_sd("clear")
    # Droplet clutter: returns close to the sensor that hit nothing in clear air.
    for w in ("rain", "fog"):
        assert (sweeps[w].surface == SURFACE_IDS["clutter"]).sum() > 0
    assert (sweeps["clear"].surface == SURFACE_IDS["clutter"]).sum() == 0


@pytest.mark.parametrize("weather", ["rain", "fog"])
def test_droplet_clutter_takes_numpys_random_then_uniform_draws(weather: str) -> None:
    """The clutter step reads raw words of the stream; it must equal ``random() < f`` then ``uniform(lo, hi)``
    as numpy draws them, and leave the stream where those two calls would (builds stay the same frames)."""
    wp = LidarConfig(weather=weather).weather_params
    shape, lo = (3, 40, 500), 0.9
    t = np.random.default_rng(1).uniform(0.5, 60.0, shape)
    t[0, :5] = np.inf  # rays with no return can still meet a droplet
    surf = np.zeros(shape, dtype=np.int8)
    ref_rng, rng = np.random.default_rng(7), np.random.default_rng(7)
    hit = ref_rng.random(shape) < wp.clutter_fraction
    t_c = ref_rng.uniform(lo, max(wp.clutter_max_range_m, lo), shape)
    hit &= t_c < t
    t_ref, s_ref = np.where(hit, t_c, t), np.where(hit, np.int8(SURFACE_IDS["clutter"]), surf)
    _add_clutter(t, surf, wp, lo, rng)
    assert hit.sum() > 50
    assert np.array_equal(t, t_ref) and np.array_equal(surf, s_ref)
    assert ref_rng.random() == rng.random()


def test_fog_kills_far_returns(road: MapWorld) -> None:
    def far_share(w: str) -> float:
        p = simulate_sweep(road, ORIGIN_FRAME, cfg=LidarConfig(weather=w), rng=6)
        return float((np.hypot(p[:, 0], p[:, 1]) > 30).mean())

    assert far_share("fog") < 0.5 * far_share("clear")


# ------------------------------------------------------------------------------------------- real data
def test_av2_real_cuboids_in_the_sweep(data: Path) -> None:
    from model.worlds.loader import load_world

    log = data / AV2_TRACKED
    world = load_world(log)
    tracks = load_av2_tracks(log, world)
    assert tracks is not None and len(tracks.frames) == 156
    traj = world.trajectory
    assert traj is not None
    # Each annotated sweep's boxes go back to their own ego frame where the annotation put them.
    import pyarrow.feather as feather

    ann = feather.read_table(log / "annotations.feather")
    stamp = int(tracks.timestamps_ns[40])
    i = int(np.searchsorted(traj.timestamps_ns, stamp))
    assert int(traj.timestamps_ns[i]) == stamp
    ego = tracks.at(stamp).transformed(*world.pose_to_world(traj.pose(i)))
    sel = ann.column("timestamp_ns").to_numpy() == stamp
    tx, ty = ann.column("tx_m").to_numpy()[sel], ann.column("ty_m").to_numpy()[sel]
    d = np.hypot(ego.xy[:, None, 0] - tx[None], ego.xy[:, None, 1] - ty[None]).min(axis=1)
    assert d.max() < 1e-3
    # A typical urban frame with its real occluders: ~30k points, some on vehicles and pedestrians.
    pose = traj.pose(i)
    occ = frame_occluders(world, pose, np.random.default_rng(0), tracks, stamp)
    assert occ is tracks.at(stamp)
    sweep = simulate(world, pose, occ, HDL32, rng=0)
    assert sweep.points.dtype == np.float32 and sweep.points.shape[1] == 4
    assert 25_000 <= len(sweep.points) <= 35_000, len(sweep.points)
    for kind in ("vehicle", "pedestrian"):
        assert (sweep.surface == SURFACE_IDS[kind]).sum() > 20, kind
    assert (sweep.surface == SURFACE_IDS["paint"]).sum() > 20
    assert (sweep.surface == SURFACE_IDS["sidewalk"]).sum() > 100


def test_av2_log_without_annotations_samples_occluders(data: Path) -> None:
    from model.worlds.loader import load_world

    log = data / AV2_UNTRACKED
    world = load_world(log)
    assert load_av2_tracks(log, world) is None
    assert world.trajectory is not None
    pose = world.trajectory.pose(0)
    occ = frame_occluders(world, pose, np.random.default_rng(1), None, None)
    assert len(occ) > 0
    pts = simulate_sweep(world, pose, occ, HDL32, rng=1)
    assert 20_000 <= len(pts) <= 36_000


# ------------------------------------------------------------------------------------------ accumulation
def test_accumulation_poses_interpolate_back_along_the_trip() -> None:
    cfg = LidarConfig()
    times, x = np.array([0.0, 0.5, 1.0]), np.array([0.0, 5.0, 10.0])
    yaw = np.array([3.1, -3.1, -3.0])  # across +-pi: interpolated on the unwrapped angle
    got = accumulation_poses(times, x, np.zeros(3), yaw, 2, cfg)
    assert [lag for _, lag in got] == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
    assert [f[0] for f, _ in got] == pytest.approx([10.0, 9.0, 8.0, 7.0, 6.0])
    assert got[0][0][2] == pytest.approx(-3.0) and got[-1][0][2] == pytest.approx(-3.08)
    assert len(accumulation_poses(times, x, np.zeros(3), yaw, 0, cfg)) == 1  # the trip's start: what exists
    first = accumulation_poses(times, x, np.zeros(3), yaw, 1, cfg)
    assert len(first) == 5 and first[-1][0][2] == pytest.approx(3.1 + 0.2 * (2 * math.pi - 6.2))  # not ~1.86


def test_static_world_lands_in_the_same_ego_place_from_every_sweep(road: MapWorld) -> None:
    cfg = LidarConfig()
    parked = Occluders(np.array([[14.0, -4.5]]), np.array([0.0]), np.array([[4.6, 1.9, 1.6]]), np.array(["vehicle"]),
                       np.array([0.0]))  # fmt: skip
    sweep = simulate_frame(road, _driving(10.0, cfg, parked), cfg, rng=0)
    pts, lag = sweep.points, sweep.lag
    assert np.unique(lag) == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
    noise = 5 * cfg.range_noise_m
    car = shapely.Polygon(parked.footprints()[0]).buffer(noise)
    on_car = sweep.surface == SURFACE_IDS["vehicle"]
    cross = sweep.surface == SURFACE_IDS["crossing"]
    for k in np.unique(lag):
        mine = lag == k
        # From 0 to 4 m behind, the parked car and the crossing stay where they are in the frame's ego frame.
        assert (on_car & mine).sum() > 50 and shapely.contains_xy(car, *pts[on_car & mine, :2].T).all()
        xc = pts[cross & mine, 0]
        assert len(xc) > 50 and xc.min() > CROSSING_X[0] - noise and xc.max() < CROSSING_X[1] + noise
        # No road-level return on the raised sidewalks beyond the kerbs: the carried points keep the world's shape.
        road_y = np.abs(pts[mine & ((sweep.surface == SURFACE_IDS["asphalt"]) | cross), 1])
        assert not ((road_y > HALF_ROAD + noise) & (road_y < HALF_ROAD + cfg.sidewalk_max_m - 1.0)).any()
    # Earlier sweeps stood farther back: their returns reach farther behind the frame's pose.
    assert pts[lag == 0.4, 0].min() < pts[lag == 0, 0].min() - 2.0


def test_lag_channel_and_newest_point_per_voxel(road: MapWorld) -> None:
    cfg = LidarConfig()
    standing = simulate_frame(road, _driving(0.0, cfg), cfg, rng=1)
    moving = simulate_frame(road, _driving(10.0, cfg), cfg, rng=1)
    raw = simulate_frame(road, _driving(10.0, cfg), replace(cfg, voxel_m=0.0), rng=1)
    # Raw: every sweep gives about as many points; standing still, the sweeps repeat each other.
    counts = np.bincount(np.rint(raw.lag / 0.1).astype(int))
    assert len(counts) == 5 and counts.min() > 0.9 * counts.max()
    assert (standing.lag == 0).mean() > 0.4 and len(standing.points) < len(moving.points) < len(raw.points)
    cloud = moving.cloud
    assert cloud.shape == (len(moving.points), 5) and np.array_equal(cloud[:, 4], moving.lag)

    # The same draws without the voxel grid: the kept points are raw points, one per voxel, the newest there.
    def voxels(p: np.ndarray) -> np.ndarray:
        return np.unique(np.floor(p[:, :3] / np.float32(cfg.voxel_m)).astype(np.int64), axis=0, return_inverse=True)[1]

    v_raw = voxels(raw.points)
    newest = np.full(v_raw.max() + 1, np.inf)
    np.minimum.at(newest, v_raw, raw.lag)
    kept = {tuple(p) for p in raw.points[:, :3].tolist()}
    assert all(tuple(p) in kept for p in moving.points[:, :3].tolist())
    assert len(moving.points) == len(newest)
    v_kept = np.floor(moving.points[:, :3] / np.float32(cfg.voxel_m)).astype(np.int64)
    assert len(np.unique(v_kept, axis=0)) == len(v_kept)  # one point per voxel
    lag_of = dict(zip(map(tuple, np.floor(raw.points[:, :3] / np.float32(cfg.voxel_m)).astype(np.int64).tolist()),
                      newest[v_raw].tolist(), strict=True))  # fmt: skip
    assert all(lag_of[tuple(k)] == float(t) for k, t in zip(v_kept.tolist(), moving.lag.tolist(), strict=True))


def test_moving_occluder_moves_between_sweeps_and_parked_stays(road: MapWorld) -> None:
    cfg = LidarConfig()
    cars = Occluders(np.array([[14.0, -1.75], [14.0, 4.5]]), np.array([0.0, 0.0]),
                     np.array([[4.6, 1.9, 1.6], [4.6, 1.9, 1.6]]), np.array(["vehicle", "vehicle"]),
                     np.array([8.0, 0.0]))  # fmt: skip
    assert np.allclose(cars.moved(-0.5).xy, [[10.0, -1.75], [14.0, 4.5]])
    sweep = simulate_frame(road, _driving(0.0, cfg, cars), replace(cfg, voxel_m=0.0), rng=2)
    on = sweep.surface == SURFACE_IDS["vehicle"]
    for side, speed in ((sweep.points[:, 1] < 0, 8.0), (sweep.points[:, 1] > 0, 0.0)):
        near_face = [sweep.points[on & side & (sweep.lag == k), 0].min() for k in cfg.lags_s]
        # The rear face seen by the sensor moves back by speed x lag between sweeps.
        assert np.diff(near_face) == pytest.approx(np.full(4, -speed * 0.1), abs=0.1)


def test_ground_shortcuts_equal_the_exact_tests(data: Path) -> None:
    from model.priorbench.ground import FrameGround
    from model.worlds.loader import load_world
    from model.worlds.poses import sample_poses

    crossings = 0
    for src in (AV2_TRACKED, "lanelet2/mapping_example.osm"):
        world = load_world(data / src)
        for k, pose in enumerate(sample_poses(world, 3, seed=3)):
            g = FrameGround(world, world.pose_to_world(pose), LidarConfig(), 5.0)
            rng = np.random.default_rng(k)
            x, y = rng.uniform(-g.half, g.half, (2, 100_000))
            assert np.array_equal(g.raised_mask(x, y), g.raised_at(x, y)[0])
            seen = g.state[g.state >= 0]  # filled lazily: the cells that the look-ups landed in
            assert g.nearest is not None and len(seen) > 0.5 * len(g.state) and (seen == 2).mean() < 0.2
            # The crossing look-up's coarse-cell prefilter against every polygon tested on every point, with
            # points in and around each crossing's box.
            crossings += len(g.crossings)
            if not g.crossings:
                continue
            lo, hi = np.array([p.bounds[:2] for p in g.crossings]), np.array([p.bounds[2:] for p in g.crossings])
            pick = rng.integers(0, len(lo), 20_000)
            px, py = (rng.uniform(lo[pick, a] - 1.0, hi[pick, a] + 1.0) for a in (0, 1))
            x, y = np.concatenate([x, px]), np.concatenate([y, py])
            brute = np.logical_or.reduce([shapely.contains_xy(p, x, y) for p in g.crossings])
            assert brute.sum() > 1000 and np.array_equal(g.crossing_at(x, y), brute)
    assert crossings > 0


def test_keep_freed_memory_is_taken_by_glibc() -> None:
    """The build's and the speed bench's malloc setting (model.priorbench.malloc.keep_freed_memory)."""
    import platform

    from model.priorbench.malloc import keep_freed_memory

    if platform.libc_ver()[0] != "glibc":
        pytest.skip("not glibc: nothing to set")
    assert keep_freed_memory()
