"""Lanelet2 HD maps (.osm): through the ``lanelet2`` package when it imports, else a plain OSM XML parse.

One reading of the XML gives every node's coordinates (lat/lon, or ``local_x``/``local_y`` in its MGRS square,
see ``_choose_coords``) and the inventory of what the file holds. The topology (which lanelets load, their
bounds in travel direction, the linestrings) comes from the ``lanelet2`` package where it imports, else from
the same XML; both fill one small form and one conversion makes the world:
- dividers: ``line_thin`` / ``line_thick`` linestrings (dashed, solid, solid_dashed, ...);
- boundaries: ``road_border`` and ``curbstone`` linestrings. A file that tags neither (the CARMA and
  scenario-simulator style) marks its kerbs as plain solid lines or untyped bounds: there a solid or untyped
  line with drivable lanelets on one side only is a boundary, one with lanelets on both sides a divider
  (solid) or unknown paint (untyped, counted);
- ped crossings: ``crosswalk`` lanelets (left bound + reversed right bound) and ``zebra_marking``
  linestrings (a linestring is its marking's centreline, so the crossing is a 4 m wide band along it);
  crosswalk lanelets bounded by a wall, fence or building are footpaths along a facade, not road crossings;
- lane centerlines: every lanelet's midline; successors are the lanelets whose bounds start at the points
  where this one's bounds end (Lanelet2's own notion of "follows").
Everything else (other linestring and relation types, missing nodes, degenerate ways, lanelets without
exactly one left and one right bound) is counted per reason in ``meta.unread``.
"""

from __future__ import annotations

import hashlib
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray

from model.conventions import BOUNDARY, CENTERLINE, DIVIDER, LAYER_HD, PED_CROSSING
from model.worlds.errors import WorldSourceError
from model.worlds.geom import midline, orient_ring
from model.worlds.lanelet2_read import _count, _Raw, _read_raw, _xml_root
from model.worlds.records import MapElementRecord
from model.worlds.world import MapWorld, WorldMeta

F64 = NDArray[np.float64]

DIVIDER_TYPES = frozenset({"line_thin", "line_thick"})
BOUNDARY_TYPES = frozenset({"road_border", "curbstone"})
SOLID_SUBTYPES = frozenset({"solid", "solid_solid"})
UNTYPED = ""
ZEBRA_TYPE = "zebra_marking"
ZEBRA_WIDTH_M = 4.0  # German zebra crossings: at least 3 m, usually 4 m
NOT_ON_ROAD = frozenset({"wall", "fence", "building"})
# Lanelets that are not driven on: they do not make a line a kerb between lanes.
PEDESTRIAN_SUBTYPES = frozenset({"crosswalk", "walkway", "stairs"})
# One-sidedness test of a kerb candidate: probes this far to each side, every SIDE_STEP_M along the line; a
# side "has a lanelet" when at least SIDE_MIN of its probes lie inside a drivable lanelet (lanes >= 2.5 m).
SIDE_OFFSET_M = 1.0
SIDE_STEP_M = 2.0
SIDE_MIN = 0.5
# Licences of the real files in ../shared/data/lanelet2 (data README); only used when that licence file
# lies beside the map, else the licence file(s) found there are named.
KNOWN_LICENCES: dict[str, tuple[str, str]] = {
    "mapping_example.osm": ("BSD-3-Clause", "LICENSE_BSD3"),
    "istanbul-autoware.osm": ("Apache-2.0", "LICENSE_Apache-2.0"),
    "tfhrc-mclean.osm": ("Apache-2.0", "LICENSE_Apache-2.0"),
    "borregas-ave.osm": ("Apache-2.0", "LICENSE_Apache-2.0"),
    **{f"inD_{i}.osm": ("GPL-3.0", "LICENSE_GPL-3.0") for i in range(1, 5)},
    **{f"rounD_{i}.osm": ("GPL-3.0", "LICENSE_GPL-3.0") for i in range(3)},
}


