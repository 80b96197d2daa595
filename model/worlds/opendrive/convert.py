"""OpenDRIVE records -> map elements: lane borders and polygons, road marks as dividers, carriageway contours
as boundaries, crosswalk objects, lane centerlines; the geo-reference; ``load_opendrive``."""

from __future__ import annotations

import hashlib
import math
import xml.etree.ElementTree as ET
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray
from pyproj import CRS, Transformer
from pyproj.exceptions import CRSError
from scipy.spatial import cKDTree

from model.conventions import BOUNDARY, CENTERLINE, DIVIDER, LAYER_HD, PED_CROSSING
from model.worlds.errors import WorldSourceError
from model.worlds.geom import merge_lines, orient_ring, polygon_contours
from model.worlds.opendrive.parse import Lane, Network, Road, float_attr, read_opendrive
from model.worlds.opendrive.reference import F64, S_EPS, SAMPLE_STEP_M, cubic_at
from model.worlds.records import MapElementRecord
from model.worlds.world import DESIGNED, MapWorld, WorldMeta

# Lane types that make up the paved carriageway (their union's contour is the boundary); sidewalk, border,
# curb, median, none, rail and tram lanes are not. Shoulders and parking lanes are paved road surface.
CARRIAGEWAY_TYPES = frozenset(
    {"driving", "entry", "exit", "onramp", "offramp", "connectingramp", "bidirectional", "parking", "shoulder",
     "stop", "restricted", "biking", "roadworks"}
)  # fmt: skip
# Lane types a car drives along: these get centerlines (parking and shoulder lanes do not).
DRIVING_TYPES = frozenset({"driving", "entry", "exit", "onramp", "offramp", "connectingramp", "bidirectional"})
CLOSE_M = 0.05  # closing radius of the carriageway union: seams where road ends meet (< 10 cm) vanish
SAME_PAINT_M = 0.1  # marks are 0.1-0.15 m wide: lines closer than this are one painted line
MIN_PIECE_M = 0.5  # a remainder of a partly repeated mark shorter than this is dropped
SNAP_M = 0.05  # divider ends closer than this are one point before pieces are joined
# OpenDRIVE road mark type -> Argoverse 2 style pattern (model/priorbench reads AV2 mark types).
MARK_PATTERN = {
    "solid": "SOLID",
    "broken": "DASHED",
    "solid solid": "DOUBLE_SOLID",
    "broken broken": "DOUBLE_DASH",
    "solid broken": "SOLID_DASH",
    "broken solid": "DASH_SOLID",
    "botts dots": "DASHED",  # a row of raised markers: broken paint for a sensor
}
NOT_PAINT = {"curb": "a kerb, not paint (boundaries come from the lane polygons)", "grass": "grass, not paint"}
COLOURS = {"standard": "WHITE", "white": "WHITE", "yellow": "YELLOW", "blue": "BLUE", "green": "GREEN",
           "red": "RED", "orange": "ORANGE"}  # fmt: skip
DEFAULT_GEOREFERENCE = "+proj=tmerc +lat_0=0 +lon_0=0 +k=1 +x_0=0 +y_0=0 +datum=WGS84 +units=m +no_defs"
_VERTICAL = ("+geoidgrids", "+vunits", "+geoid_crs")
LICENCE_UNKNOWN = "see the licence file beside the map"


@dataclass
class _SectionGeom:
    s: F64  # (N,) road s of the samples
    x: F64
    y: F64
    hdg: F64
    t_offset: F64  # laneOffset at the samples
    borders: dict[int, F64]  # lane id -> t of its outer border (0 -> the offset line)

    def points(self, t: F64, m: NDArray[np.bool_] | slice = slice(None)) -> F64:
        """(N, 2) points at lateral offsets ``t`` of the samples ``m``."""
        x, y, h = self.x[m], self.y[m], self.hdg[m]
        return np.stack([x - np.sin(h) * t, y + np.cos(h) * t], axis=1)


def _samples(s0: float, s1: float, extra: list[float]) -> F64:
    n = max(1, math.ceil((s1 - s0) / SAMPLE_STEP_M))
    s = np.unique(np.concatenate([np.linspace(s0, s1, n + 1), [e for e in extra if s0 < e < s1]]))
    keep = np.concatenate([[True], np.diff(s) > S_EPS])
    keep[-1] = True
    s = s[keep]
    if len(s) > 2 and s[-1] - s[-2] <= S_EPS:
        s = np.delete(s, -2)
    return s


