"""Clipping polylines and rings to the ego window (shapely 2, vectorized over elements)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from numpy.typing import NDArray

from model.conventions import DEFAULT_WINDOW, Window

F64 = NDArray[np.float64]
_POLYGON = 3
_LINESTRING = 1


def is_closed(points: NDArray[np.float64], tol: float = 1e-9) -> bool:
    return len(points) >= 4 and bool(np.all(np.abs(points[0] - points[-1]) <= tol))


def _closed_flags(arrays: list[F64], counts: NDArray[np.intp], tol: float = 1e-9) -> NDArray[np.bool_]:
    """:func:`is_closed` of every array at once."""
    nonempty = counts > 0
    first = np.zeros((len(arrays), 2))
    last = np.zeros((len(arrays), 2))
    for i in np.flatnonzero(nonempty):
        first[i] = arrays[i][0]
        last[i] = arrays[i][-1]
    return (counts >= 4) & np.all(np.abs(first - last) <= tol, axis=1)


def _closed(points: F64) -> F64:
    return points if is_closed(points) else np.concatenate([points, points[:1]], axis=0)


def clip_polyline(points: NDArray[np.float64], window: Window = DEFAULT_WINDOW, ring: bool = False) -> list[F64]:
    """Parts of one polyline (or ring) inside the window; see :func:`clip_elements`."""
    return clip_elements([points], [ring], window)[0]


def _build(elements: Sequence[F64], idx: NDArray[np.intp], rings: bool) -> NDArray[np.object_]:
    # linearrings() closes open rings itself.
    pts = [elements[i] for i in idx]
    coords = np.concatenate(pts)
    ind = np.repeat(np.arange(len(idx)), [len(p) for p in pts])
    if rings:
        return shapely.polygons(shapely.linearrings(coords, indices=ind))  # type: ignore[no-any-return]
    return shapely.linestrings(coords, indices=ind)  # type: ignore[no-any-return]


def clip_elements(
    elements: Sequence[NDArray[np.float64]], rings: Sequence[bool], window: Window = DEFAULT_WINDOW
) -> list[list[F64]]:
    """Clip many elements at once. For each input: the list of its parts inside the window.

    Lines become their pieces inside the window; a ring (ped crossing) becomes the closed exterior of its
    polygon's intersection with the window, as MapTR builds crossing ground truth. Self-intersecting rings
    (noisy predictions) are repaired with ``make_valid`` instead of breaking the overlay.
    """
    n = len(elements)
    out: list[list[F64]] = [[] for _ in range(n)]
    if n == 0:
        return out
    arrays = [np.asarray(e, dtype=np.float64) for e in elements]
    counts = np.fromiter((len(a) for a in arrays), dtype=np.intp, count=n)
    closed = _closed_flags(arrays, counts)
    # A ring needs 3 distinct corners; fewer is kept as a line.
    ring = np.asarray(rings, dtype=bool) & (counts - closed >= 3)
    line = ~ring & (counts >= 2)
    geoms = np.full(n, None, dtype=object)
    for mask, as_ring in ((line, False), (ring, True)):
        idx = np.flatnonzero(mask)
        if len(idx):
            geoms[idx] = _build(arrays, idx, as_ring)
    bad = ring & ~shapely.is_valid(geoms)
    if bad.any():
        geoms[bad] = shapely.make_valid(geoms[bad])
    box = shapely.box(*window.bounds())
    inside = shapely.contains_properly(box, geoms) & ~bad
    for i in np.flatnonzero(inside):
        out[i].append(arrays[i] if closed[i] or not ring[i] else _closed(arrays[i]))
    todo = np.flatnonzero(~inside & ~shapely.is_missing(geoms))
    if not len(todo):
        return out
    parts, owner = shapely.get_parts(shapely.intersection(geoms[todo], box), return_index=True)
    owner = todo[owner]
    kind = shapely.get_type_id(parts)
    keep = ((kind == _POLYGON) & (shapely.area(parts) > 0)) | (
        (kind == _LINESTRING) & (shapely.length(parts) > 0) & ~ring[owner]
    )
    parts, owner, kind = parts[keep], owner[keep], kind[keep]
    if not len(parts):
        return out
    parts = np.where(kind == _POLYGON, shapely.get_exterior_ring(parts), parts)
    coords, cidx = shapely.get_coordinates(parts, return_index=True)
    splits = np.flatnonzero(np.diff(cidx)) + 1
    for i, pts in zip(owner, np.split(coords, splits), strict=True):
        out[i].append(pts)
    return out
