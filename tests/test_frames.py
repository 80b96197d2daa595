"""Frames: WGS84 <-> ego round trips (< 1 mm within 1 km), true north, known geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from model.geometry import GeoPose, ego_to_ego, ego_to_wgs84, lonlat_bbox_of_window, wgs84_to_ego
from model.geometry.resample import direction_vectors, resample_polyline

lat_s = st.floats(-80, 80)
lon_s = st.floats(-180, 180)
yaw_s = st.floats(-2 * math.pi, 2 * math.pi)
metres = st.floats(-1000, 1000)


@settings(max_examples=200, deadline=None)
@given(lat_s, lon_s, yaw_s, metres, metres)
def test_ego_wgs84_round_trip_below_1mm(lat: float, lon: float, yaw: float, x: float, y: float) -> None:
    pose = GeoPose(lat, lon, yaw)
    lo, la = ego_to_wgs84(pose, x, y)
    x2, y2 = wgs84_to_ego(pose, lo, la)
    assert math.hypot(float(x2) - x, float(y2) - y) < 1e-3


@settings(max_examples=100, deadline=None)
@given(lat_s, lon_s, yaw_s, yaw_s, st.floats(-20, 20), st.floats(-20, 20), metres, metres)
def test_ego_to_ego_round_trip(lat, lon, yaw_a, yaw_b, dx, dy, x, y) -> None:  # type: ignore[no-untyped-def]
    a = GeoPose(lat, lon, yaw_a)
    lo, la = ego_to_wgs84(a, dx, dy)
    b = GeoPose(float(la), float(lo), yaw_b)
    xb, yb = ego_to_ego(a, b, x, y)
    xa, ya = ego_to_ego(b, a, xb, yb)
    assert math.hypot(float(xa) - x, float(ya) - y) < 1e-3


def test_line_due_north_seen_facing_north_lies_on_plus_x() -> None:
    pose = GeoPose(47.14, 9.52, math.pi / 2)  # facing true north
    lats = 47.14 + np.array([0.0001, 0.0002, 0.0003])  # ~11 m steps due north
    x, y = wgs84_to_ego(pose, np.full(3, 9.52), lats)
    assert np.all(x > 10) and np.allclose(np.diff(x), 11.12, atol=0.02)
    assert np.allclose(y, 0.0, atol=1e-6)


def test_east_is_yaw_zero_and_left_is_plus_y() -> None:
    pose = GeoPose(40.44, -80.01, 0.0)  # facing east: north is to the left
    x, y = wgs84_to_ego(pose, [-80.01 + 1e-4, -80.01], [40.44, 40.44 + 1e-4])
    assert x[0] > 8 and abs(y[0]) < 1e-3  # east is ahead
    assert y[1] > 11 and abs(x[1]) < 1e-3  # north is left


def test_true_north_not_grid_north() -> None:
    # Far from a UTM central meridian a grid-north frame would rotate by ~2 degrees; ours does not.
    pose = GeoPose(60.17, 24.0, math.pi / 2)
    x, y = wgs84_to_ego(pose, [24.0], [60.17 + 0.001])
    assert abs(math.degrees(math.atan2(float(y[0]), float(x[0])))) < 1e-4


def test_bbox_covers_window_at_every_yaw() -> None:
    pose = GeoPose(47.14, 9.52, 0.0)
    minlon, minlat, maxlon, maxlat = lonlat_bbox_of_window(pose)
    for yaw in np.linspace(0, 2 * math.pi, 13):
        p = GeoPose(47.14, 9.52, float(yaw))
        corners = np.array([[30, 15], [30, -15], [-30, 15], [-30, -15]], dtype=float)
        lo, la = ego_to_wgs84(p, corners[:, 0], corners[:, 1])
        assert (lo >= minlon).all() and (lo <= maxlon).all() and (la >= minlat).all() and (la <= maxlat).all()


def test_pose_rejects_out_of_range() -> None:
    with pytest.raises(ValueError):
        GeoPose(91.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        GeoPose(0.0, 0.0, float("nan"))


def test_resample_by_arc_length_and_directions() -> None:
    pts = resample_polyline([[0, 0], [10, 0], [10, 10]], 5)
    assert np.allclose(pts, [[0, 0], [5, 0], [10, 0], [10, 5], [10, 10]])
    ring = resample_polyline([[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]], 9)
    assert np.allclose(ring[0], ring[-1])
    d = direction_vectors(pts)
    assert np.allclose(d[0], [1, 0]) and np.allclose(d[-1], [0, 1]) and np.allclose(d[-2], [0, 1])