def _section_geom(road: Road, k: int) -> _SectionGeom | None:
    sec = road.sections[k]
    s0 = sec.s
    s1 = road.sections[k + 1].s if k + 1 < len(road.sections) else road.length
    if s1 - s0 <= S_EPS:
        return None
    extra = [g.s for g in road.ref.geometries] + [r[0] for r in road.lane_offset]
    for ln in [*sec.left, *sec.right, *([sec.center] if sec.center else [])]:
        extra += [s0 + w[0] for w in ln.widths] + [s0 + m["sOffset"] for m in ln.marks]
    s = _samples(s0, s1, extra)
    x, y, h = road.ref.at(s)
    t_off = cubic_at(road.lane_offset, s)
    borders: dict[int, F64] = {0: t_off}
    acc = t_off.copy()
    for ln in sec.left:
        acc = acc + np.maximum(cubic_at(ln.widths, s - s0), 0.0)
        borders[ln.id] = acc
    acc = t_off.copy()
    for ln in sec.right:
        acc = acc - np.maximum(cubic_at(ln.widths, s - s0), 0.0)
        borders[ln.id] = acc
    return _SectionGeom(s, x, y, h, t_off, borders)


def _inner(lane_id: int) -> int:
    return lane_id - 1 if lane_id > 0 else lane_id + 1


def lane_polygon(g: _SectionGeom, lane_id: int) -> shapely.Geometry:
    inner, outer = g.points(g.borders[_inner(lane_id)]), g.points(g.borders[lane_id])
    return shapely.make_valid(shapely.Polygon(np.concatenate([inner, outer[::-1]])))


def _mark_type(mark: dict[str, Any]) -> str | None:
    kind = str(mark.get("type", "none")).lower()
    pattern = MARK_PATTERN.get(kind)
    if pattern is None:
        return None
    return f"{pattern}_{COLOURS.get(str(mark.get('color', 'standard')).lower(), 'WHITE')}"


def _mark_runs(marks: list[dict[str, Any]], length: float) -> list[tuple[float, float, dict[str, Any]]]:
    """(start, end, mark) of a lane's road marks in one section, consecutive records of the same type and
    colour fused (RoadRunner exports split one line into many records)."""
    runs: list[tuple[float, float, dict[str, Any]]] = []
    for i, m in enumerate(marks):
        end = marks[i + 1]["sOffset"] if i + 1 < len(marks) else length
        same = runs and (runs[-1][2].get("type"), runs[-1][2].get("color")) == (m.get("type"), m.get("color"))
        if same and abs(runs[-1][1] - m["sOffset"]) <= S_EPS:
            runs[-1] = (runs[-1][0], end, runs[-1][2])
        else:
            runs.append((m["sOffset"], end, m))
    return runs


def _dividers(net: Network, geoms: dict[tuple[str, int], _SectionGeom]) -> list[tuple[F64, dict[str, Any]]]:
    pieces: list[tuple[F64, tuple[str, str, str]]] = []
    for (rid, k), g in geoms.items():
        sec = net.roads[rid].sections[k]
        s0 = g.s[0]
        for ln in [*sec.left, *sec.right, *([sec.center] if sec.center else [])]:
            for a, b, mark in _mark_runs(ln.marks, g.s[-1] - s0):
                kind = str(mark.get("type", "none")).lower()
                if kind == "none":
                    continue
                mt = _mark_type(mark)
                if mt is None:
                    net.skipped[f"roadMark type={kind}: " + NOT_PAINT.get(kind, "unknown type, not a divider")] += 1
                    continue
                m = (g.s >= s0 + a - S_EPS) & (g.s <= s0 + b + S_EPS)
                if m.sum() < 2:
                    net.skipped["roadMark shorter than its lane section's sampling"] += 1
                    continue
                xy = g.points(g.borders[ln.id][m], m)
                pieces.append((xy, (mt, kind, str(mark.get("color", "standard")).lower())))
    pieces = _drop_repeated_paint(pieces, net.skipped)
    _snap_ends([p for p, _ in pieces])
    out: list[tuple[F64, dict[str, Any]]] = []
    for key in sorted({k for _, k in pieces}):
        for line in merge_lines([p for p, k in pieces if k == key]):
            out.append((line, {"mark_type": key[0], "odr_type": key[1], "colour": key[2]}))
    return out


