"""Lanelet2 HD maps (.osm): through the ``lanelet2`` package when it imports, else a plain OSM XML parse.

Both paths fill the same small form (points, linestrings with tags, lanelets with oriented bounds) and one
conversion makes the world:
- dividers: ``line_thin`` / ``line_thick`` linestrings (any subtype: dashed, solid, solid_dashed, ...);
- boundaries: ``road_border`` and ``curbstone`` linestrings;
- ped crossings: ``crosswalk`` lanelets (left bound + reversed right bound) and ``zebra_marking``
  linestrings (a linestring is its marking's centreline, so the crossing is a 4 m wide band along it);
  crosswalk lanelets bounded by a wall, fence or building are footpaths along a facade, not road crossings,
  and are skipped;
- lane centerlines: every lanelet's midline; successors are the lanelets whose bounds start at the points
  where this one's bounds end (Lanelet2's own notion of "follows").
"""

from __future__ import annotations

import hashlib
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
from model.worlds.records import MapElementRecord
from model.worlds.world import MapWorld, WorldMeta

F64 = NDArray[np.float64]

DIVIDER_TYPES = frozenset({"line_thin", "line_thick"})
BOUNDARY_TYPES = frozenset({"road_border", "curbstone"})
ZEBRA_TYPE = "zebra_marking"
ZEBRA_WIDTH_M = 4.0  # German zebra crossings: at least 3 m, usually 4 m
NOT_ON_ROAD = frozenset({"wall", "fence", "building"})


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