@dataclass
class _L2:
    points: dict[int, tuple[float, float]] = field(default_factory=dict)  # id -> (lon, lat)
    lines: dict[int, tuple[dict[str, str], list[int]]] = field(default_factory=dict)  # id -> (tags, point ids)
    # (id, tags, left point ids, right point ids, left line id, right line id), bounds in travel direction
    lanelets: list[tuple[int, dict[str, str], list[int], list[int], int, int]] = field(default_factory=list)


def lanelet2_available() -> bool:
    try:
        import lanelet2  # noqa: F401
        import lanelet2.io  # noqa: F401
    except ImportError:
        return False
    return True


# ------------------------------------------------------------------------------------------ topology
def _orient_bounds(
    left: list[int], right: list[int], pts: dict[int, tuple[float, float]]
) -> tuple[list[int], list[int]]:
    """Bounds in the lanelet's travel direction, as Lanelet2 orients them on load: the right bound follows
    the left one, and the travel direction is the one that puts the left bound on the left (the polygon
    left bound + reversed right bound is then clockwise; the signed area is robust to bounds of unequal
    point counts, where a midpoint test is not: it agrees with the package on every real file)."""
    a = np.array([pts[left[0]], pts[left[-1]]])
    b = np.array([pts[right[0]], pts[right[-1]]])
    scale = np.array([np.cos(np.radians(a[0, 1])), 1.0])  # lon/lat -> locally isotropic units
    a, b = a * scale, b * scale
    same = np.linalg.norm(a[0] - b[0]) + np.linalg.norm(a[1] - b[1])
    flipped = np.linalg.norm(a[0] - b[1]) + np.linalg.norm(a[1] - b[0])
    if flipped < same:
        right = right[::-1]
    ring = (np.array([pts[i] for i in left] + [pts[i] for i in right[::-1]]) - a[0] / scale) * scale
    x, y = ring[:, 0], ring[:, 1]
    if np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0:  # counter-clockwise: "left" lies on the right
        left, right = left[::-1], right[::-1]
    return left, right


def _lines(raw: _Raw) -> dict[int, tuple[dict[str, str], list[int]]]:
    """Ways with their located nodes (missing references are counted and left out, as loadRobust does)."""
    out = {}
    for wid, (tags, refs) in raw.ways.items():
        located = [r for r in refs if r in raw.points]
        _count(raw.unread, "way node reference missing", len(refs) - len(located))
        out[wid] = (tags, located)
    return out


def _xml_lanelets(
    raw: _Raw, lines: dict[int, tuple[dict[str, str], list[int]]]
) -> list[tuple[int, dict[str, str], list[int], list[int], int, int]]:
    """Lanelet relations with exactly one left and one right bound of >= 2 located points (the rest counted)."""
    out = []
    for rid, tags, members in raw.relations:
        if tags.get("type") != "lanelet":
            continue
        lefts = [ref for t, ref, role in members if t == "way" and role == "left"]
        rights = [ref for t, ref, role in members if t == "way" and role == "right"]
        if len(lefts) != 1 or len(rights) != 1:
            _count(raw.unread, "lanelet without exactly one left and one right bound")
            continue
        if lefts[0] not in lines or rights[0] not in lines:
            _count(raw.unread, "lanelet bound way missing")
            continue
        left, right = lines[lefts[0]][1], lines[rights[0]][1]
        if len(left) < 2 or len(right) < 2:
            _count(raw.unread, "lanelet bound with < 2 located points")
            continue
        left, right = _orient_bounds(left, right, raw.points)
        out.append((rid, tags, left, right, lefts[0], rights[0]))
    return sorted(out, key=lambda t: t[0])


def _build_xml(raw: _Raw) -> _L2:
    lines = _lines(raw)
    return _L2(raw.points, lines, _xml_lanelets(raw, lines))


