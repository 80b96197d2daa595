"""The OpenDRIVE file as records: roads (reference line, lane offsets, lane sections, links, objects),
junction connections; what is not read is counted in ``Network.skipped``."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from model.worlds.errors import WorldSourceError
from model.worlds.opendrive.reference import Cubic, Geometry, RefLine


# -------------------------------------------------------------------------------------------- parsing
@dataclass
class Lane:
    id: int
    type: str  # lower case
    widths: list[Cubic]  # starts relative to the lane section's s
    marks: list[dict[str, Any]]  # sOffset (relative), type, color, ...
    predecessor: int | None = None
    successor: int | None = None
    uses_border: bool = False


@dataclass
class LaneSection:
    s: float
    left: list[Lane]  # ids 1, 2, ... (inner to outer)
    right: list[Lane]  # ids -1, -2, ...
    center: Lane | None


@dataclass
class RoadLink:
    element_type: str  # road | junction
    element_id: str
    contact: str | None  # start | end (roads)


@dataclass
class Road:
    id: str
    junction: str  # "-1" outside junctions
    length: float
    ref: RefLine
    lane_offset: list[Cubic]
    sections: list[LaneSection]
    objects: list[ET.Element]
    predecessor: RoadLink | None = None
    successor: RoadLink | None = None


@dataclass
class Connection:
    incoming: str
    connecting: str
    contact: str
    lane_links: list[tuple[int, int]]


@dataclass
class Network:
    roads: dict[str, Road]
    junctions: dict[str, list[Connection]]
    georeference: str | None
    skipped: Counter[str] = field(default_factory=Counter)


def float_attr(el: ET.Element, name: str, default: float | None = None) -> float:
    v = el.get(name)
    if v is None:
        if default is None:
            raise ValueError(f"<{el.tag}> lacks {name!r}")
        return default
    return float(v)


def _geometry(g: ET.Element, skipped: Counter[str]) -> Geometry | None:
    s, x, y, hdg, length = (float_attr(g, k) for k in ("s", "x", "y", "hdg", "length"))
    kids = [c for c in g if c.tag in ("line", "arc", "spiral", "poly3", "paramPoly3")]
    if not kids:
        skipped["planView geometry of unknown kind (road cut there)"] += 1
        return None
    c = kids[0]
    if c.tag == "line":
        return Geometry(s, x, y, hdg, length, "line")
    if c.tag == "arc":
        return Geometry(s, x, y, hdg, length, "arc", (float_attr(c, "curvature"),))
    if c.tag == "spiral":
        return Geometry(s, x, y, hdg, length, "spiral", (float_attr(c, "curvStart"), float_attr(c, "curvEnd")))
    if c.tag == "poly3":
        return Geometry(s, x, y, hdg, length, "poly3", tuple(float_attr(c, k) for k in "abcd"))
    names = ("aU", "bU", "cU", "dU", "aV", "bV", "cV", "dV")
    p_range = c.get("pRange", "normalized")
    if p_range not in ("arcLength", "normalized"):
        raise ValueError(f"paramPoly3 pRange {p_range!r} (expected arcLength or normalized)")
    return Geometry(s, x, y, hdg, length, "paramPoly3", tuple(float_attr(c, k) for k in names), p_range)


def _cubics(els: list[ET.Element], start: str) -> list[Cubic]:
    recs = [
        (float_attr(e, start), float_attr(e, "a"), float_attr(e, "b"), float_attr(e, "c"), float_attr(e, "d"))
        for e in els
    ]
    return sorted(recs, key=lambda r: r[0])


def _lane(el: ET.Element) -> Lane:
    link = el.find("link")
    pred = succ = None
    if link is not None:
        p, q = link.find("predecessor"), link.find("successor")
        pred = int(p.get("id", "0")) if p is not None else None
        succ = int(q.get("id", "0")) if q is not None else None
    marks: list[dict[str, Any]] = []
    for m in el.findall("roadMark"):
        marks.append(
            {"sOffset": float_attr(m, "sOffset", 0.0), **{k: v for k, v in m.attrib.items() if k != "sOffset"}}
        )
    marks.sort(key=lambda m: float(m["sOffset"]))
    widths = el.findall("width")
    return Lane(
        id=int(el.get("id", "0")),
        type=el.get("type", "none").lower(),
        widths=_cubics(widths, "sOffset"),
        marks=marks,
        predecessor=pred,
        successor=succ,
        uses_border=not widths and el.find("border") is not None,
    )


def _link(el: ET.Element | None) -> RoadLink | None:
    if el is None:
        return None
    return RoadLink(el.get("elementType", "road"), el.get("elementId", ""), el.get("contactPoint"))


def _road(r: ET.Element, skipped: Counter[str]) -> Road | None:
    rid = r.get("id", "")
    length = float_attr(r, "length")
    geoms: list[Geometry] = []
    for g in r.findall("planView/geometry"):
        geo = _geometry(g, skipped)
        if geo is None:
            break
        geoms.append(geo)
    if not geoms:
        skipped["road without a readable reference line"] += 1
        return None
    geoms.sort(key=lambda g: g.s)
    if geoms[-1].s + geoms[-1].length < length - 1e-3:  # a cut plan view: the lanes end where it ends
        length = geoms[-1].s + geoms[-1].length
    sections: list[LaneSection] = []
    for sec in r.findall("lanes/laneSection"):
        if sec.get("singleSide", "false") == "true":
            skipped["laneSection singleSide=true (read as both sides)"] += 1
        left = sorted((_lane(e) for e in sec.findall("left/lane")), key=lambda ln: ln.id)
        right = sorted((_lane(e) for e in sec.findall("right/lane")), key=lambda ln: -ln.id)
        centre = sec.find("center/lane")
        sections.append(LaneSection(float_attr(sec, "s"), left, right, _lane(centre) if centre is not None else None))
    sections.sort(key=lambda sc: sc.s)
    link = r.find("link")
    return Road(
        id=rid,
        junction=r.get("junction", "-1"),
        length=length,
        ref=RefLine(geoms),
        lane_offset=_cubics(r.findall("lanes/laneOffset"), "s"),
        sections=sections,
        objects=r.findall("objects/object"),
        predecessor=_link(link.find("predecessor") if link is not None else None),
        successor=_link(link.find("successor") if link is not None else None),
    )


def read_opendrive(path: Path) -> Network:
    """Parse an .xodr file; a non-OpenDRIVE, truncated or malformed file raises WorldSourceError."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise WorldSourceError(f"{path}: not readable XML ({exc})") from exc
    if root.tag != "OpenDRIVE":
        raise WorldSourceError(f"{path}: not an OpenDRIVE file (root element <{root.tag}>, expected <OpenDRIVE>)")
    skipped: Counter[str] = Counter()
    try:
        roads: dict[str, Road] = {}
        for r in root.findall("road"):
            road = _road(r, skipped)
            if road is not None:
                roads[road.id] = road
        junctions: dict[str, list[Connection]] = {}
        for j in root.findall("junction"):
            conns = []
            for c in j.findall("connection"):
                links = [(int(ll.get("from", "0")), int(ll.get("to", "0"))) for ll in c.findall("laneLink")]
                conns.append(Connection(c.get("incomingRoad", ""), c.get("connectingRoad", ""),
                                        c.get("contactPoint", "start"), links))  # fmt: skip
            junctions[j.get("id", "")] = conns
    except ValueError as exc:
        raise WorldSourceError(f"{path}: malformed OpenDRIVE ({exc})") from exc
    if not roads:
        raise WorldSourceError(f"{path}: an OpenDRIVE file without readable roads")
    geo = root.find("header/geoReference")
    text = (geo.text or "").strip() if geo is not None else ""
    header_offset = root.find("header/offset")
    if header_offset is not None and any(float(header_offset.get(k, "0")) for k in ("x", "y", "hdg")):
        skipped["header offset (not applied)"] += 1
    return Network(roads, junctions, text or None, skipped)
