"""Hand-made worlds and cached real worlds for the PriorBench tests."""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np

from model.conventions import BOUNDARY, CENTERLINE, DIVIDER, LAYER_HD, PED_CROSSING
from model.data_paths import data_dir
from model.worlds.loader import load_world
from model.worlds.world import MapWorld
from tests.data_required import require_data
from tests.worlds.worlds_helpers import line, make_world, rect

Item = tuple[str, str, Any, dict[str, Any]]
ROAD_SPACING_M = 40.0
AV2_A = "av2/3bffdcff-c3a7-38b6-a0f2-64196d130958"
AV2_B = "av2/7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
LANELET2 = "lanelet2/mapping_example.osm"
OSM = "osm/finland-test.osm.pbf"


def _pieces(x0: float, x1: float, y: float, seg: float, reverse: bool = False) -> list[np.ndarray]:
    xs = np.arange(x0, x1 + 1e-9, seg)
    out = [line((a, y), (b, y)) for a, b in zip(xs[:-1], xs[1:], strict=True)]
    return [p[::-1].copy() for p in out[::-1]] if reverse else out


def town(n_roads: int = 10, length: float = 300.0, seg: float = 20.0, lanes_per_dir: int = 1) -> MapWorld:
    """Parallel straight roads along x, ``ROAD_SPACING_M`` apart: per direction ``lanes_per_dir`` lanes of
    3.5 m (centerlines in ``seg`` pieces with successor links), a centre divider and kerbs in ``seg`` pieces
    (alternating dashed / solid marks), and a 3 m crossing every 60 m."""
    items: list[Item] = []
    lane_id = 0
    for r in range(n_roads):
        y0 = r * ROAD_SPACING_M
        half = 3.5 * lanes_per_dir
        for k, p in enumerate(_pieces(0.0, length, y0, seg)):
            items.append((LAYER_HD, DIVIDER, p, {"mark_type": "DASHED_WHITE" if k % 2 else "SOLID_YELLOW"}))
        for side in (-half, half):
            items.extend((LAYER_HD, BOUNDARY, p, {}) for p in _pieces(0.0, length, y0 + side, seg))
        for x in np.arange(30.0, length - 10.0, 60.0):
            items.append((LAYER_HD, PED_CROSSING, rect(x - 1.5, y0 - half, x + 1.5, y0 + half), {}))
        for lane in range(lanes_per_dir):
            for reverse, offset in ((False, -(lane + 0.5) * 3.5), (True, (lane + 0.5) * 3.5)):
                pieces = _pieces(0.0, length, y0 + offset, seg, reverse)
                ids = list(range(lane_id, lane_id + len(pieces)))
                lane_id += len(pieces)
                for i, p in zip(ids, pieces, strict=True):
                    succ = [i + 1] if i + 1 in ids else []
                    items.append((LAYER_HD, CENTERLINE, p, {"lane_id": i, "successors": succ}))
    return make_world(items)


def loop(side: float = 200.0, seg: float = 25.0, links: bool = True) -> MapWorld:
    """One counter-clockwise lane around a square (corners cut by 10 m chords), in ``seg`` pieces; with
    ``links`` the pieces carry cyclic successor ids, else none (the geometric graph must find them)."""
    c = 10.0
    corners = [(c, 0), (side - c, 0), (side, c), (side, side - c), (side - c, side), (c, side), (0, side - c),
               (0, c), (c, 0)]  # fmt: skip
    ring = np.asarray(corners, dtype=float)
    seglen = np.linalg.norm(np.diff(ring, axis=0), axis=1)
    cum = np.r_[0.0, np.cumsum(seglen)]
    cuts = np.arange(0.0, cum[-1] + 1e-9, seg)
    cuts[-1] = cum[-1]
    pieces = []
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        inner = cum[(cum > a) & (cum < b)]
        s = np.r_[a, inner, b]
        pieces.append(np.stack([np.interp(s, cum, ring[:, 0]), np.interp(s, cum, ring[:, 1])], axis=1))
    items: list[Item] = []
    for i, p in enumerate(pieces):
        attrs: dict[str, Any] = {"lane_id": i, "successors": [(i + 1) % len(pieces)]} if links else {}
        items.append((LAYER_HD, CENTERLINE, p, attrs))
    items.append((LAYER_HD, BOUNDARY, ring * 1.02 - 2.0, {}))
    return make_world(items)


@lru_cache(maxsize=8)
def _load(rel: str) -> MapWorld:
    return load_world(data_dir() / rel, synthesize_hd=rel.startswith("osm/"))


def real_world(rel: str) -> MapWorld:
    """A real world from the data folder (cached); absent: skip, or fail under CI (tests/data_required.py)."""
    require_data(rel)
    return _load(rel)
