"""Compare two AV2 map versions of one block (default: 3bffdcff... and 7fab2350..., Pittsburgh).

    PYTHONPATH=. python bench/av2_versions.py [LOG_A LOG_B]

Both worlds are put in A's frame; the shared area is where both have lanes (5 m around their lane
centerlines, shrunk 3 m). Per class: elements there, and the metres of A (sampled every metre) that have
a counterpart in B within 5 cm, and the other way round. Also: shared ids, divider mark-type changes.
"""

from __future__ import annotations

import collections
import json
import sys

import numpy as np
import shapely

from model.conventions import CENTERLINE, DIVIDER, PED_CROSSING
from model.data_paths import data_dir
from model.worlds.loader import load_world
from model.worlds.world import MapElement, elements_from_records

TOL_M = 0.05


def geom(e: MapElement) -> shapely.Geometry:
    return shapely.LineString(e.xy)  # crossings compared by their outline


def matched_metres(src: list[MapElement], dst: list[MapElement], area: shapely.Geometry) -> tuple[int, int]:
    target = shapely.union_all([geom(e) for e in dst]) if dst else shapely.GeometryCollection()
    n = hit = 0
    for e in src:
        g = geom(e)
        for t in np.arange(0.0, g.length, 1.0):
            p = g.interpolate(t)
            if area.contains(p):
                n += 1
                hit += int(target.distance(p) <= TOL_M)
    return n, hit


def main() -> int:
    root = data_dir() / "av2"
    names = sys.argv[1:3] or ["3bffdcff-c3a7-38b6-a0f2-64196d130958", "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"]
    a, b = load_world(root / names[0]), load_world(root / names[1])
    b_el = elements_from_records(a.origin, b.to_records())

    def lanes(els: list[MapElement]) -> shapely.Geometry:
        return shapely.union_all([shapely.LineString(e.xy).buffer(5.0) for e in els if e.cls == CENTERLINE])

    area = lanes(a.elements).intersection(lanes(b_el)).buffer(-3.0)
    report: dict[str, object] = {
        "shared_area_m2": round(area.area),
        "shared_bbox_m": [round(v) for v in area.bounds],
    }
    for cls in (PED_CROSSING, DIVIDER, "boundary", CENTERLINE):
        ea = [e for e in a.elements if e.cls == cls and geom(e).intersects(area)]
        eb = [e for e in b_el if e.cls == cls and geom(e).intersects(area)]
        na, ha = matched_metres(ea, eb, area)
        nb, hb = matched_metres(eb, ea, area)
        report[cls] = {
            "elements": [len(ea), len(eb)],
            "metres_a_matched": [ha, na],
            "metres_b_matched": [hb, nb],
        }
    marks: collections.Counter[str] = collections.Counter()
    bdiv = [(geom(e), e.attributes["mark_type"]) for e in b_el if e.cls == DIVIDER]
    for e in a.of("hd", DIVIDER):
        g = geom(e)
        for t in np.arange(0.0, g.length, 1.0):
            p = g.interpolate(t)
            if area.contains(p) and bdiv:
                d, m = min((h.distance(p), mm) for h, mm in bdiv)
                if d <= TOL_M and m != e.attributes["mark_type"]:
                    marks[f"{e.attributes['mark_type']} -> {m}"] += 1
    report["divider_mark_changes_m"] = dict(marks)
    lane_ids = [{e.attributes.get("lane_id") for e in w.of("hd", CENTERLINE)} for w in (a, b)]
    report["shared_lane_ids"] = len(lane_ids[0] & lane_ids[1])
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
