"""OpenDRIVE importer: geometry primitives against hand-checked numbers, a hand-written road, the CARLA towns
against their own XML read independently here, and bad input."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import shapely
from pyproj import Transformer
from scipy.integrate import quad
from scipy.special import fresnel
from typer.testing import CliRunner

from cli.app import app
from model.conventions import BOUNDARY, CENTERLINE, DIVIDER, LAYER_HD, PED_CROSSING
from model.worlds.errors import WorldSourceError
from model.worlds.loader import detect_format, load_world
from model.worlds.opendrive import (
    DEFAULT_GEOREFERENCE,
    DRIVING_TYPES,
    Geometry,
    cubic_at,
    load_opendrive,
    opendrive_records,
    read_opendrive,
)
from model.worlds.stats import world_stats

CARLA = "opendrive/carla"


# --------------------------------------------------------------------------------------- primitives
def test_arc_quarter_circle_ends_where_trigonometry_says():
    r = 10.0
    g = Geometry(0.0, 5.0, -2.0, 0.0, math.pi * r / 2, "arc", (1 / r,))
    x, y, h = g.at(np.array([0.0, math.pi * r / 4, math.pi * r / 2]))
    assert np.allclose(x, [5.0, 5.0 + r * math.sin(math.pi / 4), 15.0], atol=1e-9)
    assert np.allclose(y, [-2.0, -2.0 + r * (1 - math.cos(math.pi / 4)), 8.0], atol=1e-9)
    assert np.allclose(h, [0.0, math.pi / 4, math.pi / 2])
    # turning right (negative curvature) from heading north: a half circle ends 2r to the east
    g = Geometry(0.0, 0.0, 0.0, math.pi / 2, math.pi * r, "arc", (-1 / r,))
    x, y, _ = g.at(np.array([math.pi * r]))
    assert abs(x[0] - 2 * r) < 1e-9 and abs(y[0]) < 1e-9


def test_clothoid_end_point_matches_fresnel_integrals():
    length, k1 = 60.0, 1 / 40.0
    c = k1 / length  # curvature grows by c per metre from 0
    g = Geometry(0.0, 0.0, 0.0, 0.0, length, "spiral", (0.0, k1))
    x, y, h = g.at(np.array([length]))
    fs, fc = fresnel(math.sqrt(c / math.pi) * length)
    scale = math.sqrt(math.pi / c)
    assert abs(x[0] - scale * fc) < 1e-7 and abs(y[0] - scale * fs) < 1e-7
    assert abs(h[0] - c * length**2 / 2) < 1e-12


def test_clothoid_from_nonzero_curvature_and_constant_one():
    k0, k1, length, hdg = 0.02, -0.01, 35.0, 0.7
    g = Geometry(0.0, 1.0, 2.0, hdg, length, "spiral", (k0, k1))

    def theta(s: float) -> float:
        return hdg + k0 * s + 0.5 * (k1 - k0) / length * s * s

    ex = 1.0 + quad(lambda s: math.cos(theta(s)), 0, 20.0, epsabs=1e-12)[0]
    ey = 2.0 + quad(lambda s: math.sin(theta(s)), 0, 20.0, epsabs=1e-12)[0]
    x, y, h = g.at(np.array([20.0]))
    assert abs(x[0] - ex) < 1e-8 and abs(y[0] - ey) < 1e-8 and abs(h[0] - theta(20.0)) < 1e-12
    same = Geometry(0.0, 0.0, 0.0, 0.0, 30.0, "spiral", (0.05, 0.05)).at(np.array([30.0]))
    arc = Geometry(0.0, 0.0, 0.0, 0.0, 30.0, "arc", (0.05,)).at(np.array([30.0]))
    assert np.allclose(np.ravel(same), np.ravel(arc), atol=1e-9)


def _arc_length(du, dv, p0: float, p1: float) -> float:
    return quad(lambda p: math.hypot(du(p), dv(p)), p0, p1, epsabs=1e-12)[0]


@pytest.mark.parametrize("p_range", ["normalized", "arcLength"])
def test_param_poly3_end_point_and_arc_length(p_range: str):
    u: tuple[float, ...] = (1.0, 30.0, -2.0, 0.5)  # aU..dU (p in [0, 1])
    v: tuple[float, ...] = (0.5, 0.0, 6.0, -1.5)
    p_end = 1.0
    if p_range == "arcLength":  # the same curve over p in [0, L]: coefficients divided by L^k
        p_end = _arc_length(lambda p: u[1] + 2 * u[2] * p + 3 * u[3] * p * p,
                            lambda p: v[1] + 2 * v[2] * p + 3 * v[3] * p * p, 0, 1)  # fmt: skip
        u = tuple(c / p_end**k for k, c in enumerate(u))
        v = tuple(c / p_end**k for k, c in enumerate(v))

    def du(p: float) -> float:
        return u[1] + 2 * u[2] * p + 3 * u[3] * p * p

    def dv(p: float) -> float:
        return v[1] + 2 * v[2] * p + 3 * v[3] * p * p

    length = _arc_length(du, dv, 0, p_end)
    hdg, x0, y0 = 0.3, 10.0, -4.0
    g = Geometry(0.0, x0, y0, hdg, length, "paramPoly3", (*u, *v), p_range)
    ue, ve = sum(u[k] * p_end**k for k in range(4)), sum(v[k] * p_end**k for k in range(4))
    x, y, _ = g.at(np.array([length]))
    assert abs(x[0] - (x0 + math.cos(hdg) * ue - math.sin(hdg) * ve)) < 1e-7
    assert abs(y[0] - (y0 + math.sin(hdg) * ue + math.cos(hdg) * ve)) < 1e-7
    # a point at s: the polynomial at the p where the arc length from 0 is s
    s = 0.4 * length
    (xs,), (ys,), _ = g.at(np.array([s]))
    lu, lv = (
        (xs - x0) * math.cos(hdg) + (ys - y0) * math.sin(hdg),
        -(xs - x0) * math.sin(hdg) + (ys - y0) * math.cos(hdg),
    )
    ps = np.linspace(0, p_end, 20001)
    k = int(np.argmin(np.hypot(np.polyval(u[::-1], ps) - lu, np.polyval(v[::-1], ps) - lv)))
    assert math.hypot(np.polyval(u[::-1], ps[k]) - lu, np.polyval(v[::-1], ps[k]) - lv) < 1e-3  # on the curve
    assert abs(_arc_length(du, dv, 0, ps[k]) - s) < 2e-3


def test_poly3_follows_its_cubic():
    a, b, c, d = 0.2, 0.1, 0.01, -0.0004
    u_end = 25.0
    length = quad(lambda t: math.sqrt(1 + (b + 2 * c * t + 3 * d * t * t) ** 2), 0, u_end, epsabs=1e-12)[0]
    g = Geometry(0.0, 0.0, 0.0, 0.0, length, "poly3", (a, b, c, d))
    x, y, h = g.at(np.array([0.0, length]))
    assert abs(x[1] - u_end) < 1e-6 and abs(y[1] - (a + b * u_end + c * u_end**2 + d * u_end**3)) < 1e-6
    assert abs(y[0] - a) < 1e-12 and abs(h[1] - math.atan(b + 2 * c * u_end + 3 * d * u_end**2)) < 1e-6


def test_lane_width_records_piecewise_cubic():
    recs = [(0.0, 3.0, 0.0, 0.0, 0.0), (10.0, 3.0, 0.1, 0.0, 0.0), (20.0, 4.0, 0.0, -0.01, 0.001)]
    w = cubic_at(recs, np.array([0.0, 9.99, 10.0, 15.0, 20.0, 23.0]))
    assert np.allclose(w, [3.0, 3.0, 3.0, 3.5, 4.0, 4.0 - 0.09 + 0.027])


# ------------------------------------------------------------------------------------ a hand-made road
ROAD = """<?xml version="1.0"?>
<OpenDRIVE><header revMajor="1" revMinor="4"/>
<road id="7" length="40" junction="-1">
  <planView><geometry s="0" x="100" y="50" hdg="0" length="40"><line/></geometry></planView>
  <lanes>
    <laneOffset s="0" a="0.5" b="0" c="0" d="0"/>
    <laneSection s="0">
      <left>
        <lane id="2" type="sidewalk"><width sOffset="0" a="2" b="0" c="0" d="0"/></lane>
        <lane id="1" type="driving"><link><successor id="1"/></link>
          <width sOffset="0" a="3.5" b="0" c="0" d="0"/><roadMark sOffset="0" type="curb"/></lane>
      </left>
      <center><lane id="0" type="none"><roadMark sOffset="0" type="solid solid" color="yellow"/></lane></center>
      <right>
        <lane id="-1" type="driving"><link><successor id="-1"/></link>
          <width sOffset="0" a="3" b="0" c="0" d="0"/><width sOffset="10" a="3" b="0.02" c="0" d="0"/>
          <roadMark sOffset="0" type="broken" color="standard"/><roadMark sOffset="15" type="none"/></lane>
        <lane id="-2" type="shoulder"><width sOffset="0" a="1" b="0" c="0" d="0"/></lane>
        <lane id="-3" type="sidewalk"><width sOffset="0" a="2" b="0" c="0" d="0"/></lane>
      </right>
    </laneSection>
    <laneSection s="20">
      <left><lane id="1" type="driving"><width sOffset="0" a="3.5" b="0" c="0" d="0"/></lane></left>
      <center><lane id="0" type="none"/></center>
      <right><lane id="-1" type="driving"><width sOffset="0" a="3.2" b="0" c="0" d="0"/></lane></right>
    </laneSection>
  </lanes>
  <objects>
    <object id="9" type="crosswalk" s="30" t="0" hdg="0" length="4" width="10"/>
    <object id="10" type="pole" s="5" t="8"/>
  </objects>
