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
    geoms = np.empty(len(elements), dtype=object)
    for i, (pts, ring) in enumerate(zip(elements, rings, strict=True)):
        if ring and len(pts) >= 3:
            geoms[i] = shapely.Polygon(pts)
        elif len(pts) >= 2:
            geoms[i] = shapely.LineString(pts)
        else:
            geoms[i] = None
    fully_inside = shapely.contains_properly(box, geoms)
    for i in np.flatnonzero(fully_inside):
        pts = np.asarray(elements[i], dtype=np.float64)
        out[i].append(_closed(pts) if rings[i] else pts)
    todo = np.flatnonzero(~fully_inside & ~shapely.is_missing(geoms))
    if len(todo):
        clipped = shapely.intersection(geoms[todo], box)
        for i, g in zip(todo, clipped, strict=True):
            for part in shapely.get_parts(g):
                if isinstance(part, shapely.Polygon):
                    if part.area > 0:
                        out[i].append(np.asarray(part.exterior.coords, dtype=np.float64))
                elif isinstance(part, shapely.LineString) and part.length > 0:
                    out[i].append(np.asarray(part.coords, dtype=np.float64))
    return out


def _closed(points: F64) -> F64:
    return points if is_closed(points) else np.concatenate([points, points[:1]], axis=0)
