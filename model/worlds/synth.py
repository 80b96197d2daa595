"""Synthesized HD: plausible lane-level geometry built from OpenStreetMap ways. Not surveyed; never call it HD
without "synthesized". Every simplification is listed in docs/worlds.md ("Synthesized HD"):

- each way is a road of constant width = lanes x lane width of its class (``CLASSES``); ``lanes=`` gives the
  total lane count, else the class default; ``oneway`` (yes/1/true/-1, roundabouts, motorways) decides
  whether there are two directions; traffic drives on the right;
- the road polygon is the way buffered by half its width (round ends and joins); boundaries are the
  contours of the union of the road polygons per vertical level (``layer``, bridges, tunnels), after a
  closing of ``KERB_RADIUS_M`` that rounds the concave corners of junctions like kerb radii;
- dividers are offset lines of the way: between the directions (``kind=centre``) and between lanes of one
  direction (``kind=lane``); they are cut out of junction discs (nodes where three or more way ends meet)
  of radius max half width + ``JUNCTION_MARGIN_M``;
- lane centerlines are offset lines at the lane centres, in their travel direction, not cut at junctions;
- ped crossings: ``footway=crossing`` ways as ``CROSSING_WIDTH_M`` bands along the way, and
  ``highway=crossing`` nodes on a road as bands across that road; both cut to the road surface; a node
  crossing that duplicates a way crossing is dropped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray

from model.conventions import BOUNDARY, CENTERLINE, DIVIDER, LAYER_HD, PED_CROSSING
from model.worlds.geom import polygon_contours
from model.worlds.osm import OsmData, OsmWay

F64 = NDArray[np.float64]
Item = tuple[str, str, F64, dict[str, Any]]

SYNTH_VERSION = "1"
KERB_RADIUS_M = 2.0
JUNCTION_MARGIN_M = 1.0
CROSSING_WIDTH_M = 3.0
MIN_CROSSING_AREA_M2 = 1.0


@dataclass(frozen=True)
class RoadClass:
    lane_width_m: float
    lanes_two_way: int  # default total lanes of a two-way way
    lanes_oneway: int  # default lanes of a one-way way


CLASSES: dict[str, RoadClass] = {
    "motorway": RoadClass(3.75, 4, 2),
    "trunk": RoadClass(3.5, 2, 2),
    "primary": RoadClass(3.5, 2, 1),
    "secondary": RoadClass(3.25, 2, 1),
    "tertiary": RoadClass(3.0, 2, 1),
    "unclassified": RoadClass(3.0, 2, 1),
    "residential": RoadClass(2.75, 2, 1),
    "road": RoadClass(2.75, 2, 1),
    "living_street": RoadClass(3.0, 1, 1),
    "service": RoadClass(3.0, 1, 1),
}
LINK = RoadClass(3.5, 2, 1)
ONEWAY_BY_DEFAULT = frozenset({"motorway", "motorway_link"})


@dataclass(frozen=True)
class RoadSpec:
    lanes_forward: int  # along the way's (possibly reversed) direction, on the right
    lanes_backward: int
    lane_width_m: float

    @property
    def width_m(self) -> float:
        return (self.lanes_forward + self.lanes_backward) * self.lane_width_m


def _int(tag: str | None) -> int | None:
    """Leading integer of a lanes-like tag ("2", "2;3" -> 2); None if absent or not positive."""
    if not tag:
        return None
    head = tag.split(";")[0].strip()
    return int(head) if head.isdigit() and int(head) > 0 else None


def road_spec(tags: dict[str, str]) -> tuple[RoadSpec, bool]:
    """Lane layout of a way and whether its geometry must be reversed (``oneway=-1``)."""
    hw = tags.get("highway", "road")
    rc = CLASSES.get(hw) or (LINK if hw.endswith("_link") else CLASSES["road"])
    ow = tags.get("oneway", "")
    reverse = ow == "-1"
    oneway = (
        ow in ("yes", "1", "true", "-1")
        or tags.get("junction") in ("roundabout", "circular")
        or (hw in ONEWAY_BY_DEFAULT and ow != "no")
    )
    lanes = _int(tags.get("lanes"))
    if oneway:
        return RoadSpec(lanes or rc.lanes_oneway, 0, rc.lane_width_m), reverse
    fwd, bwd = _int(tags.get("lanes:forward")), _int(tags.get("lanes:backward"))
    total = lanes or ((fwd or 0) + (bwd or 0)) or rc.lanes_two_way
    if total == 1:
        return RoadSpec(1, 0, rc.lane_width_m), False  # one shared lane: no centre line
    if fwd is None or bwd is None or fwd + bwd != total:
        fwd = total - total // 2
        bwd = total - fwd
    return RoadSpec(fwd, bwd, rc.lane_width_m), False


def _level(tags: dict[str, str]) -> int:
    lay = tags.get("layer", "").strip()
    if lay.lstrip("-").isdigit():
        return int(lay)
    if tags.get("bridge", "no") != "no":
        return 1
    if tags.get("tunnel", "no") != "no":
        return -1
    return 0


def _offset_parts(line: shapely.LineString, d: float) -> list[F64]:
    off = line if abs(d) < 1e-9 else shapely.offset_curve(line, d, join_style="round")
    return [np.asarray(g.coords) for g in shapely.get_parts(off) if isinstance(g, shapely.LineString) and g.length > 0]


@dataclass
class Junctions:
    """Nodes where three or more way ends meet (an interior node counts twice)."""

    xy: F64  # (k, 2)
    half_width_m: F64  # widest incident road's half width
    level: NDArray[np.int64]


def find_junctions(roads: list[OsmWay], specs: list[RoadSpec]) -> Junctions:
    degree: dict[int, int] = {}
    half: dict[int, float] = {}
    where: dict[int, tuple[F64, int]] = {}
    for w, s in zip(roads, specs, strict=True):
        ids = w.node_ids.tolist()
        for k, nid in enumerate(ids):
            degree[nid] = degree.get(nid, 0) + (1 if k in (0, len(ids) - 1) else 2)
            half[nid] = max(half.get(nid, 0.0), s.width_m / 2.0)
            where[nid] = (w.xy[k], _level(w.tags))
    nodes = [n for n, d in degree.items() if d >= 3]
    return Junctions(
        np.array([where[n][0] for n in nodes]).reshape(-1, 2),
        np.array([half[n] for n in nodes]),
        np.array([where[n][1] for n in nodes], dtype=np.int64),
    )


def _kerb_fillets(j: Junctions, road_geoms: list, levels: list[int]) -> list[tuple[int, shapely.Geometry]]:
    """Round the concave corners of each junction like kerbs: a closing (dilate, then erode) by
    ``KERB_RADIUS_M`` of the roads around the junction, kept within a disc around it. Closing only depends
    on the surface within twice the radius, so closing the roads cut to a slightly larger disc is exact."""
    r = KERB_RADIUS_M
    tree = shapely.STRtree(road_geoms)
    geoms = np.asarray(road_geoms, dtype=object)
    lv = np.asarray(levels)
    out: list[tuple[int, shapely.Geometry]] = []
    for xy, half, level in zip(j.xy, j.half_width_m, j.level, strict=True):
        centre = shapely.Point(xy)
        keep_r = half + 3.0 * r
        outer = centre.buffer(keep_r + 2.0 * r, quad_segs=4)
        idx = tree.query(outer, predicate="intersects")
        idx = idx[lv[idx] == level]
        if len(idx) < 2:
            continue
        local = shapely.union_all(shapely.intersection(geoms[idx], outer))
        closed = local.buffer(r, quad_segs=4).buffer(-r, quad_segs=4)
        out.append((int(level), shapely.intersection(closed, centre.buffer(keep_r, quad_segs=4))))
    return out


def _junction_discs(j: Junctions) -> shapely.Geometry:
    if not len(j.xy):
        return shapely.GeometryCollection()
    discs = shapely.buffer(shapely.points(j.xy), j.half_width_m + JUNCTION_MARGIN_M, quad_segs=4)
    return shapely.union_all(discs)


def _cut(lines: list[F64], discs: shapely.Geometry) -> list[F64]:
    if shapely.is_empty(discs) or not lines:
        return lines
    geoms = shapely.linestrings(
        np.concatenate(lines), indices=np.repeat(np.arange(len(lines)), [len(x) for x in lines])
    )
    tree = shapely.STRtree(shapely.get_parts(discs))
    line_i, disc_i = tree.query(geoms, predicate="intersects")
    out: list[F64] = [lines[i] for i in range(len(lines)) if i not in set(line_i.tolist())]
    parts = tree.geometries
    for i in np.unique(line_i):
        cut = shapely.difference(geoms[i], shapely.union_all(parts[disc_i[line_i == i]]))
        out.extend(
            np.asarray(g.coords) for g in shapely.get_parts(cut) if isinstance(g, shapely.LineString) and g.length > 0.5
        )
    return out


def _road_lines(w: OsmWay, spec: RoadSpec, reverse: bool) -> tuple[list[Item], list[tuple[F64, str]]]:
    """Lane centerlines (items) and (divider line, kind) of one way."""
    line = shapely.LineString(w.xy[::-1] if reverse else w.xy)
    n = spec.lanes_forward + spec.lanes_backward
    left_edge = spec.width_m / 2.0  # offsets: positive to the left of the way direction
    items: list[Item] = []
    for k in range(n):
        centre = left_edge - (k + 0.5) * spec.lane_width_m
        backward = k < spec.lanes_backward
        for pts in _offset_parts(line, centre):
            attrs = {
                "osm_id": w.osm_id,
                "synthesized": True,
                "direction": "backward" if backward else "forward",
            }
            items.append((LAYER_HD, CENTERLINE, pts[::-1] if backward else pts, attrs))
    dividers: list[tuple[F64, str]] = []
    for k in range(1, n):
        kind = "centre" if k == spec.lanes_backward else "lane"  # backward lanes are the left ones
        dividers.extend((pts, kind) for pts in _offset_parts(line, left_edge - k * spec.lane_width_m))
    return items, dividers


def _crossings(data: OsmData, roads: shapely.Geometry, road_geoms: list, specs: list[RoadSpec]) -> list[Item]:
    items: list[Item] = []
    polys: list[shapely.Geometry] = []
    in_way: set[int] = set()
    for cw in data.crossing_ways:
        in_way.update(cw.node_ids.tolist())
        band = shapely.intersection(shapely.LineString(cw.xy).buffer(CROSSING_WIDTH_M / 2, cap_style="flat"), roads)
        polys.extend(_keep(band, {"osm_id": cw.osm_id, "from": "footway=crossing"}, items))
    node_way: dict[int, tuple[int, int]] = {}
    for wi, w in enumerate(data.roads):
        for k, nid in enumerate(w.node_ids.tolist()):
            node_way.setdefault(nid, (wi, k))
    done = shapely.STRtree(polys) if polys else None
    for (nid, _, tags), xy in zip(data.crossing_nodes, data.crossing_xy, strict=True):
        if tags.get("crossing") == "no" or nid in in_way or nid not in node_way:
            continue
        wi, k = node_way[nid]
        w = data.roads[wi]
        a, b = w.xy[max(k - 1, 0)], w.xy[min(k + 1, len(w.xy) - 1)]
        heading = math.atan2(b[1] - a[1], b[0] - a[0])
        half_across = specs[wi].width_m / 2.0 + 1.0
        c, s = math.cos(heading), math.sin(heading)
        d = CROSSING_WIDTH_M / 2.0
        corners = [
            (u * c - v * s + xy[0], u * s + v * c + xy[1])
            for u, v in ((-d, -half_across), (d, -half_across), (d, half_across), (-d, half_across))
        ]
        band = shapely.intersection(shapely.Polygon(corners), road_geoms[wi])
        if done is not None and len(done.query(band, predicate="intersects")):
            continue
        _keep(band, {"osm_node": nid, "from": "highway=crossing"}, items)
    return items


def _keep(band: shapely.Geometry, attrs: dict[str, Any], items: list[Item]) -> list[shapely.Geometry]:
    parts = [p for p in shapely.get_parts(band) if isinstance(p, shapely.Polygon) and p.area >= MIN_CROSSING_AREA_M2]
    if not parts:
        return []
    best = max(parts, key=lambda p: p.area)
    ring = np.asarray(shapely.orient_polygons(best).exterior.coords)
    items.append((LAYER_HD, PED_CROSSING, ring, {**attrs, "synthesized": True}))
    return [best]


def synthesize_hd(data: OsmData) -> list[Item]:
    """Synthesized HD items (layer, cls, world xy, attributes) in ``data``'s world frame."""
    specs: list[RoadSpec] = []
    items: list[Item] = []
    dividers: list[tuple[F64, str]] = []
    road_geoms = []
    levels: dict[int, list[shapely.Geometry]] = {}
    for w in data.roads:
        spec, reverse = road_spec(w.tags)
        specs.append(spec)
        poly = shapely.LineString(w.xy).buffer(spec.width_m / 2.0, quad_segs=4)
        road_geoms.append(poly)
        levels.setdefault(_level(w.tags), []).append(poly)
        lanes, divs = _road_lines(w, spec, reverse)
        items.extend(lanes)
        dividers.extend(divs)
    junctions = find_junctions(data.roads, specs)
    discs = _junction_discs(junctions)
    for kind in ("centre", "lane"):
        for d in _cut([d for d, k in dividers if k == kind], discs):
            items.append((LAYER_HD, DIVIDER, d, {"synthesized": True, "kind": kind}))
    for lvl, patch in _kerb_fillets(junctions, road_geoms, [_level(w.tags) for w in data.roads]):
        levels[lvl].append(patch)
    surface = []
    for lvl in sorted(levels):
        union = shapely.union_all(levels[lvl])
        surface.append(union)
        for ring in polygon_contours(union):
            items.append((LAYER_HD, BOUNDARY, ring, {"synthesized": True, "level": lvl}))
    items.extend(_crossings(data, shapely.union_all(surface), road_geoms, specs))
    return items
