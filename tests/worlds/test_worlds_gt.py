"""Ground-truth rules on hand-made worlds: a straight two-lane road, crossings, a junction."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
import shapely
from worlds_helpers import line, make_world, rect

from model.conventions import BOUNDARY, DIVIDER, LABEL_IDS, LAYER_HD, NUM_POINTS, PED_CROSSING, Window
from model.geometry.frames import GeoPose, wgs84_to_ego
from model.worlds.geom import union_contours
from model.worlds.gt import BOUNDARY_SHRINK_M, PAD_VALUE, frame_gt, num_orders, target_orders

EDGE_X, EDGE_Y = 30.0 - BOUNDARY_SHRINK_M, 15.0 - BOUNDARY_SHRINK_M


def two_lane_road(length: float = 200.0) -> list[tuple[str, str, Any, dict[str, Any]]]:
    """Along world x (east): kerbs from the drivable rectangle's contour, a dashed centre line."""
    half = length / 2
    items: list[tuple[str, str, Any, dict[str, Any]]] = [
        (LAYER_HD, BOUNDARY, c, {}) for c in union_contours([shapely.box(-half, -3.5, half, 3.5)])
    ]
    items.append((LAYER_HD, DIVIDER, line((-half, 0.0), (half, 0.0)), {"mark_type": "DASHED_WHITE"}))
    return items