def _orient_bounds(
    left: list[int], right: list[int], pts: dict[int, tuple[float, float]]
) -> tuple[list[int], list[int]]:
    """Bounds in the lanelet's travel direction, as Lanelet2 orients them on load: the right bound follows
    the left one, and the travel direction is the one that puts the left bound on the left."""
    a = np.array([pts[left[0]], pts[left[-1]]])
    b = np.array([pts[right[0]], pts[right[-1]]])
    scale = np.array([np.cos(np.radians(a[0, 1])), 1.0])  # lon/lat -> locally isotropic units
    a, b = a * scale, b * scale
    same = np.linalg.norm(a[0] - b[0]) + np.linalg.norm(a[1] - b[1])
    flipped = np.linalg.norm(a[0] - b[1]) + np.linalg.norm(a[1] - b[0])
    if flipped < same:
        right, b = right[::-1], b[::-1]
    mid = np.array([pts[left[len(left) // 2]], pts[right[len(right) // 2]]]) * scale
    travel = (a[1] + b[1]) - (a[0] + b[0])
    to_left = mid[0] - mid[1]
    if travel[0] * to_left[1] - travel[1] * to_left[0] < 0:  # "left" bound lies on the right: reverse
        left, right = left[::-1], right[::-1]
    return left, right


def _parse_xml(path: Path) -> _L2:
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise WorldSourceError(f"{path}: not readable OSM XML ({exc})") from exc
    out = _L2()
    for n in root.iter("node"):
        out.points[int(n.get("id", "0"))] = (float(n.get("lon", "nan")), float(n.get("lat", "nan")))
    for w in root.iter("way"):
        tags = {t.get("k", ""): t.get("v", "") for t in w.iter("tag")}
        refs = [int(nd.get("ref", "0")) for nd in w.iter("nd")]
        out.lines[int(w.get("id", "0"))] = (tags, [r for r in refs if r in out.points])  # as loadRobust
    for r in root.iter("relation"):
        tags = {t.get("k", ""): t.get("v", "") for t in r.iter("tag")}
        if tags.get("type") != "lanelet":
            continue
        roles = {m.get("role"): int(m.get("ref", "0")) for m in r.iter("member") if m.get("type") == "way"}
        if roles.get("left") not in out.lines or roles.get("right") not in out.lines:
            continue  # dangling references: skipped, as loadRobust leaves such lanelets without bounds
        left, right = out.lines[roles["left"]][1], out.lines[roles["right"]][1]
        if len(left) < 2 or len(right) < 2:
            continue
        left, right = _orient_bounds(left, right, out.points)
        out.lanelets.append((int(r.get("id", "0")), tags, left, right, roles["left"], roles["right"]))
    return out


def _parse_lanelet2(path: Path) -> _L2:
    import lanelet2
    from lanelet2.io import Origin
    from lanelet2.projection import UtmProjector

    # Any origin works: every point is projected and projected back with the same projector.
    first = _first_node(path)
    proj = UtmProjector(Origin(first[1], first[0]))
    try:
        lmap, _ = lanelet2.io.loadRobust(str(path), proj)  # tolerates dangling references, like the XML path
    except RuntimeError as exc:
        raise WorldSourceError(f"{path}: not a readable Lanelet2 map ({exc})") from exc
    out = _L2()

    def lonlat(p: Any) -> tuple[float, float]:
        g = proj.reverse(lanelet2.core.BasicPoint3d(p.x, p.y, 0.0))
        return (g.lon, g.lat)

    for ls in lmap.lineStringLayer:
        ids = [p.id for p in ls]
        for p in ls:
            if p.id not in out.points:
                out.points[p.id] = lonlat(p)
        out.lines[ls.id] = ({k: str(v) for k, v in ls.attributes.items()}, ids)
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


def _first_node(path: Path) -> tuple[float, float]:
    try:
        for _, el in ET.iterparse(path, events=("start",)):
            if el.tag == "node":
                return (float(el.get("lon", "0")), float(el.get("lat", "0")))
    except (ET.ParseError, ValueError) as exc:
        raise WorldSourceError(f"{path}: not readable OSM XML ({exc})") from exc
    raise WorldSourceError(f"{path}: no nodes")


def lanelet2_records(path: Path, use_lanelet2: bool | None = None) -> list[MapElementRecord]:
    if use_lanelet2 is None:
        use_lanelet2 = lanelet2_available()
    try:
        data = _parse_lanelet2(path) if use_lanelet2 else _parse_xml(path)
    except WorldSourceError:
        raise
    except ValueError as exc:  # bad numbers
        raise WorldSourceError(f"{path}: malformed Lanelet2 map ({exc})") from exc
    if not data.lanelets:
        raise WorldSourceError(f"{path}: no lanelets (not a Lanelet2 map)")

    def ll(ids: list[int]) -> F64:
        return np.array([data.points[i] for i in ids], dtype=np.float64)

    recs: list[MapElementRecord] = []
    for lid in sorted(data.lines):
        tags, ids = data.lines[lid]
        kind = tags.get("type", "")
        attrs: dict[str, Any] = {"id": lid, "type": kind, "subtype": tags.get("subtype", "")}
        if len(ids) < 2:
            continue
        if kind in DIVIDER_TYPES:
            recs.append(MapElementRecord(LAYER_HD, DIVIDER, ll(ids), attrs))
        elif kind in BOUNDARY_TYPES:
            recs.append(MapElementRecord(LAYER_HD, BOUNDARY, ll(ids), attrs))
    by_start: dict[tuple[int, int], list[int]] = {}
    for lid, _, left, right, _, _ in data.lanelets:
        by_start.setdefault((left[0], right[0]), []).append(lid)
    for lid, tags, left, right, lb, rb in data.lanelets:
        sub = tags.get("subtype", "")
        if sub == "crosswalk":
            bound_types = {data.lines[lb][0].get("type"), data.lines[rb][0].get("type")}
            if not bound_types & NOT_ON_ROAD:
                ring = orient_ring(np.concatenate([ll(left), ll(right)[::-1]]))
                ring[-1] = ring[0]
                recs.append(MapElementRecord(LAYER_HD, PED_CROSSING, ring, {"id": lid, "from": "crosswalk"}))
        succ = sorted(by_start.get((left[-1], right[-1]), []))
        lane = {"lanelet_id": lid, "successors": succ, "subtype": sub}
        recs.append(MapElementRecord(LAYER_HD, CENTERLINE, midline(ll(left), ll(right)), lane))
    recs.extend(_zebras(data))
    return recs


def _zebras(data: _L2) -> list[MapElementRecord]:
    """Zebra markings as bands around their linestring, built in a local metric frame and mapped back."""
    from model.geometry.frames import Pose, ego_to_wgs84, wgs84_to_ego

    out: list[MapElementRecord] = []
    for lid in sorted(data.lines):
        tags, ids = data.lines[lid]
        if tags.get("type") != ZEBRA_TYPE or len(ids) < 2:
            continue
        lonlat = np.array([data.points[i] for i in ids])
        local = Pose(float(lonlat[0, 1]), float(lonlat[0, 0]), 0.0)
        x, y = wgs84_to_ego(local, lonlat[:, 0], lonlat[:, 1])
        band = shapely.LineString(np.stack([x, y], 1)).buffer(ZEBRA_WIDTH_M / 2, cap_style="flat")
        ring = orient_ring(np.asarray(band.exterior.coords))
        lon, lat = ego_to_wgs84(local, ring[:, 0], ring[:, 1])
        ringll = np.stack([lon, lat], 1)
        ringll[-1] = ringll[0]
        out.append(MapElementRecord(LAYER_HD, PED_CROSSING, ringll, {"id": lid, "from": ZEBRA_TYPE}))
    return out


def load_lanelet2(path: str | Path, use_lanelet2: bool | None = None) -> MapWorld:
    """A Lanelet2 .osm map (WGS84 node coordinates)."""
    path = Path(path)
    records = lanelet2_records(path, use_lanelet2)
    licence = "see the licence file beside the map"
    if any(path.parent.glob("LICENSE_BSD3*")):
        licence = "BSD-3-Clause"
    meta = WorldMeta(
        name=path.stem[:64],
        source="lanelet2",
        licence=licence,
        version=hashlib.sha256(path.read_bytes()).hexdigest()[:16],
    )
    return MapWorld.from_records(records, meta)
