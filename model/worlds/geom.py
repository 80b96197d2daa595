"""Geometry steps shared by the loaders: drivable contours, crop edges, lane midlines, line dedup/merge."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from numpy.typing import NDArray

from model.geometry.resample import polyline_length, resample_polyline

F64 = NDArray[np.float64]


def polygon_contours(geom: shapely.Geometry) -> list[F64]:
    """Closed exterior and interior rings of a (multi)polygon, oriented as MapTR does: exteriors clockwise,
    holes counter-clockwise, so the drivable area always lies to the right of a boundary line."""
    out: list[F64] = []
    for poly in shapely.get_parts(geom):
        if not isinstance(poly, shapely.Polygon) or poly.is_empty:
            continue
        ext = np.asarray(poly.exterior.coords, dtype=np.float64)
        out.append(ext if not shapely.LinearRing(ext).is_ccw else ext[::-1].copy())
        for hole in poly.interiors:
            h = np.asarray(hole.coords, dtype=np.float64)
            out.append(h if shapely.LinearRing(h).is_ccw else h[::-1].copy())
    return out


def union_contours(polygons: Sequence[shapely.Geometry]) -> list[F64]:
    """Contours of the union of drivable polygons (invalid inputs are repaired first)."""
    if not polygons:
        return []
    union = shapely.union_all(shapely.make_valid(np.asarray(polygons, dtype=object)))
    return polygon_contours(union)


def split_at_crop_edges(ring: F64, tile_m: float, tol: float = 0.01) -> list[F64]:
    """Drop the segments of a contour that lie on a crop edge: axis-parallel and on a ``tile_m`` grid line.

    Map crops cut the drivable area along tile edges; those cuts are the end of the data, not a road
    boundary. What remains is returned as open lines (the ring itself when nothing is cut).
    """
    d = np.diff(ring, axis=0)

    def on_grid(v: F64) -> NDArray[np.bool_]:
        return np.abs(v / tile_m - np.round(v / tile_m)) * tile_m <= tol

    vert = (np.abs(d[:, 0]) <= 1e-6) & on_grid(ring[:-1, 0]) & on_grid(ring[1:, 0])
    horiz = (np.abs(d[:, 1]) <= 1e-6) & on_grid(ring[:-1, 1]) & on_grid(ring[1:, 1])
    cut = vert | horiz
    if not cut.any():
        return [ring]
    # Rotate so that the ring starts right after a cut segment, then split at every cut segment.
    first = int(np.flatnonzero(cut)[0])
    pts = np.concatenate([ring[first + 1 : -1], ring[: first + 1]], axis=0)
    seg_cut = np.concatenate([cut[first + 1 :], cut[: first + 1]])
    lines: list[F64] = []
    start = 0
    for i, c in enumerate(seg_cut):
        if c:
            if i - start >= 1:
                lines.append(pts[start : i + 1])
            start = i + 1
    return [ln for ln in lines if len(ln) >= 2 and polyline_length(ln) > 0]


def midline(left: F64, right: F64, spacing_m: float = 1.0) -> F64:
    """Lane centerline: both bounds resampled by arc length to the same count and averaged."""
    n = int(np.clip(np.ceil(max(polyline_length(left), polyline_length(right)) / spacing_m) + 1, 2, 200))
    return (resample_polyline(left, n) + resample_polyline(right, n)) / 2.0


def line_key(points: F64, decimals: int = 3) -> bytes:
    """Direction-independent identity of a polyline's exact geometry (millimetre rounding)."""
    r = np.round(points, decimals) + 0.0  # +0.0 folds -0.0 into 0.0
    fwd, rev = r.tobytes(), r[::-1].tobytes()
    return min(fwd, rev)


def merge_lines(lines: Sequence[F64]) -> list[F64]:
    """Join lines that meet end to end where no third line meets (GEOS line merging)."""
    if len(lines) < 2:
        return [np.asarray(ln, dtype=np.float64) for ln in lines]
    merged = shapely.line_merge(shapely.MultiLineString([np.asarray(ln) for ln in lines]))
    return [np.asarray(g.coords, dtype=np.float64) for g in shapely.get_parts(merged)]


def orient_ring(points: F64, ccw: bool = True) -> F64:
    ring = np.asarray(points, dtype=np.float64)
    if not np.array_equal(ring[0], ring[-1]):
        ring = np.concatenate([ring, ring[:1]])
    return ring if shapely.LinearRing(ring).is_ccw == ccw else ring[::-1].copy()
