"""Element-level differences between the two AV2 versions of one Pittsburgh block: what HD-EX `outdated`
mode is calibrated against (docs/priorbench.md).

    PYTHONPATH=. python bench/hdex_calibration.py [LOG_A LOG_B]

In the shared area (as bench/av2_versions.py: where both versions have lanes), each element of one version is
sampled every metre; an element is *present* in the other version when at least half of its samples lie within
5 cm of an element of the same class there, else *missing*. For present dividers, *restriped* = at least half of
the matched samples have another mark type. Samples farther than 5 cm are split into *shifted* (a counterpart of
the same class within 0.5 lane = 1.75 m) and *absent* (none). Prints one JSON document.
"""

from __future__ import annotations

import json
import sys
from typing import Any

import numpy as np
import shapely

from model.conventions import BOUNDARY, CENTERLINE, DIVIDER, PED_CROSSING
from model.data_paths import data_dir
from model.worlds.loader import load_world
from model.worlds.world import MapElement, MapWorld, elements_from_records

TOL_M = 0.05
SHIFT_M = 1.75


def _samples(e: MapElement, area: shapely.Geometry) -> list[shapely.Point]:
    g = shapely.LineString(e.xy)
    pts = [g.interpolate(t) for t in np.arange(0.0, g.length, 1.0)]
    return [p for p in pts if area.contains(p)]


def compare(src: list[MapElement], dst: list[MapElement], cls: str, area: shapely.Geometry) -> dict[str, Any]:
    ds = [e for e in dst if e.cls == cls]
    lines = [shapely.LineString(e.xy) for e in ds]
    n_el = present = restriped = 0
    samples = shifted = absent = 0
    for e in src:
        if e.cls != cls:
            continue
        pts = _samples(e, area)
        if not pts:
            continue
        n_el += 1
        if not lines:
            absent += len(pts)
            continue
        dist = np.array([[ln.distance(p) for ln in lines] for p in pts])
        near = dist.argmin(axis=1)
        d = dist.min(axis=1)
        hit = d <= TOL_M
        samples += len(pts)
        shifted += int(((d > TOL_M) & (d <= SHIFT_M)).sum())
        absent += int((d > SHIFT_M).sum())
        if hit.mean() >= 0.5:
            present += 1
            if cls == DIVIDER:
                marks = [ds[j].attributes.get("mark_type") for j in near[hit]]
                changed = np.mean([m != e.attributes.get("mark_type") for m in marks])
                restriped += int(changed >= 0.5)
    out: dict[str, Any] = {
        "elements": n_el,
        "missing": n_el - present,
        "missing_fraction": round((n_el - present) / n_el, 3) if n_el else None,
        "sampled_m": samples,
        "shifted_m": shifted,
        "absent_m": absent,
    }
    if cls == DIVIDER:
        out["restriped"] = restriped
        out["restriped_fraction"] = round(restriped / present, 3) if present else None
    return out


def calibration(a: MapWorld, b: MapWorld) -> dict[str, Any]:
    """The report of two versions of one place; ``pooled`` reads both directions together (which version is
    older is unknown, so an element in one version only is missing one way and a ghost the other)."""
    b_el = elements_from_records(a.origin, b.to_records())

    def lanes(els: list[MapElement]) -> shapely.Geometry:
        return shapely.union_all([shapely.LineString(e.xy).buffer(5.0) for e in els if e.cls == CENTERLINE])

    area = lanes(a.elements).intersection(lanes(b_el)).buffer(-3.0)
    report: dict[str, Any] = {"pair": [a.meta.name, b.meta.name], "shared_area_m2": round(area.area)}
    pooled: dict[str, Any] = {}
    for cls in (PED_CROSSING, DIVIDER, BOUNDARY):
        ab, ba = compare(a.elements, b_el, cls, area), compare(b_el, a.elements, cls, area)
        report[cls] = {"a_in_b": ab, "b_in_a": ba}
        n, miss = ab["elements"] + ba["elements"], ab["missing"] + ba["missing"]
        pooled[f"missing_{cls}"] = [miss, n, round(miss / n, 3) if n else None]
        if cls == DIVIDER:
            present = n - miss
            restriped = ab["restriped"] + ba["restriped"]
            pooled["restripe"] = [restriped, present, round(restriped / present, 3) if present else None]
            shifted = ab["shifted_m"] + ba["shifted_m"]
            pooled["divider_metres_off_by_5cm_to_1.75m"] = [shifted, ab["sampled_m"] + ba["sampled_m"]]
    report["pooled"] = pooled
    return report


def main() -> int:
    root = data_dir() / "av2"
    names = sys.argv[1:3] or ["3bffdcff-c3a7-38b6-a0f2-64196d130958", "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"]
    print(json.dumps(calibration(load_world(root / names[0]), load_world(root / names[1])), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