def at(world, x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> GeoPose:
    return world.world_to_pose(x, y, yaw)


def test_straight_road_divider_clipped_to_window():
    w = make_world(two_lane_road())
    g = frame_gt(w, at(w))
    (div,) = g.of_class(DIVIDER)
    assert div.shape == (NUM_POINTS, 2)
    assert np.allclose(sorted([div[0, 0], div[-1, 0]]), [-30.0, 30.0], atol=1e-6)
    assert np.allclose(div[:, 1], 0.0, atol=1e-6)


def test_straight_road_boundaries_exclude_window_edge():
    w = make_world(two_lane_road())
    g = frame_gt(w, at(w))
    bounds = g.of_class(BOUNDARY)
    assert len(bounds) == 2  # the two kerbs; the rectangle's short sides lie outside, the window edge is none
    for b in bounds:
        assert np.allclose(np.abs(b[:, 1]), 3.5, atol=1e-6)
        assert np.allclose(sorted([b[0, 0], b[-1, 0]]), [-EDGE_X, EDGE_X], atol=1e-6)
    assert not g.closed[g.labels == LABEL_IDS[BOUNDARY]].any()


def test_road_end_inside_window_closes_the_boundary():
    """A road that ends 10 m ahead: its end is a real boundary (shrinking only removes the window edge)."""
    w = make_world(two_lane_road(length=80.0))  # x in [-40, 40]
    g = frame_gt(w, at(w, x=30.0))  # the road ends at ego x = 10
    (b,) = g.of_class(BOUNDARY)  # one U-shaped contour piece
    assert b[:, 0].max() == pytest.approx(10.0, abs=1e-6)
    assert b[:, 0].min() == pytest.approx(-EDGE_X, abs=1e-6)


def test_yaw_turns_the_world_into_the_ego_frame():
    w = make_world(two_lane_road())
    g = frame_gt(w, at(w, yaw=math.pi / 2))  # facing north: the road runs along ego y
    (div,) = g.of_class(DIVIDER)
    assert np.allclose(div[:, 0], 0.0, atol=1e-6)
    assert np.allclose(sorted([div[0, 1], div[-1, 1]]), [-15.0, 15.0], atol=1e-6)


def test_divider_leaving_and_reentering_splits_into_single_lines():
    u = line((-40, 0), (-20, 0), (-20, 20), (20, 20), (20, 0), (40, 0))
    w = make_world([(LAYER_HD, DIVIDER, u, {})])
    divs = frame_gt(w, at(w)).of_class(DIVIDER)
    assert len(divs) == 2
    assert all(d[:, 1].max() == pytest.approx(15.0, abs=1e-6) for d in divs)


def test_long_element_comes_back_as_one_line_across_index_chunks():
    xs = np.arange(-500.0, 501.0, 1.0)  # 1000 vertices: indexed as ~25 m chunks
    w = make_world([(LAYER_HD, DIVIDER, np.stack([xs, np.full_like(xs, 2.0)], 1), {})])
    g = frame_gt(w, at(w, x=3.3))
    assert len(g) == 1
    assert np.allclose(np.diff(g.points[0][:, 0]), 60.0 / (NUM_POINTS - 1))


def test_records_meeting_end_to_end_join_into_one_line_but_stop_at_a_fork():
    # A lanelet's bound continuing into the next lanelet's (two records sharing a node, one repeated 1 cm off)
    # is one divider; at a fork of three records every piece stays its own line.
    a, b = line((-40, 2), (0, 2)), line((0.01, 2), (40, 2))
    w = make_world([(LAYER_HD, DIVIDER, a, {}), (LAYER_HD, DIVIDER, b, {})])
    (div,) = frame_gt(w, at(w)).of_class(DIVIDER)
    assert shapely.LineString(div).length == pytest.approx(60.0, abs=0.02)
    fork = [line((-40, 2), (0, 2)), line((0, 2), (40, 2)), line((0, 2), (40, 10))]
    w = make_world([(LAYER_HD, DIVIDER, f, {}) for f in fork])
    assert len(frame_gt(w, at(w)).of_class(DIVIDER)) == 3
    apart = [line((-40, 2), (-0.5, 2)), line((0.5, 2), (40, 2))]  # a gap of 1 m is two lines
    w = make_world([(LAYER_HD, BOUNDARY, f, {}) for f in apart])
    assert len(frame_gt(w, at(w)).of_class(BOUNDARY)) == 2


def test_kerb_records_closing_a_loop_join_into_one_closed_boundary():
    corners = [(-10, -5), (10, -5), (10, 5), (-10, 5)]
    sides = [line(corners[i], corners[(i + 1) % 4]) for i in range(4)]
    w = make_world([(LAYER_HD, BOUNDARY, s, {}) for s in sides])
    g = frame_gt(w, at(w))
    assert g.closed.tolist() == [True]
    assert shapely.Polygon(g.polylines[0]).area == pytest.approx(20 * 10)


def test_overlapping_crossings_union_into_one_closed_ring():
    a, b = rect(-5, -6, -1, 6), rect(-3, -6, 2, 6)
    w = make_world([(LAYER_HD, PED_CROSSING, a, {}), (LAYER_HD, PED_CROSSING, b, {})])
    g = frame_gt(w, at(w))
    (ring,) = g.of_class(PED_CROSSING)
    assert np.array_equal(ring[0], ring[-1])
    assert shapely.Polygon(g.polylines[0]).area == pytest.approx(7 * 12)


def test_crossing_cut_by_window_stays_a_closed_ring():
    w = make_world([(LAYER_HD, PED_CROSSING, rect(25, -4, 36, 4), {})])
    g = frame_gt(w, at(w))
    assert g.closed.tolist() == [True]
    assert np.array_equal(g.polylines[0][0], g.polylines[0][-1])
    assert g.polylines[0][:, 0].max() == pytest.approx(30.0)
    assert shapely.Polygon(g.polylines[0]).area == pytest.approx(5 * 8)


def test_junction_boundaries_are_four_corners():
    roads = [shapely.box(-100, -3.5, 100, 3.5), shapely.box(-3.5, -100, 3.5, 100)]
    items = [(LAYER_HD, BOUNDARY, c, {}) for c in union_contours(roads)]
    w = make_world(items)
    bounds = frame_gt(w, at(w)).of_class(BOUNDARY)
    assert len(bounds) == 4
    corners = {(float(np.sign(x)), float(np.sign(y))) for x, y in [b[np.argmin(np.abs(b).sum(1))] for b in bounds]}
    assert corners == {(1, 1), (1, -1), (-1, 1), (-1, -1)}
    for b in bounds:  # each an L from one window edge to another, none along the edge
        assert np.abs(b[:, 0]).max() <= EDGE_X + 1e-6 and np.abs(b[:, 1]).max() <= EDGE_Y + 1e-6


def test_island_inside_window_is_a_closed_boundary_with_all_rolls():
    road = shapely.box(-100, -8, 100, 8).difference(shapely.box(-5, -1, 5, 1))
    w = make_world([(LAYER_HD, BOUNDARY, c, {}) for c in union_contours([road])])
    g = frame_gt(w, at(w))
    closed = np.flatnonzero(g.closed)
    assert len(closed) == 1
    orders = g.orders[closed[0]]
    assert g.order_mask[closed[0]].all() and orders.shape == (num_orders(), NUM_POINTS, 2)
    assert all(np.array_equal(o[0], o[-1]) for o in orders)
    distinct = g.points[closed[0]][:-1]
    starts = {tuple(np.round(o[0], 9)) for o in orders}
    assert starts == {tuple(np.round(p, 9)) for p in distinct}


def test_target_orders_open_and_closed():
    pts = np.random.default_rng(0).normal(size=(2, NUM_POINTS, 2))
    pts[1, -1] = pts[1, 0]
    orders, mask = target_orders(pts, np.array([False, True]))
    assert mask[0].sum() == 2 and mask[1].sum() == num_orders()
    assert np.array_equal(orders[0, 0], pts[0]) and np.array_equal(orders[0, 1], pts[0][::-1])
    assert (orders[0, 2:] == PAD_VALUE).all()
    ring = pts[1][:-1]
    assert np.array_equal(orders[1, 3][:-1], np.roll(ring, -3, axis=0))
    assert np.array_equal(orders[1, NUM_POINTS - 1][:-1], ring[::-1])


def test_empty_frame():
    w = make_world(two_lane_road())
    g = frame_gt(w, at(w, y=500.0))
    assert len(g) == 0 and g.points.shape == (0, NUM_POINTS, 2) and g.orders.shape[1:] == (num_orders(), 20, 2)


def test_small_window():
    w = make_world(two_lane_road())
    g = frame_gt(w, at(w), window=Window(10.0, 5.0))
    (div,) = g.of_class(DIVIDER)
    assert np.allclose(sorted([div[0, 0], div[-1, 0]]), [-10.0, 10.0], atol=1e-6)


def test_gt_matches_exact_wgs84_to_ego_far_from_the_origin():
    """The rigid world->ego step agrees with the per-point WGS84 conversion to well below 1 mm."""
    sq = line((2995, 1990), (3005, 1990), (3005, 2010), (2995, 2010), (2995, 1990))
    w = make_world([(LAYER_HD, DIVIDER, sq, {})])
    pose = at(w, x=3000.0, y=2000.0, yaw=0.7)
    g = frame_gt(w, pose)
    x, y = wgs84_to_ego(pose, w.elements[0].lonlat[:, 0], w.elements[0].lonlat[:, 1])
    exact = np.stack([x, y], 1)
    got = g.polylines[0]
    err = max(np.min(np.linalg.norm(exact - p, axis=1)) for p in got)
    assert err < 1e-3


def test_pose_round_trip_through_the_world_frame():
    w = make_world(two_lane_road())
    for x, y, yaw in [(0, 0, 0.3), (1500.0, -800.0, -2.0), (-2500.0, 2500.0, 3.0)]:
        px, py, pyaw = w.pose_to_world(w.world_to_pose(x, y, yaw))
        assert (px, py) == pytest.approx((x, y), abs=1e-6)
        assert math.remainder(pyaw - yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