def _build_lanelet2(path: Path, raw: _Raw) -> _L2:
    """Topology through the lanelet2 package; coordinates from the one XML reading (``raw``)."""
    import lanelet2
    from lanelet2.io import Origin
    from lanelet2.projection import UtmProjector

    first = next(iter(raw.points.values()))
    proj = UtmProjector(Origin(first[1], first[0]))  # any origin: only ids and orientation are used
    with tempfile.TemporaryDirectory() as tmp:
        src = path
        if not raw.latlon_as_file:  # the package reads lat/lon only: hand it the chosen coordinates
            src = Path(tmp) / path.name
            _write_with_coords(path, raw, src)
        try:
            lmap, _ = lanelet2.io.loadRobust(str(src), proj)  # tolerates dangling references
        except RuntimeError as exc:
            raise WorldSourceError(f"{path}: not a readable Lanelet2 map ({exc})") from exc
    out = _L2(raw.points, _lines(raw))
    _xml_lanelets(raw, out.lines)  # the same accounting of unreadable lanelets as the XML path makes
    for ll in lmap.laneletLayer:
        left, right = ll.leftBound, ll.rightBound  # already oriented along the lanelet
        if len(left) < 2 or len(right) < 2:
            continue
        out.lanelets.append(
            (
                ll.id,
                {k: str(v) for k, v in ll.attributes.items()},
                [p.id for p in left],
                [p.id for p in right],
                left.id,
                right.id,
            )
        )
    out.lanelets.sort(key=lambda t: t[0])
    return out


def _write_with_coords(path: Path, raw: _Raw, dest: Path) -> None:
    root, _ = _xml_root(path)
    for n in root.iter("node"):
        p = raw.points.get(int(n.get("id", "0")))
        if p is not None:
            n.set("lon", repr(p[0]))
            n.set("lat", repr(p[1]))
    ET.ElementTree(root).write(dest, encoding="utf-8", xml_declaration=True)


# ------------------------------------------------------------------------------------------ classes
def _metric(data: _L2) -> dict[int, tuple[float, float]]:
    from model.geometry.frames import GeoPose, wgs84_to_ego

    ids = list(data.points)
    ll = np.array([data.points[i] for i in ids])
    x, y = wgs84_to_ego(GeoPose(float(ll[0, 1]), float(ll[0, 0]), 0.0), ll[:, 0], ll[:, 1])
    return {i: (float(a), float(b)) for i, a, b in zip(ids, x, y, strict=True)}


def _drivable_cover(data: _L2, xy: dict[int, tuple[float, float]]) -> Any:
    polys = []
    for _, tags, left, right, _, _ in data.lanelets:
        if tags.get("subtype", "") in PEDESTRIAN_SUBTYPES:
            continue
        ring = [xy[i] for i in left] + [xy[i] for i in right[::-1]]
        if len(ring) >= 3:
            polys.append(shapely.make_valid(shapely.Polygon(ring)))
    cover = shapely.union_all(polys) if polys else shapely.Polygon()
    shapely.prepare(cover)
    return cover


def _sides(line_xy: F64, cover: Any) -> tuple[float, float]:
    """Fractions of probes SIDE_OFFSET_M to the left and to the right of the line inside drivable lanelets."""
    line = shapely.LineString(line_xy)
    length = line.length
    if length <= 0.0:
        return 0.0, 0.0
    d = np.arange(SIDE_STEP_M / 2, length, SIDE_STEP_M) if length > SIDE_STEP_M else np.array([length / 2])
    eps = min(0.1, length / 4)
    p = shapely.get_coordinates(shapely.line_interpolate_point(line, d))
    a = shapely.get_coordinates(shapely.line_interpolate_point(line, np.clip(d - eps, 0, length)))
    b = shapely.get_coordinates(shapely.line_interpolate_point(line, np.clip(d + eps, 0, length)))
    t = b - a
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    n = np.stack([-t[:, 1], t[:, 0]], axis=1) * SIDE_OFFSET_M  # left normal
    left = shapely.contains_xy(cover, p[:, 0] + n[:, 0], p[:, 1] + n[:, 1])
    right = shapely.contains_xy(cover, p[:, 0] - n[:, 0], p[:, 1] - n[:, 1])
    return float(left.mean()), float(right.mean())


