"""PriorBench trips (routes driven several times, AV2 logs replayed), splits and the local-prior retrieval rules."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from model.conventions import LOCAL_MAX_MAPS, LOCAL_SEARCH_RADIUS_M
from model.priorbench.retrieval import retrieval_keys, retrieval_keys_wgs84
from model.priorbench.splits import TEST, TRAIN, VAL, SplitConfig, WorldSplit, assign_splits
from model.priorbench.trips import REPLAYED, SYNTHESIZED, TripConfig, lane_graph, make_trips, stack_frames
from model.priors.retrieval import RetrievalConfig, rank_local
from tests.priorbench_helpers import AV2_A, loop, real_world, town


def test_trips_revisit_places_at_2hz_along_lanes() -> None:
    world = town(n_roads=3, length=400.0)
    cfg = TripConfig(seed=1, num_routes=2, trips_per_route=3, route_length_m=300.0, replay_log=False)
    trips = make_trips(world, cfg)
    assert len(trips) == 6 and all(t.source == SYNTHESIZED for t in trips)
    lanes_y = np.array([-1.75, 1.75])
    for t in trips:
        dt = np.diff(t.times_s)
        assert np.allclose(dt, 1.0 / cfg.rate_hz, atol=1e-6)  # poses at 2 Hz
        # On a lane centre (roads along x at y = 40 k, lanes +-1.75 m), heading along the road.
        off = t.y - np.round(t.y / 40.0) * 40.0
        assert np.min(np.abs(off[:, None] - lanes_y[None]), axis=1).max() < 0.05
        assert np.all(np.abs(np.sin(t.yaw_world)) < 0.05)
    # The trips of one route go through the same places, days apart, at their own speeds.
    a, b = trips[0], trips[1]
    assert a.route == b.route and b.times_s[0] - a.times_s[0] > 80_000
    d, _ = cKDTree(np.stack([b.x, b.y], 1)).query(np.stack([a.x, a.y], 1))
    assert np.median(d) < 5.0
    assert len({len(t) for t in trips[:3]}) > 1
    again = make_trips(world, cfg)
    assert all(np.array_equal(x.x, y.x) and x.seed == y.seed for x, y in zip(trips, again, strict=True))


def test_geometric_lane_graph_without_links() -> None:
    linked, unlinked = loop(links=True), loop(links=False)
    _, s1, kind1 = lane_graph(linked, TripConfig())
    _, s2, kind2 = lane_graph(unlinked, TripConfig())
    assert (kind1, kind2) == ("successors", "geometric")
    assert all(len(s) == 1 for s in s2) and s1 == s2
    t = make_trips(unlinked, TripConfig(num_routes=1, trips_per_route=1, route_length_m=500.0))[0]
    assert np.hypot(np.diff(t.x), np.diff(t.y)).sum() > 400.0  # drove around the corners


def test_av2_log_replayed_as_its_own_trip() -> None:
    world = real_world(AV2_A)
    trips = make_trips(world, TripConfig(num_routes=1, trips_per_route=2))
    log = trips[-1]
    assert log.source == REPLAYED and log.route == -1
    assert np.all(np.diff(log.times_s) <= 0.5 + 1e-3)  # at least 2 Hz (10 Hz by default)
    tr = world.trajectory
    assert tr is not None
    i = np.searchsorted(tr.timestamps_ns, log.timestamps_ns)
    assert np.allclose(tr.lat[i], log.lat) and np.allclose(tr.yaw[i], log.yaw)
    x, y, _ = world.pose_to_world(log.pose(3))
    assert abs(x - log.x[3]) < 1e-3 and abs(y - log.y[3]) < 1e-3


def test_stack_frames_maps_back() -> None:
    trips = make_trips(town(n_roads=2), TripConfig(num_routes=1, trips_per_route=2, replay_log=False))
    xy, ids, times, where = stack_frames(trips)
    assert len(xy) == sum(len(t) for t in trips) == len(ids) == len(times)
    k, i = where[-1]
    assert ids[-1] == trips[k].trip_id and xy[-1, 0] == trips[k].x[i]


# -------------------------------------------------------------------------------------------------- splits
@pytest.mark.parametrize("mode", ["trainval", "partial", "tiles"])
def test_splits_keep_a_gap(mode: str) -> None:
    rng = np.random.default_rng(0)
    xy = rng.uniform(-2000, 2000, (20000, 2))
    cfg = SplitConfig(seed=3, tile_m=300.0, gap_m=100.0, val_fraction=0.3)
    ws = WorldSplit(mode, test_from_x=0.0, test_fraction=0.3 if mode == "tiles" else 0.0)
    s = assign_splits("w", xy, ws, cfg)
    kept = s != None  # noqa: E711 (object array)
    assert 0.4 < kept.mean() < 0.95
    names = set(s[kept].tolist())
    assert names == ({TRAIN, VAL} if mode == "trainval" else {TRAIN, VAL, TEST})
    if mode == "tiles":  # test tiles lie on both sides of x = 0: a draw per tile, not a cut
        assert (xy[s == TEST][:, 0] < 0).any() and (xy[s == TEST][:, 0] > 0).any()
        assert 0.15 < (s[kept] == TEST).mean() < 0.45  # about test_fraction of the kept frames
        small = assign_splits("w", xy, WorldSplit(mode, test_fraction=0.3, tile_m=150.0), cfg)
        assert not np.array_equal(small, s)  # the world's own tile size overrides the build's
        for bad in (dict(test_fraction=1.0), dict(tile_m=0.0)):
            with pytest.raises(ValueError):
                WorldSplit(mode, **bad)  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="split mode"):
            WorldSplit("random")
    for a in names:
        for b in names - {a}:
            d, _ = cKDTree(xy[s == b]).query(xy[s == a])
            assert d.min() >= 100.0
    if mode == "partial":
        assert np.all(xy[s == TEST][:, 0] >= 0.0)  # test tiles: those centred east of x = 0 (tile edges at 0)
    again = assign_splits("w", xy, ws, cfg)
    assert np.array_equal(s, again)


# ----------------------------------------------------------------------------------------------- retrieval
def test_rank_local_rules_radius_order_cap() -> None:
    # Query at the origin, trip "q" at time 100. Candidates: other trips at various distances, own trip.
    xy = [(1, 0), (4.9, 0), (5.0, 0), (5.01, 0), (0.5, 0), (2, 0), (0.2, 0), (3, 0), (0.1, 0)]
    trip = ["a", "b", "c", "d", "q", "e", "q", "f", "q"]
    time = [10, 20, 30, 40, 90, 50, 80, 60, 150]  # the last own-trip map is later than the query
    r = rank_local((0, 0), "q", xy, trip, time, query_time=100.0, radius_m=5.0, max_maps=10)
    # Other trips nearest first (5.0 m is inside, 5.01 m outside), then own trip latest first, never later.
    assert r.index.tolist() == [0, 5, 7, 1, 2, 4, 6]
    assert np.allclose(r.distance, [1, 2, 3, 4.9, 5.0, 0.5, 0.2])
    capped = rank_local((0, 0), "q", xy, trip, time, query_time=100.0)
    assert capped.index.tolist() == [0, 5, 7, 1, 2] and LOCAL_MAX_MAPS == 5 and LOCAL_SEARCH_RADIUS_M == 5.0
    causal = rank_local((0, 0), "q", xy, trip, time, query_time=35.0, max_maps=10, causal=True)
    assert causal.index.tolist() == [0, 1, 2]  # other trips only when older; own trip maps are all later


def test_retrieval_keys_world_and_wgs84_agree() -> None:
    world = town(n_roads=2, length=300.0)
    trips = make_trips(world, TripConfig(seed=2, num_routes=2, trips_per_route=3, replay_log=False))
    xy, ids, times, _ = stack_frames(trips)
    lat = np.concatenate([t.lat for t in trips])
    lon = np.concatenate([t.lon for t in trips])
    a = retrieval_keys(xy, list(ids), times)
    b, dist = retrieval_keys_wgs84(lat, lon, list(ids), times)
    assert sum(len(k) for k in a) > len(a)  # places are revisited
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    for q, (k, d) in enumerate(zip(b, dist, strict=True)):
        assert len(k) <= LOCAL_MAX_MAPS and np.all(d <= LOCAL_SEARCH_RADIUS_M + 1e-9)
        other = ids[k] != ids[q]
        assert not np.any(np.diff(other.astype(int)) > 0)  # other trips first
        assert np.all(np.diff(d[other]) >= -1e-9)  # nearest first
        assert np.all(times[k[~other]] < times[q]) and np.all(np.diff(times[k[~other]]) <= 0)  # latest first
    small = retrieval_keys(xy, list(ids), times, RetrievalConfig(radius_m=1.0, max_maps=2))
    assert all(len(k) <= 2 for k in small)