def _drop_repeated_paint(pieces: list[tuple[F64, Any]], skipped: Counter[str]) -> list[tuple[F64, Any]]:
    """Junction connecting roads that leave one lane overlap, and each carries the lane's marks: paint
    within ``SAME_PAINT_M`` of a longer piece already kept is the same paint, taken once (the rest of a
    partly covered piece stays when longer than ``MIN_PIECE_M``)."""
    if len(pieces) < 2:
        return pieces
    lines = np.array([shapely.LineString(p) for p, _ in pieces], dtype=object)
    order = np.argsort(-shapely.length(lines), kind="stable")
    rank = np.empty(len(order), dtype=np.int64)
    rank[order] = np.arange(len(order))
    tree = shapely.STRtree(lines)
    kept = np.zeros(len(pieces), dtype=bool)
    out: list[tuple[F64, Any]] = []
    for i in order:
        near = tree.query(lines[i], predicate="dwithin", distance=SAME_PAINT_M)
        near = near[kept[near] & (rank[near] < rank[i])]
        if not len(near):
            kept[i] = True
            out.append(pieces[i])
            continue
        rest = shapely.difference(lines[i], shapely.union_all(shapely.buffer(lines[near], SAME_PAINT_M)))
        parts = [q for q in shapely.get_parts(shapely.line_merge(rest)) if q.length > MIN_PIECE_M]
        if not parts:
            skipped["roadMark repeated by an overlapping road (same paint, taken once)"] += 1
            continue
        kept[i] = True  # what remains of it may cover later, shorter pieces
        out.extend((np.asarray(q.coords, dtype=np.float64), pieces[i][1]) for q in parts)
    return out


def _snap_ends(lines: list[F64]) -> None:
    """Move line ends closer than SNAP_M onto their common mean (in place), so that the pieces of two
    roads that meet can be joined: each road's end is computed from its own reference line."""
    if len(lines) < 2:
        return
    ends = np.array([[ln[0], ln[-1]] for ln in lines]).reshape(-1, 2)
    pairs = cKDTree(ends).query_pairs(SNAP_M, output_type="ndarray")
    if not len(pairs):
        return
    parent = np.arange(len(ends))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = int(parent[i])
        return i

    for a, b in pairs:
        ra, rb = root(int(a)), root(int(b))
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([root(i) for i in range(len(ends))])
    means = np.zeros((len(ends), 2))
    np.add.at(means, roots, ends)
    means /= np.maximum(np.bincount(roots, minlength=len(ends)), 1)[:, None]
    for i, ln in enumerate(lines):
        ln[0], ln[-1] = means[roots[2 * i]], means[roots[2 * i + 1]]


def _boundaries(net: Network, geoms: dict[tuple[str, int], _SectionGeom]) -> list[F64]:
    polys = []
    for (rid, k), g in geoms.items():
        sec = net.roads[rid].sections[k]
        for ln in [*sec.left, *sec.right]:
            if ln.type in CARRIAGEWAY_TYPES:
                p = lane_polygon(g, ln.id)
                if p.area > 0:
                    polys.append(p)
    if not polys:
        return []
    grown = shapely.buffer(np.asarray(polys, dtype=object), CLOSE_M, join_style="mitre")
    union = shapely.union_all(grown).buffer(-CLOSE_M, join_style="mitre")
    return polygon_contours(union)


def _crosswalks(net: Network) -> list[tuple[F64, dict[str, Any]]]:
    out: list[tuple[F64, dict[str, Any]]] = []
    for road in net.roads.values():
        for obj in road.objects:
            kind = obj.get("type", "none")
            if kind.lower() != "crosswalk":
                net.skipped[f"object type={kind} (not a crosswalk)"] += 1
                continue
            if obj.find("repeat") is not None:
                net.skipped["crosswalk object with <repeat> (repeats not expanded)"] += 1
            try:
                ring = _crosswalk_ring(road, obj)
            except ValueError as exc:
                raise WorldSourceError(f"road {road.id} object {obj.get('id')}: malformed ({exc})") from exc
            if ring is None:
                net.skipped["crosswalk object without outline or length/width"] += 1
                continue
            out.append((ring, {"object_id": obj.get("id"), "road": road.id, "name": obj.get("name", "")}))
    return out


