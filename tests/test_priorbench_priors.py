"""PriorBench SD and HD-EX priors: error statistics match their parameters; derived SD is marked; seeds."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from model.conventions import DEFAULT_WINDOW, DIVIDER, LABEL_IDS, LAYER_HD, LAYER_SD, PED_CROSSING
from model.priorbench.common import Vectors, car_lanes
from model.priorbench.hdex import (
    GHOST,
    RESTRIPED,
    SHIFTED,
    HdExConfig,
    element_offsets,
    hdex_summary,
    hdex_world,
    offset_of,
    swap_dash,
)
from model.priorbench.prior_worlds import frame_prior, prior_layer
from model.priorbench.sd import DERIVED, REAL, SdConfig, sd_prior
from model.worlds.gt import FrameGT, frame_gt
from model.worlds.world import MapWorld
from tests.priorbench_helpers import AV2_A, AV2_B, LANELET2, OSM, ROAD_SPACING_M, real_world, town

TOWN = town()


# ------------------------------------------------------------------------------------------------- HD-EX
def test_hdex_paper_offsets_are_one_metre_per_line() -> None:
    per_line = []
    for seed in range(6):  # the town has about 100 lines: pool seeds for the statistics
        ex = hdex_world(TOWN, HdExConfig(mode="paper", seed=seed))
        assert len(ex.hd) == len(TOWN.hd) and not ex.sd
        off = element_offsets(ex)
        # The geometry really moved by the recorded offset, each element rigidly.
        assert np.allclose(offset_of(ex, TOWN), off, atol=1e-3)
        per_line.append(np.unique(off, axis=0))
    lines = np.concatenate(per_line)
    assert len(lines) > 500
    assert np.allclose(lines.std(axis=0), 1.0, atol=0.08)
    assert np.allclose(lines.mean(axis=0), 0.0, atol=0.1)


def test_hdex_records_of_one_line_move_together() -> None:
    """Records that meet end to end (one line split into map records) share one offset, so the prior's frame
    joins them as the GT does; lines that meet at a fork or do not meet move on their own."""
    a, b, c = ((0.0, 0.0), (10.0, 0.0)), ((10.0, 0.0), (20.0, 0.0)), ((20.0, 0.0), (30.0, 4.0))
    fork, alone = ((20.0, 0.0), (30.0, -4.0)), ((0.0, 6.0), (30.0, 6.0))
    rows: list[tuple[str, str, np.ndarray, dict[str, object]]] = [
        (LAYER_HD, DIVIDER, np.array(xy), {}) for xy in (a, b, c, fork, alone)
    ]
    world = MapWorld.from_xy(TOWN.meta, TOWN.origin, rows)
    ex = hdex_world(world, HdExConfig(mode="paper", seed=2))
    off = element_offsets(ex)
    assert np.array_equal(off[0], off[1]) and len(np.unique(off[[1, 2, 3, 4]], axis=0)) == 4
    pose = world.world_to_pose(15.0, 0.0, 0.0)
    assert len(frame_gt(world, pose).of_class(DIVIDER)) == len(frame_gt(ex, pose).of_class(DIVIDER)) == 4


def test_hdex_frames_use_the_gt_path() -> None:
    ex = hdex_world(TOWN, HdExConfig(seed=1))
    pose = TOWN.world_to_pose(150.0, 0.0, 0.0)
    gt, pr = frame_gt(TOWN, pose), frame_gt(ex, pose)
    assert pr.points.shape[1:] == gt.points.shape[1:]
    crossings = [e for e in ex.of(LAYER_HD, PED_CROSSING) if np.hypot(*(e.xy.mean(axis=0) - (150.0, 0.0))) < 5.0]
    (c,) = crossings

    def centroids(f: FrameGT) -> np.ndarray:
        return np.array([shapely.Polygon(p).centroid.coords[0] for p in f.of_class(PED_CROSSING)])

    moved = centroids(pr) - centroids(gt)  # the one crossing at x=150 (yaw 0: ego axes = world axes)
    assert np.allclose(moved, [c.attributes["hdex_offset_m"]], atol=0.01)


def test_hdex_outdated_fractions_match_parameters() -> None:
    cfg = HdExConfig(mode="outdated", seed=5, missing_crossing=0.2, missing_divider=0.2, missing_boundary=0.1,
                     ghost_crossing=0.2, ghost_divider=0.2, ghost_boundary=0.1, restripe_fraction=0.3,
                     shift_fraction=0.2)  # fmt: skip
    ex = hdex_world(TOWN, cfg)
    s = hdex_summary(TOWN, ex)

    def within(count: int, n: int, p: float) -> bool:
        return abs(count - n * p) <= 4.0 * np.sqrt(n * p * (1 - p)) + 1

    for cls, miss, ghost in (("ped_crossing", 0.2, 0.2), ("divider", 0.2, 0.2), ("boundary", 0.1, 0.1)):
        assert within(s[cls]["missing"], s[cls]["today"], miss), (cls, s[cls])
        assert within(s[cls]["ghost"], s[cls]["today"], ghost), (cls, s[cls])
    present = s[DIVIDER]["today"] - s[DIVIDER]["missing"]
    assert within(s[DIVIDER]["shifted"], present, 0.2)
    assert within(s[DIVIDER]["restriped"], present, 0.3 * 0.8)  # shifted ones are not re-striped too
    for e in ex.of(LAYER_HD, DIVIDER):
        a = e.attributes
        if a["hdex"] == RESTRIPED:
            src = TOWN.elements[a["hdex_source"]].attributes["mark_type"]
            assert a["hdex_was"] == src and a["mark_type"] == swap_dash({"mark_type": src})["mark_type"] != src
        if a["hdex"] == SHIFTED:
            assert 0.25 * 3.5 - 1e-6 <= abs(a["hdex_shift_m"]) <= 0.5 * 3.5 + 1e-6
            src = TOWN.elements[a["hdex_source"]]
            lateral = (e.xy - np.asarray(a["hdex_offset_m"]))[:, 1] - src.xy[:, 1].mean()
            assert np.allclose(np.abs(lateral), abs(a["hdex_shift_m"]), atol=1e-3)
    ghosts = [e for e in ex.of(LAYER_HD, PED_CROSSING) if e.attributes["hdex"] == GHOST]
    today = shapely.union_all([shapely.Polygon(e.xy) for e in TOWN.of(LAYER_HD, PED_CROSSING)])
    for g in ghosts:  # removed crossings lie across a lane, away from today's crossings (before the offset)
        c = g.xy[:-1].mean(axis=0) - g.attributes["hdex_offset_m"]
        assert today.distance(shapely.Point(c)) >= 10.0 - 1e-6


def test_hdex_default_outdated_runs_and_keeps_most() -> None:
    s = hdex_summary(TOWN, hdex_world(TOWN, HdExConfig(mode="outdated")))
    assert 0 < s[DIVIDER]["missing"] < 0.1 * s[DIVIDER]["today"]
    assert s[DIVIDER]["restriped"] > 0


def test_swap_dash_words() -> None:
    pairs = {"DASHED_WHITE": "SOLID_WHITE", "SOLID_YELLOW": "DASHED_YELLOW", "DOUBLE_SOLID_YELLOW":
             "DOUBLE_DASH_YELLOW", "DASH_SOLID_WHITE": "SOLID_DASH_WHITE", "NONE": "NONE"}  # fmt: skip
    for a, b in pairs.items():
        assert swap_dash({"mark_type": a})["mark_type"] == b
    assert swap_dash({"subtype": "solid_dashed"})["subtype"] == "dashed_solid"
    assert swap_dash({"subtype": "dashed"})["subtype"] == "solid"


@pytest.mark.parametrize("mode", ["paper", "outdated"])
def test_hdex_deterministic_by_seed(mode: str) -> None:
    a = hdex_world(TOWN, HdExConfig(mode=mode, seed=7))
    b = hdex_world(TOWN, HdExConfig(mode=mode, seed=7))
    c = hdex_world(TOWN, HdExConfig(mode=mode, seed=8))
    assert [e.attributes for e in a.elements] == [e.attributes for e in b.elements]
    assert all(np.array_equal(x.lonlat, y.lonlat) for x, y in zip(a.elements, b.elements, strict=True))
    assert not np.allclose(element_offsets(a)[:10], element_offsets(c)[:10])


def test_hdex_bad_mode() -> None:
    with pytest.raises(ValueError, match="mode"):
        HdExConfig(mode="stale")


# ---------------------------------------------------------------------------------------------------- SD
def _road_offsets(prior_world: MapWorld) -> np.ndarray:
    """Distance of every derived SD vertex from the nearest road centre line y = k * spacing."""
    ys = np.concatenate([e.xy[:, 1] for e in prior_world.sd])
    return np.abs(ys - np.round(ys / ROAD_SPACING_M) * ROAD_SPACING_M)


def test_sd_derived_merges_parallel_lanes_into_one_road() -> None:
    prior = sd_prior(TOWN, SdConfig(offset_rms_m=0.0, drop_minor_fraction=0.0))
    assert prior.provenance == DERIVED and prior.derived
    assert "sdderived" in prior.world.meta.version
    assert all(e.attributes["derived"] is True and e.layer == LAYER_SD for e in prior.world.elements)
    assert np.max(_road_offsets(prior.world)) < 0.2  # on the road centre, not on a lane
    total = sum(e.length_m for e in prior.world.sd)
    assert total == pytest.approx(10 * 300.0, rel=0.1)  # one line per road, not one per lane
    assert len(prior.world.sd) <= 12


def test_sd_derived_offset_is_smooth_and_a_few_metres() -> None:
    cfg = SdConfig(offset_rms_m=2.0, offset_wavelength_m=150.0, drop_minor_fraction=0.0, seed=2)
    prior = sd_prior(TOWN, cfg)
    off = _road_offsets(prior.world)
    assert 0.5 < np.sqrt(np.mean(off**2)) < 4.0  # offset, a few metres
    assert np.max(off) < 8.0  # but near the lanes
    for e in prior.world.sd:  # smooth: the roads (along x) stay within a few degrees of straight
        d = np.diff(e.xy, axis=0)
        assert np.max(np.abs(d[:, 1]) / np.hypot(d[:, 0], d[:, 1])) < 0.5


def test_sd_drops_minor_roads_seeded() -> None:
    one_lane = town(n_roads=6, length=200.0)  # two lanes (one each way) per road: not minor
    kept = sd_prior(one_lane, SdConfig(drop_minor_fraction=1.0, minor_max_lanes=1))
    assert len(kept.world.sd) >= 6
    dropped = sd_prior(one_lane, SdConfig(drop_minor_fraction=1.0, minor_max_lanes=2))
    assert len(dropped.world.sd) == 0
    half = [sd_prior(one_lane, SdConfig(drop_minor_fraction=0.5, minor_max_lanes=2, seed=s)) for s in range(6)]
    assert 0 < np.mean([len(p.world.sd) for p in half]) < len(kept.world.sd)
    again = sd_prior(one_lane, SdConfig(drop_minor_fraction=0.5, minor_max_lanes=2, seed=0))
    assert [e.xy.tobytes() for e in again.world.sd] == [e.xy.tobytes() for e in half[0].world.sd]


def test_frame_sd_clips_and_resamples() -> None:
    prior = sd_prior(TOWN, SdConfig(offset_rms_m=0.0))
    v = frame_prior(prior_layer(prior.world, LAYER_SD), TOWN.world_to_pose(100.0, 0.0, 0.0), DEFAULT_WINDOW)
    assert isinstance(v, Vectors) and len(v) >= 1
    assert v.points.shape[1:] == (20, 2)
    assert np.all(np.abs(v.points[..., 0]) <= 30.0 + 1e-6) and np.all(np.abs(v.points[..., 1]) <= 15.0 + 1e-6)
    assert set(v.labels.tolist()) == {3} and len(v.to_sample("t").labels) == 0


# ------------------------------------------------------------------------------------------------ real data
@pytest.mark.parametrize("rel", [AV2_A, LANELET2])
def test_real_hd_only_world_gets_derived_sd_near_its_lanes(rel: str) -> None:
    world = real_world(rel)
    prior = sd_prior(world)
    assert prior.derived and prior.world.sd
    lanes = shapely.union_all([shapely.LineString(e.xy) for e in car_lanes(world)])
    pts = shapely.points(np.concatenate([e.xy for e in prior.world.sd]))
    d = shapely.distance(pts, lanes)
    assert np.median(d) < 3.0 and np.percentile(d, 95) < 10.0
    road_km = sum(e.length_m for e in prior.world.sd)
    lane_km = sum(e.length_m for e in car_lanes(world))
    assert 0.2 * lane_km < road_km < 0.9 * lane_km  # lanes merged into fewer road lines


def test_real_osm_world_keeps_its_real_sd() -> None:
    world = real_world(OSM)
    prior = sd_prior(world)
    assert prior.provenance == REAL and not prior.derived
    assert [e.xy.tobytes() for e in prior.world.sd] == [e.xy.tobytes() for e in world.sd]
    moved = sd_prior(world, SdConfig(real_offset_rms_m=2.0))
    assert moved.provenance == REAL and "sdoffset" in moved.world.meta.version


@pytest.mark.parametrize("rel", [AV2_A, LANELET2, OSM])
def test_real_world_hdex_paper_and_outdated(rel: str) -> None:
    world = real_world(rel)
    paper = hdex_world(world, HdExConfig(mode="paper", seed=0))
    off = element_offsets(paper)
    assert 0.7 < off.std() < 1.3
    out = hdex_world(world, HdExConfig(mode="outdated", seed=0))
    s = hdex_summary(world, out)
    assert sum(r["missing"] for r in s.values()) < 0.2 * sum(r["today"] for r in s.values())
    if world.trajectory is not None:
        pose = world.trajectory.pose(len(world.trajectory) // 2)
        assert len(frame_gt(paper, pose)) > 0
    else:
        x0, y0 = car_lanes(world)[0].xy[0]
        pose = world.world_to_pose(float(x0), float(y0), 0.0)
    assert Vectors.from_gt(frame_gt(out, pose)).labels.max(initial=0) <= LABEL_IDS["boundary"]


def test_av2_calibration_supports_the_defaults() -> None:
    """The default outdated fractions are the pooled differences of the two AV2 versions of one block."""
    from bench.hdex_calibration import calibration

    pooled = calibration(real_world(AV2_A), real_world(AV2_B))["pooled"]
    d = HdExConfig()
    assert d.missing_crossing == pytest.approx(pooled["missing_ped_crossing"][2], abs=0.01)
    assert d.missing_divider == pytest.approx(pooled["missing_divider"][2], abs=0.01)
    assert d.restripe_fraction == pytest.approx(pooled["restripe"][2], abs=0.01)
    assert d.ghost_crossing == d.missing_crossing and d.ghost_divider == d.missing_divider
