"""Reading a Lanelet2 .osm file: its XML as nodes, ways and relations, coordinates from lat/lon or from
``local_x``/``local_y`` in MGRS grid squares (which one, and why, noted); what is not read is counted."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from model.worlds.errors import WorldSourceError

F64 = NDArray[np.float64]

# lat/lon and local_x/local_y that agree to within this are the same georeference (lat/lon are kept).
COORDS_AGREE_M = 1.0
MGRS_SQUARE_M = 100_000.0
_MGRS_SQUARE = re.compile(r"^(\d{1,2})([C-HJ-NP-X])([A-HJ-NP-Z]{2})")


def _count(unread: dict[str, int], reason: str, n: int = 1) -> None:
    if n:
        unread[reason] = unread.get(reason, 0) + n


@dataclass
class _Raw:
    """The XML as read: nodes with their chosen coordinates, ways, relations; notes and unread counts."""

    points: dict[int, tuple[float, float]]  # id -> (lon, lat)
    ways: dict[int, tuple[dict[str, str], list[int]]]  # id -> (tags, node refs as in the file)
    relations: list[tuple[int, dict[str, str], list[tuple[str, int, str]]]]  # (id, tags, [(type, ref, role)])
    latlon_as_file: bool  # False: the file's lat/lon were empty or wrong, coordinates come from local_x/y
    notes: list[str] = field(default_factory=list)
    unread: dict[str, int] = field(default_factory=dict)


# ------------------------------------------------------------------------------------------ coordinates
@lru_cache(maxsize=8)
def _mgrs_square_utm(square: str) -> tuple[str, float, float]:
    """(UTM CRS, easting, northing) of the south-west corner of an MGRS 100 km square such as ``35TPF``."""
    import mgrs
    from pyproj import Transformer

    m = _MGRS_SQUARE.match(square)
    if not m:
        raise WorldSourceError(f"mgrs_code {square!r}: not an MGRS grid square")
    zone, band = int(m.group(1)), m.group(2)
    crs = f"EPSG:{(32600 if band >= 'N' else 32700) + zone}"
    lat, lon = mgrs.MGRS().toLatLon(square + "0" * 10)
    e, n = Transformer.from_crs("EPSG:4326", crs, always_xy=True).transform(lon, lat)
    # The corner lies on the 100 km grid; the library's inverse is only good to about a metre.
    return crs, float(round(e / MGRS_SQUARE_M) * MGRS_SQUARE_M), float(round(n / MGRS_SQUARE_M) * MGRS_SQUARE_M)


def _local_to_lonlat(local: F64, squares: list[str]) -> F64:
    """Autoware's ``local_x``/``local_y``: metres east/north of the node's MGRS square corner -> (lon, lat)."""
    from pyproj import Transformer

    out = np.full_like(local, np.nan)
    for sq in sorted(set(squares)):
        crs, e0, n0 = _mgrs_square_utm(sq)
        sel = np.array([s == sq for s in squares])
        lon, lat = Transformer.from_crs(crs, "EPSG:4326", always_xy=True).transform(
            local[sel, 0] + e0, local[sel, 1] + n0
        )
        out[sel] = np.stack([np.asarray(lon), np.asarray(lat)], axis=1)
    return out


def _choose_coords(ll: F64, local: F64, squares: list[str | None], notes: list[str]) -> tuple[F64, bool]:
    """Per node (lon, lat): the file's lat/lon, unless they are empty or disagree with ``local_x``/``local_y``
    (by more than COORDS_AGREE_M), then the local coordinates in their MGRS square. Returns (coords, as file)."""
    from pyproj import Geod

    has_ll = np.isfinite(ll).all(axis=1) & ~(ll == 0.0).all(axis=1)
    has_local = np.isfinite(local).all(axis=1) & np.array([s is not None for s in squares], dtype=bool)
    if not has_local.any():
        if np.isfinite(local).all(axis=1).any():
            notes.append("local_x/local_y ignored: no mgrs_code to place them")
        return np.where(has_ll[:, None], ll, np.nan), True
    geo = np.full_like(ll, np.nan)
    geo[has_local] = _local_to_lonlat(
        local[has_local], [s for s, h in zip(squares, has_local.tolist(), strict=True) if h and s is not None]
    )
    both = has_ll & has_local
    if both.any():
        _, _, dist = Geod(ellps="WGS84").inv(ll[both, 0], ll[both, 1], geo[both, 0], geo[both, 1])
        worst = float(np.max(dist))
        if worst <= COORDS_AGREE_M:
            notes.append(f"lat/lon and local_x/local_y agree (within {worst:.3g} m): lat/lon used")
            return np.where(has_ll[:, None], ll, geo), True
        notes.append(f"lat/lon disagree with local_x/local_y (by up to {worst:.0f} m): local_x/local_y used")
    else:
        notes.append("lat/lon empty: local_x/local_y in their MGRS square used")
    return np.where(has_local[:, None], geo, np.where(has_ll[:, None], ll, np.nan)), False


def _xml_root(path: Path) -> tuple[ET.Element, bool]:
    """The parsed file; leading blank lines before ``<?xml`` (which XML forbids) are skipped."""
    raw = path.read_bytes()
    body = raw.lstrip()
    try:
        return ET.fromstring(body), len(body) != len(raw)
    except ET.ParseError as exc:
        raise WorldSourceError(f"{path}: not readable OSM XML ({exc})") from exc


def _num(text: str | None) -> float:
    try:
        return float(text) if text not in (None, "") else np.nan
    except ValueError:
        return np.nan


def _read_raw(path: Path) -> _Raw:
    root, stripped = _xml_root(path)
    notes = ["leading blank lines before <?xml skipped"] if stripped else []
    ids: list[int] = []
    ll: list[tuple[float, float]] = []
    local: list[tuple[float, float]] = []
    squares: list[str | None] = []
    for n in root.iter("node"):
        tags = {t.get("k", ""): t.get("v", "") for t in n.iter("tag")}
        ids.append(int(n.get("id", "0")))
        ll.append((_num(n.get("lon")), _num(n.get("lat"))))
        local.append((_num(tags.get("local_x")), _num(tags.get("local_y"))))
        sq = _MGRS_SQUARE.match(tags.get("mgrs_code", ""))
        squares.append(sq.group(0) if sq else None)
    if not ids:
        raise WorldSourceError(f"{path}: no nodes")
    coords, as_file = _choose_coords(np.array(ll, dtype=np.float64), np.array(local, dtype=np.float64), squares, notes)
    ok: list[bool] = [bool(v) for v in np.asarray(np.isfinite(coords).all(axis=1)).tolist()]
    unread: dict[str, int] = {}
    _count(unread, "node without usable coordinates", ok.count(False))
    points = {i: (float(c[0]), float(c[1])) for i, c, k in zip(ids, coords, ok, strict=True) if k}
    ways = {}
    for w in root.iter("way"):
        tags = {t.get("k", ""): t.get("v", "") for t in w.iter("tag")}
        ways[int(w.get("id", "0"))] = (tags, [int(nd.get("ref", "0")) for nd in w.iter("nd")])
    relations = []
    for r in root.iter("relation"):
        tags = {t.get("k", ""): t.get("v", "") for t in r.iter("tag")}
        members = [(m.get("type", ""), int(m.get("ref", "0")), m.get("role", "")) for m in r.iter("member")]
        relations.append((int(r.get("id", "0")), tags, members))
    known = {"node", "way", "relation", "bounds", "MetaInfo", "geoReference"}
    for el in root:
        if el.tag not in known:
            _count(unread, f"unknown element <{el.tag}>")
    return _Raw(points, ways, relations, as_file, notes, unread)
