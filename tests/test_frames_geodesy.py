"""model.geometry.frames against an independent geodesy (pyproj.Geod, tests/geodesy.py): distance and azimuth
to a millimetre over 0-2 km at latitudes 0-80, and the antimeridian and pole behaviour pinned exactly
(docs/conventions.md, "Ego frame at the antimeridian and the poles")."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from model.geometry import GeoPose, ego_to_wgs84, wgs84_to_ego
from tests.geodesy import GEOD, ego_to_lonlat, lonlat_to_ego

MM = 1e-3
lat_s = st.floats(0, 80)
lon_s = st.floats(-180, 180)
yaw_s = st.floats(-2 * math.pi, 2 * math.pi)
az_s = st.floats(0, 360, exclude_max=True)
dist_s = st.floats(0, 2000)


@settings(max_examples=300, deadline=None)
@given(lat_s, lon_s, yaw_s, az_s, dist_s)
def test_wgs84_to_ego_matches_geodesic_distance_and_azimuth(lat, lon, yaw, az, dist) -> None:  # type: ignore[no-untyped-def]
    lo, la, _ = GEOD.fwd(lon, lat, az, dist)
    x, y = wgs84_to_ego(GeoPose(lat, lon, yaw), lo, la)
    th = math.radians(90.0 - az) - yaw  # the ego bearing of that azimuth
    assert math.hypot(float(x) - dist * math.cos(th), float(y) - dist * math.sin(th)) < MM


@settings(max_examples=300, deadline=None)
@given(lat_s, lon_s, yaw_s, st.floats(-1400, 1400), st.floats(-1400, 1400))
def test_ego_to_wgs84_matches_geodesic_distance_and_azimuth(lat, lon, yaw, x, y) -> None:  # type: ignore[no-untyped-def]
    lo, la = ego_to_wgs84(GeoPose(lat, lon, yaw), x, y)
    az, _, dist = GEOD.inv(lon, lat, float(lo), float(la))
    assert abs(dist - math.hypot(x, y)) < MM
    if dist > 1.0:  # azimuth to a millimetre of arc at that distance
        want = math.degrees(math.pi / 2 - math.atan2(y, x) - yaw)
        assert abs((az - want + 180.0) % 360.0 - 180.0) * math.radians(1) * dist < MM


def test_known_offsets_east_north_left() -> None:
    """Exact expectations at three places (replacing bounds like x > 8 for 8.48 m)."""
    for lat, lon, yaw in ((47.14, 9.52, math.pi / 2), (40.44, -80.01, 0.0), (60.17, 24.0, 1.0)):
        pose = GeoPose(lat, lon, yaw)
        lo = np.array([lon + 1e-4, lon, lon - 3e-4, lon + 5e-3])
        la = np.array([lat, lat + 1e-4, lat - 2e-4, lat + 1e-2])
        x, y = wgs84_to_ego(pose, lo, la)
        ex, ey = lonlat_to_ego(lat, lon, yaw, lo, la)
        assert np.hypot(x - ex, y - ey).max() < MM
    # facing east at Pittsburgh: 1e-4 deg of longitude is 8.4834 m ahead, 1e-4 deg of latitude 11.1037 m left
    x, y = wgs84_to_ego(GeoPose(40.44, -80.01, 0.0), [-80.01 + 1e-4, -80.01], [40.44, 40.44 + 1e-4])
    assert abs(x[0] - 8.4834) < MM and abs(y[0]) < MM
    assert abs(y[1] - 11.1037) < MM and abs(x[1]) < MM


# ------------------------------------------------------------------------------------ antimeridian


@pytest.mark.parametrize("lon", [180.0, -180.0, 179.9995, -179.9995])
def test_antimeridian_is_seamless_and_longitudes_wrap_into_range(lon: float) -> None:
    """Pinned: the frame does not see the antimeridian (ECEF in between); ego -> WGS84 returns longitudes in
    [-180, 180], so a point across it comes back with the other sign."""
    pose = GeoPose(10.0, lon, 0.0)
    xs = np.array([2000.0, -2000.0, 0.0, 700.0])
    ys = np.array([0.0, 0.0, 1500.0, -300.0])
    lo, la = ego_to_wgs84(pose, xs, ys)
    assert np.all((lo >= -180.0) & (lo <= 180.0))
    east_lon = lon + float(np.degrees(2000.0 / (6_378_137.0 * math.cos(math.radians(10.0)))))
    assert lo[0] == pytest.approx(((east_lon + 180.0) % 360.0) - 180.0, abs=1e-4)
    assert lo[0] < 0.0 and lo[1] > 0.0  # 2 km east lands west of the antimeridian, 2 km west east of it
    elo, ela = ego_to_lonlat(10.0, lon, 0.0, xs, ys)
    for a, b, c, d in zip(lo, la, elo, ela, strict=True):
        assert GEOD.inv(a, b, c, d)[2] < MM
    # and back: the other sign of longitude reads the same place
    x, y = wgs84_to_ego(pose, lo, la)
    assert np.hypot(x - xs, y - ys).max() < MM
    x2, y2 = wgs84_to_ego(pose, lo + np.where(lo < 0, 360.0, -360.0), la)
    assert np.hypot(x2 - xs, y2 - ys).max() < MM


def test_pose_at_plus_and_minus_180_is_one_frame() -> None:
    xs, ys = np.array([100.0, -1500.0]), np.array([40.0, 700.0])
    lo_p, la_p = ego_to_wgs84(GeoPose(0.0, 180.0, 0.3), xs, ys)
    lo_m, la_m = ego_to_wgs84(GeoPose(0.0, -180.0, 0.3), xs, ys)
    assert np.allclose(la_p, la_m, atol=1e-12) and np.allclose(lo_p, lo_m, atol=1e-9)


# ------------------------------------------------------------------------------------------- poles


@pytest.mark.parametrize("lat", [89.99, 89.9999, 90.0])
@pytest.mark.parametrize("lon", [0.0, 45.0, -120.0])
def test_near_and_at_the_pole_agree_with_geodesics(lat: float, lon: float) -> None:
    """Pinned: up to and at lat 90 the frame matches Geod to a millimetre, paths across the pole included; at
    the pole itself "east" is the pose longitude's east (Geod's limit along that meridian), so the pose's
    longitude, meaningless for position there, still orients the frame."""
    xs = np.array([100.0, 0.0, 2000.0, -1500.0])
    ys = np.array([0.0, 100.0, 0.0, 700.0])
    for yaw in (0.0, 1.0):
        pose = GeoPose(lat, lon, yaw)
        lo, la = ego_to_wgs84(pose, xs, ys)
        elo, ela = ego_to_lonlat(lat, lon, yaw, xs, ys)
        for a, b, c, d in zip(lo, la, elo, ela, strict=True):
            assert GEOD.inv(a, b, c, d)[2] < MM
        x, y = wgs84_to_ego(pose, lo, la)
        assert np.hypot(x - xs, y - ys).max() < MM


def test_at_the_pole_x_east_points_along_lon_plus_90() -> None:
    lo, la = ego_to_wgs84(GeoPose(90.0, 0.0, 0.0), [100.0, 0.0], [0.0, 100.0])
    assert lo[0] == pytest.approx(90.0, abs=1e-6) and lo[1] == pytest.approx(180.0, abs=1e-6)
    assert la[0] == pytest.approx(la[1], abs=1e-12) and GEOD.inv(0.0, 90.0, lo[0], la[0])[2] == pytest.approx(100.0)
    lo45, _ = ego_to_wgs84(GeoPose(90.0, 45.0, 0.0), [100.0], [0.0])
    assert lo45[0] == pytest.approx(135.0, abs=1e-6)


def test_crossing_the_pole_comes_down_the_far_meridian() -> None:
    # 1.11 km short of the pole on meridian 10, facing north, 2 km ahead: 0.89 km down meridian -170
    pose = GeoPose(89.99, 10.0, math.pi / 2)
    lo, la = ego_to_wgs84(pose, [2000.0], [0.0])
    assert lo[0] == pytest.approx(-170.0, abs=1e-6)
    assert GEOD.inv(-170.0, 90.0, lo[0], la[0])[2] == pytest.approx(
        2000.0 - GEOD.inv(10.0, 89.99, 10.0, 90.0)[2], abs=MM
    )


def test_latitude_beyond_the_pole_is_rejected() -> None:
    GeoPose(90.0, 0.0)
    GeoPose(-90.0, 0.0)
    for lat in (90.000001, -90.000001):
        with pytest.raises(ValueError, match="lat out of range"):
            GeoPose(lat, 0.0)
