"""WGS84 <-> ego frame through a local East-North-Up tangent plane at the pose.

A pose is (lat, lon) in degrees and yaw in radians, ENU: 0 = true east, counter-clockwise. The ego frame has
x forward, y left, metres. World -> ego goes WGS84 -> ECEF (pyproj) -> ENU at the pose (an exact rotation)
-> rotate by -yaw. North is true north, so no grid-convergence error as with UTM. Points are taken on the
ellipsoid (height 0); ego -> world finds the height-0 point above/below the tangent-plane point, so the round
trip is exact to the solver's tolerance (well below 1 mm).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pyproj import Transformer

from model.conventions import DEFAULT_WINDOW, Window

F64 = NDArray[np.float64]
_EARTH_RADIUS_M = 6_371_000.0
_HEIGHT_TOL_M = 1e-3


@lru_cache(maxsize=1)
def _geodetic_to_ecef() -> Transformer:
    return Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)


@lru_cache(maxsize=1)
def _ecef_to_geodetic() -> Transformer:
    return Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True)


@dataclass(frozen=True)
class GeoPose:
    """A WGS84 pose (degrees; yaw in ENU radians), the origin and heading of an ego frame. The wire form the
    service validates is ``service.wire.Pose``; this is the value the geometry computes with."""

    lat: float
    lon: float
    yaw: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat) and -90.0 <= self.lat <= 90.0):
            raise ValueError(f"lat out of range: {self.lat}")
        if not (math.isfinite(self.lon) and -180.0 <= self.lon <= 180.0):
            raise ValueError(f"lon out of range: {self.lon}")
        if not math.isfinite(self.yaw):
            raise ValueError(f"yaw not finite: {self.yaw}")


@lru_cache(maxsize=4096)
def _enu_basis(lat: float, lon: float) -> tuple[F64, F64]:
    """ECEF origin (3,) and rows of the ECEF->ENU rotation (3, 3) at (lat, lon, h=0)."""
    x0, y0, z0 = _geodetic_to_ecef().transform(lon, lat, 0.0)
    phi, lam = math.radians(lat), math.radians(lon)
    sp, cp, sl, cl = math.sin(phi), math.cos(phi), math.sin(lam), math.cos(lam)
    rot = np.array(
        [
            [-sl, cl, 0.0],  # east
            [-sp * cl, -sp * sl, cp],  # north
            [cp * cl, cp * sl, sp],  # up
        ]
    )
    return np.array([x0, y0, z0]), rot


def _as_arrays(a: ArrayLike, b: ArrayLike) -> tuple[F64, F64]:
    return np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)


def wgs84_to_ecef(lon: ArrayLike, lat: ArrayLike) -> F64:
    """Longitudes/latitudes (degrees, (N,)) of height-0 points -> ECEF (N, 3) metres (one metric frame for
    places in different worlds: nearest-neighbour searches across worlds)."""
    lon_a, lat_a = _as_arrays(lon, lat)
    ex, ey, ez = _geodetic_to_ecef().transform(lon_a, lat_a, np.zeros_like(lon_a))
    return np.stack([np.asarray(ex), np.asarray(ey), np.asarray(ez)], axis=-1)


def wgs84_to_ego(pose: GeoPose, lon: ArrayLike, lat: ArrayLike) -> tuple[F64, F64]:
    """Longitudes/latitudes (degrees, any shape) -> ego x, y (metres, same shape)."""
    lon_a, lat_a = _as_arrays(lon, lat)
    origin, rot = _enu_basis(pose.lat, pose.lon)
    ex, ey, ez = _geodetic_to_ecef().transform(lon_a, lat_a, np.zeros_like(lon_a))
    dx, dy, dz = np.asarray(ex) - origin[0], np.asarray(ey) - origin[1], np.asarray(ez) - origin[2]
    # Element-wise, not a BLAS product: a point's result must not depend on which other points share the call
    # (the store converts a layer at once, PriorBench an element's records; both must give the same bits).
    east = dx * rot[0, 0] + dy * rot[0, 1] + dz * rot[0, 2]
    north = dx * rot[1, 0] + dy * rot[1, 1] + dz * rot[1, 2]
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    return east * c + north * s, -east * s + north * c


def ego_to_wgs84(pose: GeoPose, x: ArrayLike, y: ArrayLike, max_iterations: int = 4) -> tuple[F64, F64]:
    """Ego x, y (metres) -> longitudes, latitudes (degrees) of the height-0 points."""
    x_a, y_a = _as_arrays(x, y)
    origin, rot = _enu_basis(pose.lat, pose.lon)
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    east = x_a * c - y_a * s
    north = x_a * s + y_a * c
    # Start from the sphere's drop below the tangent plane, then correct along "up" by the height error.
    # A height error h moves lon/lat by only ~h * distance / R, so stop once |h| is below a millimetre.
    up = -(east**2 + north**2) / (2.0 * _EARTH_RADIUS_M)
    to_geo = _ecef_to_geodetic()
    lon_out = lat_out = np.zeros_like(x_a)
    for _ in range(max_iterations):
        p = origin + east[..., None] * rot[0] + north[..., None] * rot[1] + up[..., None] * rot[2]
        lon_out, lat_out, h = to_geo.transform(p[..., 0], p[..., 1], p[..., 2])
        h = np.asarray(h)
        if h.size == 0 or float(np.max(np.abs(h))) < _HEIGHT_TOL_M:
            break
        up = up - h
    return np.asarray(lon_out, dtype=np.float64), np.asarray(lat_out, dtype=np.float64)


def ego_to_ego(src: GeoPose, dst: GeoPose, x: ArrayLike, y: ArrayLike) -> tuple[F64, F64]:
    """Points in the ego frame of ``src`` -> the ego frame of ``dst`` (through WGS84)."""
    lon, lat = ego_to_wgs84(src, x, y)
    return wgs84_to_ego(dst, lon, lat)


def lines_to_ego(pose: GeoPose, lonlat_lines: Sequence[F64]) -> list[F64]:
    """WGS84 polylines ((N_i, 2) lon, lat each) -> (N_i, 2) ego x, y each, in one transform of all their points."""
    return _each_line(wgs84_to_ego, pose, lonlat_lines)


def lines_to_wgs84(pose: GeoPose, xy_lines: Sequence[F64]) -> list[F64]:
    """Ego polylines ((N_i, 2) x, y each) -> (N_i, 2) lon, lat each, in one transform of all their points."""
    return _each_line(ego_to_wgs84, pose, xy_lines)


def _each_line(
    transform: Callable[[GeoPose, ArrayLike, ArrayLike], tuple[F64, F64]], pose: GeoPose, lines: Sequence[F64]
) -> list[F64]:
    # One pyproj call for every point of every line: per-line calls cost more than the transform itself.
    if not lines:
        return []
    flat = np.concatenate(lines, axis=0)
    a, b = transform(pose, flat[:, 0], flat[:, 1])
    return np.split(np.stack([a, b], axis=1), np.cumsum([len(line) for line in lines])[:-1])


def lonlat_bbox_of_window(
    pose: GeoPose, window: Window = DEFAULT_WINDOW, margin_m: float = 0.0
) -> tuple[float, float, float, float]:
    """(minlon, minlat, maxlon, maxlat) covering the window at any yaw, grown by ``margin_m``."""
    r = window.half_diagonal + margin_m
    xs, ys = np.array([r, -r, 0.0, 0.0]), np.array([0.0, 0.0, r, -r])
    lon, lat = ego_to_wgs84(GeoPose(pose.lat, pose.lon, 0.0), xs, ys)
    return float(lon.min()), float(lat.min()), float(lon.max()), float(lat.max())


def metres_to_degrees_lat(m: float) -> float:
    """Conservative (larger) degrees of latitude for ``m`` metres."""
    return m / 110_574.0


def metres_to_degrees_lon(m: float, lat: float) -> float:
    """Degrees of longitude for ``m`` metres at latitude ``lat`` (clamped near the poles)."""
    return m / (111_320.0 * max(math.cos(math.radians(lat)), 1e-6))