def _crosswalk_ring(road: Road, obj: ET.Element) -> F64 | None:
    s, t = float_attr(obj, "s"), float_attr(obj, "t", 0.0)
    x, y, h = (float(v[0]) for v in road.ref.at(np.array([s])))
    ox, oy = x - math.sin(h) * t, y + math.cos(h) * t
    heading = h + float_attr(obj, "hdg", 0.0)
    outline = obj.find("outline")
    if outline is None:
        outline = obj.find("outlines/outline")
    pts: F64 | None = None
    if outline is not None and outline.findall("cornerLocal"):
        uv = np.array([[float_attr(c, "u"), float_attr(c, "v")] for c in outline.findall("cornerLocal")])
        c, sn = math.cos(heading), math.sin(heading)
        pts = np.stack([ox + c * uv[:, 0] - sn * uv[:, 1], oy + sn * uv[:, 0] + c * uv[:, 1]], axis=1)
    elif outline is not None and outline.findall("cornerRoad"):
        st = np.array([[float_attr(c, "s"), float_attr(c, "t")] for c in outline.findall("cornerRoad")])
        cx, cy, ch = road.ref.at(st[:, 0])
        pts = np.stack([cx - np.sin(ch) * st[:, 1], cy + np.cos(ch) * st[:, 1]], axis=1)
    elif obj.get("length") is not None and obj.get("width") is not None:
        hl, hw = (
            float_attr(obj, "length") / 2.0,
            float_attr(obj, "width") / 2.0,
        )  # the box is centred on the object's position
        uv = np.array([[-hl, -hw], [hl, -hw], [hl, hw], [-hl, hw]])
        c, sn = math.cos(heading), math.sin(heading)
        pts = np.stack([ox + c * uv[:, 0] - sn * uv[:, 1], oy + sn * uv[:, 0] + c * uv[:, 1]], axis=1)
    if pts is None or len(np.unique(np.round(pts, 6), axis=0)) < 3:
        return None
    poly = shapely.make_valid(shapely.Polygon(pts))
    if poly.area <= 0:
        return None
    if not isinstance(poly, shapely.Polygon):  # a self-crossing outline: its hull
        poly = poly.convex_hull
    return orient_ring(np.asarray(poly.exterior.coords))


_Node = tuple[str, int, int]  # (road id, lane section index, lane id)


def _lane_of(road: Road, k: int, lane_id: int) -> Lane | None:
    sec = road.sections[k]
    for ln in [*sec.left, *sec.right]:
        if ln.id == lane_id:
            return ln
    return None


def _section_at(road: Road, contact: str | None) -> int:
    return 0 if contact == "start" else len(road.sections) - 1


def _successors(net: Network, node: _Node) -> list[_Node]:
    """Lanes a car enters from the end of ``node`` in its travel direction (right-hand traffic)."""
    rid, k, lid = node
    road = net.roads[rid]
    lane = _lane_of(road, k, lid)
    assert lane is not None
    forward = lid < 0
    link_id = lane.successor if forward else lane.predecessor
    nxt = k + 1 if forward else k - 1
    if 0 <= nxt < len(road.sections):
        found = {link_id} if link_id is not None else set()
        for cand in [*road.sections[nxt].left, *road.sections[nxt].right]:  # links written on one side only
            if (cand.predecessor if forward else cand.successor) == lid:
                found.add(cand.id)
        return [(rid, nxt, i) for i in sorted(found)]
    rlink = road.successor if forward else road.predecessor
    if rlink is None:
        return []
    if rlink.element_type == "road":
        other = net.roads.get(rlink.element_id)
        if other is None or link_id is None or not other.sections:
            return []
        return [(other.id, _section_at(other, rlink.contact), link_id)]
    out = []
    for c in net.junctions.get(rlink.element_id, []):
        other = net.roads.get(c.connecting)
        if c.incoming != rid or other is None or not other.sections:
            continue
        out += [(other.id, _section_at(other, c.contact), to) for frm, to in c.lane_links if frm == lid]
    return out


