"""An independent ego <-> WGS84 for expected values: geodesics on the WGS84 ellipsoid (pyproj.Geod,
GeographicLib), never model.geometry.frames. Ego x forward, y left, metres; yaw ENU (0 = east, CCW), radians.

The frame under test is a tangent plane, not a geodesic one: over 2 km the two differ by ~d^3 / (6 R^2)
(0.03 mm), so expectations from here hold to a millimetre within that range.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike
from pyproj import Geod

GEOD = Geod(ellps="WGS84")


def ego_to_lonlat(lat: float, lon: float, yaw: float, x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Ego points of the pose -> lon, lat: the geodesic of the ego bearing and length from the pose."""
    xa, ya = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    enu = np.arctan2(ya, xa) + yaw  # ENU angle, CCW from east
    az = np.degrees(np.pi / 2 - enu)  # azimuth, CW from north
    lo, la, _ = GEOD.fwd(np.full(xa.shape, lon), np.full(xa.shape, lat), az, np.hypot(xa, ya))
    return np.asarray(lo, dtype=float), np.asarray(la, dtype=float)


def lonlat_to_ego(lat: float, lon: float, yaw: float, lo: ArrayLike, la: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """lon, lat -> ego x, y of the pose: geodesic length along the geodesic's start bearing."""
    loa, laa = np.broadcast_arrays(np.asarray(lo, dtype=float), np.asarray(la, dtype=float))
    az, _, dist = GEOD.inv(np.full(loa.shape, lon), np.full(loa.shape, lat), loa, laa)
    th = np.pi / 2 - np.radians(np.asarray(az)) - yaw
    return np.asarray(dist) * np.cos(th), np.asarray(dist) * np.sin(th)


def lonlat_line(lat: float, lon: float, yaw: float, pts: Sequence[Sequence[float]]) -> np.ndarray:
    """Ego polyline (N, 2) -> (N, 2) lon, lat."""
    a = np.asarray(pts, dtype=float)
    lo, la = ego_to_lonlat(lat, lon, yaw, a[:, 0], a[:, 1])
    return np.stack([lo, la], axis=1)