def _classify_lines(data: _L2, unread: dict[str, int], notes: list[str]) -> list[MapElementRecord]:
    kerbs_tagged = any(tags.get("type") in BOUNDARY_TYPES for tags, _ in data.lines.values())
    if kerbs_tagged:
        notes.append("kerbs tagged road_border/curbstone: every line_thin/line_thick is paint")
    else:
        notes.append(
            "no road_border/curbstone: solid and untyped lines with drivable lanelets on one side only are boundaries"
        )
    bounds = {lb for *_, lb, _ in data.lanelets} | {rb for *_, rb in data.lanelets}
    xy: dict[int, tuple[float, float]] = {}
    cover: Any = None

    def one_sided(ids: list[int]) -> bool | None:
        """True: lanelets on one side only; False: on both; None: on neither."""
        nonlocal xy, cover
        if cover is None:
            xy = _metric(data)
            cover = _drivable_cover(data, xy)
        left, right = _sides(np.array([xy[i] for i in ids]), cover)
        sides = (left >= SIDE_MIN) + (right >= SIDE_MIN)
        return None if sides == 0 else sides == 1

    def ll(ids: list[int]) -> F64:
        return np.array([data.points[i] for i in ids], dtype=np.float64)

    recs: list[MapElementRecord] = []
    for lid in sorted(data.lines):
        tags, ids = data.lines[lid]
        kind, sub = tags.get("type", UNTYPED), tags.get("subtype", "")
        attrs: dict[str, Any] = {"id": lid, "type": kind, "subtype": sub}
        if len(ids) < 2:
            _count(unread, "linestring with < 2 located points")
            continue
        if kind == ZEBRA_TYPE:
            continue  # a crossing (_zebras)
        if kind in BOUNDARY_TYPES:
            recs.append(MapElementRecord(LAYER_HD, BOUNDARY, ll(ids), attrs))
        elif kind in DIVIDER_TYPES and (kerbs_tagged or sub not in SOLID_SUBTYPES):
            recs.append(MapElementRecord(LAYER_HD, DIVIDER, ll(ids), attrs))
        elif kind in DIVIDER_TYPES:  # a solid line in a file without kerb tags
            side = one_sided(ids)
            if side:
                recs.append(MapElementRecord(LAYER_HD, BOUNDARY, ll(ids), {**attrs, "from": "one-sided solid"}))
            else:
                recs.append(MapElementRecord(LAYER_HD, DIVIDER, ll(ids), attrs))
        elif kind == UNTYPED and lid in bounds and not kerbs_tagged:
            side = one_sided(ids)
            if side:
                recs.append(MapElementRecord(LAYER_HD, BOUNDARY, ll(ids), {**attrs, "from": "one-sided untyped"}))
            elif side is None:
                _count(unread, "untyped lanelet bound next to no drivable lanelet")
            else:
                _count(unread, "untyped lanelet bound between lanelets (paint unknown)")
        elif kind == UNTYPED:
            _count(unread, "untyped linestring" + (" (lanelet bound)" if lid in bounds else ""))
        else:
            _count(unread, f"linestring type {kind!r} (no map class)")
    return recs


