"""Clipping polylines and rings to the ego window (shapely 2, vectorized where it matters)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from numpy.typing import NDArray

from model.conventions import DEFAULT_WINDOW, Window

F64 = NDArray[np.float64]


def _window_box(window: Window) -> shapely.Geometry:
    return shapely.box(*window.bounds())


def is_closed(points: NDArray[np.float64], tol: float = 1e-9) -> bool:
    return len(points) >= 4 and bool(np.all(np.abs(points[0] - points[-1]) <= tol))


def clip_polyline(
    points: NDArray[np.float64], window: Window = DEFAULT_WINDOW, ring: bool = False
) -> list[F64]:
    """Parts of one polyline (or ring) inside the window; see :func:`clip_elements`."""
    return clip_elements([points], [ring], window)[0]


def clip_elements(
    elements: Sequence[NDArray[np.float64]], rings: Sequence[bool], window: Window = DEFAULT_WINDOW
) -> list[list[F64]]:
    """Clip many elements at once. For each input: the list of its parts inside the window.

    Lines become their pieces inside the window; a ring (ped crossing) becomes the closed exterior of its
    polygon's intersection with the window, as MapTR builds crossing ground truth.
    """
    box = _window_box(window)
    out: list[list[F64]] = [[] for _ in elements]
    if not elements:
        return out
    geoms = _geometries([np.asarray(e, dtype=np.float64) for e in elements], np.asarray(rings, dtype=bool))
    fully_inside = shapely.contains_properly(box, geoms)
    for i in np.flatnonzero(fully_inside).tolist():
        pts = np.asarray(elements[i], dtype=np.float64)
        out[i].append(_closed(pts) if rings[i] else pts)
    todo = np.flatnonzero(~fully_inside & ~shapely.is_missing(geoms))
    if not len(todo):
        return out
    # Built, clipped and read back in whole arrays: per-element shapely calls dominate the cost otherwise.
    parts, owner = shapely.get_parts(shapely.intersection(geoms[todo], box), return_index=True)
    type_id = shapely.get_type_id(parts)
    is_poly = (type_id == shapely.GeometryType.POLYGON) & (shapely.area(parts) > 0)
    is_line = (type_id == shapely.GeometryType.LINESTRING) & (shapely.length(parts) > 0)
    keep = np.flatnonzero(is_poly | is_line)
    if not len(keep):
        return out
    lines = parts[keep].copy()
    lines[is_poly[keep]] = shapely.get_exterior_ring(parts[keep][is_poly[keep]])
    coords, idx = shapely.get_coordinates(lines, return_index=True)
    for k, c in zip(
        keep, np.split(coords, np.cumsum(np.bincount(idx, minlength=len(keep)))[:-1]), strict=True
    ):
        out[todo[owner[k]]].append(c)
    return out


def _geometries(pts: list[F64], rings: NDArray[np.bool_]) -> NDArray[np.object_]:
    """Polygons for rings of 3+ points, lines for the rest of 2+ points, None below that."""
    n = np.array([len(p) for p in pts])
    geoms = np.full(len(pts), None, dtype=object)
    as_poly = rings & (n >= 3)
    as_line = ~as_poly & (n >= 2)
    for mask, poly in ((as_line, False), (as_poly, True)):
        sel = np.flatnonzero(mask)
        if not len(sel):
            continue
        chosen = [_closed(pts[i]) if poly else pts[i] for i in sel]
        flat = np.concatenate(chosen, axis=0)
        index = np.repeat(np.arange(len(sel)), [len(c) for c in chosen])
        geoms[sel] = (
            shapely.polygons(shapely.linearrings(flat, indices=index))
            if poly
            else shapely.linestrings(flat, indices=index)
        )
    return geoms


def _closed(points: F64) -> F64:
    return points if is_closed(points) else np.concatenate([points, points[:1]], axis=0)
