"""Encoding element geometry for storage: WKB, bounding boxes, spatial (Morton) order."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from numpy.typing import NDArray

from service.store.records import LonLat


def _linestrings(lines: Sequence[LonLat]) -> NDArray[np.object_]:
    coords = np.concatenate(lines, axis=0)
    index = np.repeat(np.arange(len(lines)), [len(a) for a in lines])
    return shapely.linestrings(coords, indices=index)  # type: ignore[no-any-return]


def encode_lines(lines: Sequence[LonLat]) -> tuple[list[bytes], NDArray[np.float64]]:
    """WKB of each (N, 2) lon/lat line and its bounding box (M, 4) = minx, miny, maxx, maxy."""
    if not lines:
        return [], np.zeros((0, 4))
    geoms = _linestrings(lines)
    return list(shapely.to_wkb(geoms, output_dimension=2)), shapely.bounds(geoms)


def encode_multiline(lines: Sequence[LonLat]) -> tuple[bytes | None, tuple[float, float, float, float] | None]:
    """The lines as ONE MultiLineString WKB (part i = line i) and its extent; (None, None) for no lines."""
    if not lines:
        return None, None
    multi = shapely.multilinestrings(_linestrings(lines))
    minx, miny, maxx, maxy = shapely.bounds(multi).tolist()
    return shapely.to_wkb(multi, output_dimension=2), (minx, miny, maxx, maxy)


def split_multiline(wkb: bytes) -> tuple[list[bytes], NDArray[np.float64]]:
    """The parts of a MultiLineString WKB as line WKBs, with their bounding boxes (M, 4)."""
    parts = shapely.get_parts(shapely.from_wkb(wkb))
    return list(shapely.to_wkb(parts, output_dimension=2)), shapely.bounds(parts)


def decode_lines(wkbs: Sequence[bytes]) -> list[LonLat]:
    if not wkbs:
        return []
    geoms = shapely.from_wkb(np.asarray([bytes(w) for w in wkbs], dtype=object))
    coords, index = shapely.get_coordinates(geoms, return_index=True)
    splits = np.flatnonzero(np.diff(index)) + 1
    return list(np.split(coords, splits)) if len(coords) else [np.zeros((0, 2)) for _ in wkbs]