def lanelet2_world_parts(
    path: Path, use_lanelet2: bool | None = None
) -> tuple[list[MapElementRecord], dict[str, int], list[str]]:
    """(records, unread counts per reason, notes) of a Lanelet2 file."""
    if use_lanelet2 is None:
        use_lanelet2 = lanelet2_available()
    try:
        raw = _read_raw(path)
        data = _build_lanelet2(path, raw) if use_lanelet2 else _build_xml(raw)
    except WorldSourceError:
        raise
    except ValueError as exc:  # bad numbers
        raise WorldSourceError(f"{path}: malformed Lanelet2 map ({exc})") from exc
    if not data.lanelets:
        raise WorldSourceError(f"{path}: no lanelets (not a Lanelet2 map)")
    unread, notes = raw.unread, raw.notes
    for _, tags, _ in raw.relations:
        if tags.get("type") != "lanelet":
            _count(unread, f"relation type {tags.get('type', '')!r} (no map class)")

    def ll(ids: list[int]) -> F64:
        return np.array([data.points[i] for i in ids], dtype=np.float64)

    recs = _classify_lines(data, unread, notes)
    by_start: dict[tuple[int, int], list[int]] = {}
    for lid, _, left, right, _, _ in data.lanelets:
        by_start.setdefault((left[0], right[0]), []).append(lid)
    for lid, tags, left, right, lb, rb in data.lanelets:
        sub = tags.get("subtype", "")
        if sub == "crosswalk":
            bound_types = {data.lines[lb][0].get("type"), data.lines[rb][0].get("type")}
            if bound_types & NOT_ON_ROAD:
                _count(unread, "crosswalk lanelet along a wall/fence/building (a footpath)")
            else:
                ring = orient_ring(np.concatenate([ll(left), ll(right)[::-1]]))
                ring[-1] = ring[0]
                recs.append(MapElementRecord(LAYER_HD, PED_CROSSING, ring, {"id": lid, "from": "crosswalk"}))
        succ = sorted(by_start.get((left[-1], right[-1]), []))
        lane = {"lanelet_id": lid, "successors": succ, "subtype": sub}
        recs.append(MapElementRecord(LAYER_HD, CENTERLINE, midline(ll(left), ll(right)), lane))
    recs.extend(_zebras(data))
    return recs, dict(sorted(unread.items())), notes


def lanelet2_records(path: Path, use_lanelet2: bool | None = None) -> list[MapElementRecord]:
    return lanelet2_world_parts(path, use_lanelet2)[0]


def _zebras(data: _L2) -> list[MapElementRecord]:
    """Zebra markings as bands around their linestring, built in a local metric frame and mapped back."""
    from model.geometry.frames import GeoPose, ego_to_wgs84, wgs84_to_ego

    out: list[MapElementRecord] = []
    for lid in sorted(data.lines):
        tags, ids = data.lines[lid]
        if tags.get("type") != ZEBRA_TYPE or len(ids) < 2:
            continue
        lonlat = np.array([data.points[i] for i in ids])
        local = GeoPose(float(lonlat[0, 1]), float(lonlat[0, 0]), 0.0)
        x, y = wgs84_to_ego(local, lonlat[:, 0], lonlat[:, 1])
        band = shapely.LineString(np.stack([x, y], 1)).buffer(ZEBRA_WIDTH_M / 2, cap_style="flat")
        ring = orient_ring(np.asarray(band.exterior.coords))
        lon, lat = ego_to_wgs84(local, ring[:, 0], ring[:, 1])
        ringll = np.stack([lon, lat], 1)
        ringll[-1] = ringll[0]
        out.append(MapElementRecord(LAYER_HD, PED_CROSSING, ringll, {"id": lid, "from": ZEBRA_TYPE}))
    return out


def _licence(path: Path) -> str:
    beside = sorted(p.name for p in path.parent.glob("LICENSE*"))
    known = KNOWN_LICENCES.get(path.name)
    if known and any(b.startswith(known[1]) for b in beside):
        return known[0]
    if len(beside) == 1:
        return f"see {beside[0]} beside the map"
    if beside:
        return f"see the licence files beside the map ({', '.join(beside)})"
    return "see the licence file beside the map"


def load_lanelet2(path: str | Path, use_lanelet2: bool | None = None) -> MapWorld:
    """A Lanelet2 .osm map (lat/lon, or local_x/local_y with mgrs_code, node coordinates)."""
    path = Path(path)
    records, unread, notes = lanelet2_world_parts(path, use_lanelet2)
    meta = WorldMeta(
        name=path.stem[:64],
        source="lanelet2",
        licence=_licence(path),
        version=hashlib.sha256(path.read_bytes()).hexdigest()[:16],
        skipped=tuple(sorted(unread.items())),
        notes=tuple(notes),
    )
    return MapWorld.from_records(records, meta)