def _centerlines(net: Network, geoms: dict[tuple[str, int], _SectionGeom]) -> list[tuple[F64, dict[str, Any]]]:
    nodes: list[tuple[_Node, F64]] = []
    for (rid, k), g in geoms.items():
        sec = net.roads[rid].sections[k]
        for ln in [*sec.left, *sec.right]:
            if ln.type not in DRIVING_TYPES:
                continue
            xy = g.points((g.borders[_inner(ln.id)] + g.borders[ln.id]) / 2.0)
            nodes.append(((rid, k, ln.id), xy if ln.id < 0 else xy[::-1].copy()))
    index = {n: i for i, (n, _) in enumerate(nodes)}
    out = []
    for i, ((rid, k, lid), xy) in enumerate(nodes):
        road = net.roads[rid]
        succ = sorted({index[s] for s in _successors(net, (rid, k, lid)) if s in index})
        attrs = {
            "lane_id": i,
            "successors": succ,
            "lane_type": "VEHICLE",  # the Argoverse 2 word for car lanes, which model/priorbench routes along
            "odr_type": _lane_of(road, k, lid).type,  # type: ignore[union-attr]
            "road": rid,
            "section": k,
            "lane": lid,
            "junction": road.junction,
            "is_intersection": road.junction != "-1",
        }
        out.append((xy, attrs))
    return out


def _transformer(georef: str | None) -> Transformer:
    text = georef or DEFAULT_GEOREFERENCE
    proj = " ".join(tok for tok in text.split() if not tok.startswith(_VERTICAL))  # heights are dropped
    try:
        return Transformer.from_crs(CRS.from_user_input(proj), "EPSG:4326", always_xy=True)
    except CRSError as exc:
        raise WorldSourceError(f"geoReference {text!r} is not a projection pyproj reads ({exc})") from exc


def opendrive_records(net: Network) -> list[MapElementRecord]:
    """The HD records of a parsed network (WGS84); adds what it skips to ``net.skipped``."""
    geoms: dict[tuple[str, int], _SectionGeom] = {}
    for rid, road in net.roads.items():
        for k, sec in enumerate(road.sections):
            if any(ln.uses_border for ln in [*sec.left, *sec.right]):
                net.skipped["lane section with <border> lanes instead of <width> (section skipped)"] += 1
                continue
            g = _section_geom(road, k)
            if g is None:
                net.skipped["lane section of zero length"] += 1
                continue
            geoms[(rid, k)] = g
    items: list[tuple[str, F64, dict[str, Any]]] = []
    items += [(PED_CROSSING, ring, a) for ring, a in _crosswalks(net)]
    items += [(DIVIDER, line, a) for line, a in _dividers(net, geoms)]
    items += [(BOUNDARY, ring, {}) for ring in _boundaries(net, geoms)]
    items += [(CENTERLINE, line, a) for line, a in _centerlines(net, geoms)]
    to_geo = _transformer(net.georeference)
    records = []
    for cls, xy, attrs in items:
        lon, lat = to_geo.transform(xy[:, 0], xy[:, 1])
        ll = np.stack([np.asarray(lon), np.asarray(lat)], axis=1)
        if cls == PED_CROSSING or np.array_equal(xy[0], xy[-1]):
            ll[-1] = ll[0]  # rings stay exactly closed after the projection
        records.append(MapElementRecord(LAYER_HD, cls, ll, attrs))
    return records


def _licence(path: Path) -> str:
    for lic in sorted(path.parent.glob("LICENSE*")):
        lines = [ln.strip() for ln in lic.read_text(errors="replace").splitlines()]
        text = " ".join(ln for ln in lines if ln)
        kind = "MIT" if "MIT" in lic.name.upper() or "MIT License" in text else lic.stem
        at = text.find("Copyright")
        notice = text[at : text.find(".", at) + 1 if "." in text[at:] else None] if at >= 0 else ""
        return f"{kind}{', ' + notice if notice else ''} ({lic.name} beside the map)"
    return LICENCE_UNKNOWN


def load_opendrive(path: str | Path) -> MapWorld:
    """An ASAM OpenDRIVE .xodr road network as a world of designed HD elements."""
    path = Path(path)
    net = read_opendrive(path)
    try:
        records = opendrive_records(net)
    except WorldSourceError as exc:
        raise WorldSourceError(f"{path}: {exc}") from exc
    if not records:
        raise WorldSourceError(f"{path}: no lanes, marks or crosswalks to import")
    meta = WorldMeta(
        name=path.stem[:64],
        source="opendrive",
        licence=_licence(path),
        version=hashlib.sha256(path.read_bytes()).hexdigest()[:16],
        hd_provenance=DESIGNED,
        skipped=tuple(sorted(net.skipped.items())),
    )
    return MapWorld.from_records(records, meta)