</road>
</OpenDRIVE>
"""


def _file_xy(records: list, georef: str = DEFAULT_GEOREFERENCE) -> list[np.ndarray]:
    back = Transformer.from_crs("EPSG:4326", georef, always_xy=True)
    return [np.stack(back.transform(r.lonlat[:, 0], r.lonlat[:, 1]), axis=1) for r in records]


def test_hand_made_road(tmp_path: Path):
    path = tmp_path / "road.xodr"
    path.write_text(ROAD)
    assert detect_format(path) == "opendrive"
    net = read_opendrive(path)
    recs = opendrive_records(net)
    xy = _file_xy(recs)
    by = {c: [(r, p) for r, p in zip(recs, xy, strict=True) if r.cls == c] for c in (PED_CROSSING, DIVIDER,
                                                                                      BOUNDARY, CENTERLINE)}  # fmt: skip
    # dividers: the double yellow centre line along the offset line (y = 50.5), the broken right lane line
    # for s in [0, 15] at y = 50.5 - 3 (s <= 10) then - 3 - 0.02 (s - 10); the curb is no divider
    marks = {r.attributes["mark_type"]: p for r, p in by[DIVIDER]}
    assert set(marks) == {"DOUBLE_SOLID_YELLOW", "DASHED_WHITE"}
    centre = marks["DOUBLE_SOLID_YELLOW"]
    assert np.allclose(centre[:, 1], 50.5, atol=1e-6) and np.isclose(centre[:, 0].min(), 100, atol=1e-6)
    assert np.isclose(centre[:, 0].max(), 120, atol=1e-6)  # the second section has no centre mark
    dash = marks["DASHED_WHITE"]
    s = dash[:, 0] - 100
    assert np.isclose(s.max(), 15, atol=1e-6)
    assert np.allclose(dash[:, 1], 50.5 - 3 - 0.02 * np.clip(s - 10, 0, None), atol=1e-6)
    assert dict(net.skipped)["roadMark type=curb: a kerb, not paint (boundaries come from the lane polygons)"] == 1
    assert dict(net.skipped)["object type=pole (not a crosswalk)"] == 1
    # boundary: the carriageway (driving + shoulder) is one polygon; its left kerb at y = 50.5 + 3.5 = 54
    (ring,) = [p for _, p in by[BOUNDARY]]
    poly = shapely.Polygon(ring)
    x0, y0, x1, y1 = poly.bounds
    assert np.allclose([x0, x1, y1], [100, 140, 54], atol=1e-6)
    assert np.isclose(y0, 50.5 - 3 - 0.02 * 10 - 1, atol=1e-6)  # at s = 20: lane -1 and the shoulder
    assert np.isclose(poly.area, 40 * 3.5 + 10 * 4 + (4 + 4.2) / 2 * 10 + 20 * 3.2, rtol=1e-4)
    # centerlines: 2 lanes x 2 sections, right lanes along s, left lanes against it, linked in travel order
    cl = {(r.attributes["section"], r.attributes["lane"]): (r, p) for r, p in by[CENTERLINE]}
    assert set(cl) == {(0, 1), (0, -1), (1, 1), (1, -1)}
    r, p = cl[(0, -1)]
    assert p[0, 0] < p[-1, 0] and np.isclose(p[0, 1], 50.5 - 1.5, atol=1e-6)
    assert r.attributes["successors"] == [cl[(1, -1)][0].attributes["lane_id"]]
    r, p = cl[(1, 1)]
    assert p[0, 0] > p[-1, 0] and np.isclose(p[0, 1], 50.5 + 1.75, atol=1e-6)
    assert r.attributes["successors"] == [cl[(0, 1)][0].attributes["lane_id"]]  # lane 1 of s=0 has it as successor
    # the crosswalk: a 4 x 10 box centred at s = 30 on the reference line
    ((cw, cp),) = by[PED_CROSSING]
    assert np.allclose(shapely.Polygon(cp).bounds, [128, 45, 132, 55], atol=1e-6)
    assert np.array_equal(cw.lonlat[0], cw.lonlat[-1])
    world = load_world(path)
    assert world.meta.source == "opendrive" and world.meta.hd_provenance == "designed HD"
    assert world_stats(world)["skipped"] == dict(net.skipped)


def test_geo_reference_is_used(tmp_path: Path):
    utm = "+proj=utm +zone=32 +ellps=WGS84 +datum=WGS84 +units=m +no_defs"
    path = tmp_path / "geo.xodr"
    path.write_text(ROAD.replace('<header revMajor="1" revMinor="4"/>',
                                 f'<header revMajor="1" revMinor="4"><geoReference><![CDATA[{utm} '
                                 '+geoidgrids=egm96_15.gtx]]></geoReference></header>').replace(
        'x="100" y="50"', 'x="500000" y="5400000"'))  # fmt: skip
    recs = opendrive_records(read_opendrive(path))
    lon, lat = recs[0].lonlat[0]
    assert 8.9 < lon < 9.1 and 48.7 < lat < 48.8  # UTM 32N, 500 km east, 5400 km north
    xy = _file_xy(recs, utm)
    assert np.isclose(min(p[:, 0].min() for p in xy), 500000, atol=1e-3)


# ----------------------------------------------------------------------------------------- real towns
@pytest.fixture(scope="module", params=["Town10HD", "Town04"])
def town(request: pytest.FixtureRequest, data: Path):
    path = data / CARLA / f"{request.param}.xodr"
    return path, ET.parse(path).getroot(), load_opendrive(path)


def test_town_counts_match_the_file(town):
    path, root, world = town
    roads = root.findall("road")
    driving = sum(1 for r in roads for sec in r.findall("lanes/laneSection")
                  for ln in sec.findall("*/lane") if ln.get("type", "").lower() in DRIVING_TYPES)  # fmt: skip
    crosswalks = sum(1 for r in roads for o in r.findall("objects/object") if o.get("type") == "crosswalk")
    others = sum(1 for r in roads for o in r.findall("objects/object") if o.get("type") != "crosswalk")
    assert len(read_opendrive(path).roads) == len(roads)
    assert len(world.of(LAYER_HD, CENTERLINE)) == driving
    assert len(world.of(LAYER_HD, PED_CROSSING)) == crosswalks > 0
    assert sum(n for why, n in world.meta.skipped if why.startswith("object type=")) == others
    assert world.meta.licence.startswith("MIT, Copyright (c) 2017-2020 Computer Vision Center")
    assert len(world.of(LAYER_HD, DIVIDER)) > 0 and len(world.of(LAYER_HD, BOUNDARY)) > 0


def test_town_lane_widths(town):
    """Neighbouring constant-width driving lanes -1 and -2 of a road: their centerlines lie (w1 + w2) / 2
    apart, with the widths read from the file here."""
    _, root, world = town
    lanes = {(e.attributes["road"], e.attributes["section"], e.attributes["lane"]): e
             for e in world.of(LAYER_HD, CENTERLINE)}  # fmt: skip
    checked = 0
    for r in root.findall("road"):
        if r.get("junction") != "-1":
            continue
        for k, sec in enumerate(r.findall("lanes/laneSection")):
            w = {}
            for ln in sec.findall("right/lane"):
                recs = ln.findall("width")
                if len(recs) == 1 and all(float(recs[0].get(c, "1")) == 0 for c in "bcd"):
                    w[int(ln.get("id", "0"))] = float(recs[0].get("a", "nan"))
            key1, key2 = (r.get("id"), k, -1), (r.get("id"), k, -2)
            if -1 in w and -2 in w and key1 in lanes and key2 in lanes:
                a, b = lanes[key1].xy, shapely.LineString(lanes[key2].xy)
                mid = a[len(a) // 2]
                assert abs(shapely.distance(shapely.Point(mid), b) - (w[-1] + w[-2]) / 2) < 0.02
                checked += 1
    assert checked >= 5


def test_town_boundaries_enclose_the_centerlines(town):
    _, _, world = town
    rings = [e.xy for e in world.of(LAYER_HD, BOUNDARY)]
    assert all(np.array_equal(r[0], r[-1]) for r in rings)  # whole contours: no crop edges in a .xodr
    ext = [shapely.Polygon(r) for r in rings if not shapely.LinearRing(r).is_ccw]  # exteriors clockwise
    holes = [shapely.Polygon(r) for r in rings if shapely.LinearRing(r).is_ccw]
    region = shapely.difference(shapely.union_all(ext), shapely.union_all(holes))
    edges = shapely.union_all([shapely.LineString(r) for r in rings])
    pts = shapely.points(np.concatenate([e.xy for e in world.of(LAYER_HD, CENTERLINE)]))
    inside = shapely.contains(shapely.buffer(region, 1e-6), pts)
    assert inside.mean() > 0.999, inside.mean()
    # and no boundary runs along a lane: centerline points keep at least a metre from every kerb
    assert (shapely.distance(pts, edges) > 1.0).mean() > 0.99


# ------------------------------------------------------------------------------------------ bad input
def test_bad_files_raise_world_source_errors(tmp_path: Path, data: Path):
    (tmp_path / "osm.xodr").write_text("<osm><node id='1' lat='1' lon='1'/></osm>")
    (tmp_path / "cut.xodr").write_bytes((data / CARLA / "Town01.xodr").read_bytes()[:20000])
    (tmp_path / "empty.xodr").write_text("<OpenDRIVE><header/></OpenDRIVE>")
    (tmp_path / "badnum.xodr").write_text(ROAD.replace('length="40" junction', 'length="forty" junction'))
    (tmp_path / "badgeo.xodr").write_text(
        ROAD.replace(
            '<header revMajor="1" revMinor="4"/>', "<header><geoReference>+proj=nowhere</geoReference></header>"
        )
    )
    for name, why in [("osm.xodr", "not an OpenDRIVE file"), ("cut.xodr", "not readable XML"),
                      ("empty.xodr", "without readable roads"), ("badnum.xodr", "malformed OpenDRIVE"),
                      ("badgeo.xodr", "geoReference")]:  # fmt: skip
        with pytest.raises(WorldSourceError, match=why):
            load_world(tmp_path / name)
        r = CliRunner().invoke(app, ["world", "stats", str(tmp_path / name)])
        assert r.exit_code == 2 and "error:" in r.output and "Traceback" not in r.output, (name, r.output)
