"""HD-EX: an existing (outdated) vendor HD map of a world, deterministic by seed (docs/priorbench.md).

- mode ``paper`` (the paper's and the official code's setting): every HD line translated by its own offset,
  N(0, ``offset_std_m``) in x and in y; the records of one line (meeting end to end, ``model.geometry.join``)
  share it, so the prior has no seams the GT does not have (PriorBench format 5);
- mode ``outdated``: ``paper`` plus map change between the old survey and today: a fraction of today's
  elements is missing from the old map (new construction), the old map has elements that no longer exist
  (removed crossings, old dividers and kerbs at slightly different places), some dividers are shifted by a
  fraction of a lane and some re-striped (dashed <-> solid in their attributes). The default fractions are
  calibrated against the two AV2 versions of one Pittsburgh block (``bench/hdex_calibration.py``).

The result is a :class:`MapWorld` (HD layer only, same origin), so a frame's HD-EX prior is
``frame_gt(hdex_world, pose)``: the very clip and resample path of the ground truth. Every element says what
happened to it in ``attributes["hdex"]`` (``kept``, ``shifted``, ``restriped``, ``ghost``), its translation in
``attributes["hdex_offset_m"]`` and its source element in ``attributes["hdex_source"]`` (-1 for ghosts).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.ops import substring

from model.conventions import BOUNDARY, DIVIDER, HD_CLASSES, LAYER_HD, PED_CROSSING
from model.geometry.join import line_chains
from model.priorbench.common import F64, car_lanes, rng_for
from model.worlds.world import MapElement, MapWorld

HDEX_MODES = ("paper", "outdated")
KEPT, SHIFTED, RESTRIPED, GHOST = "kept", "shifted", "restriped", "ghost"


@dataclass(frozen=True)
class HdExConfig:
    """Every parameter of HD-EX. Fractions are per element of the class; ghosts are drawn as a fraction of
    today's element count of their class."""

    mode: str = "paper"  # "paper" | "outdated"
    seed: int = 0
    offset_std_m: float = 1.0  # per-line translation (records of one line share it), x and y each: N(0, 1 m)
    # outdated. Which AV2 version is older is unknown, so an element found in one version only counts both as
    # missing and as a ghost: pooled over both directions, crossings 1/11, dividers 1/34, kerbs 0/12.
    missing_crossing: float = 0.09  # today's elements missing from the old map (new construction)
    missing_divider: float = 0.03
    missing_boundary: float = 0.02  # not seen in the AV2 pair; a small floor for kerb works
    ghost_crossing: float = 0.09  # old-map elements that no longer exist
    ghost_divider: float = 0.03
    ghost_boundary: float = 0.02  # not seen in the AV2 pair
    restripe_fraction: float = 0.15  # dividers with dashed <-> solid swapped (AV2 pair: 5/33)
    shift_fraction: float = 0.03  # dividers moved sideways (not seen in the AV2 pair: geometry equal to 5 cm)
    shift_lanes: tuple[float, float] = (0.25, 0.5)  # shift = U(range) x lane_width_m, either side
    lane_width_m: float = 3.5
    ghost_divider_offset_m: tuple[float, float] = (0.5, 1.5)  # an old divider beside today's
    ghost_boundary_offset_m: tuple[float, float] = (1.0, 3.0)  # an old kerb line before widening
    ghost_max_length_m: float = 40.0  # ghost lines are pieces of at most this length
    ghost_crossing_width_m: float = 3.0  # a removed crossing: a band across a lane
    ghost_crossing_length_m: float = 8.0
    ghost_crossing_clearance_m: float = 10.0  # ... at least this far from today's crossings

    def __post_init__(self) -> None:
        if self.mode not in HDEX_MODES:
            raise ValueError(f"HD-EX mode must be one of {HDEX_MODES}, not {self.mode!r}")

    def missing(self, cls: str) -> float:
        return {PED_CROSSING: self.missing_crossing, DIVIDER: self.missing_divider,
                BOUNDARY: self.missing_boundary}.get(cls, 0.0)  # fmt: skip

    def ghosts(self, cls: str) -> float:
        return {PED_CROSSING: self.ghost_crossing, DIVIDER: self.ghost_divider,
                BOUNDARY: self.ghost_boundary}.get(cls, 0.0)  # fmt: skip


def swap_dash(attrs: dict[str, Any]) -> dict[str, Any]:
    """Dashed <-> solid in AV2 ``mark_type`` or Lanelet2 ``subtype``; ``hdex_was`` keeps the old value."""
    out = dict(attrs)
    for key in ("mark_type", "subtype"):
        v = attrs.get(key)
        if isinstance(v, str) and v:
            out[key] = _swap_word(v)
            out["hdex_was"] = v
    return out


def _swap_word(v: str) -> str:
    parts = v.split("_")
    up = [p.upper() for p in parts]
    dash = next((i for i, p in enumerate(up) if p in ("DASH", "DASHED")), None)
    if dash is not None and "SOLID" in up:  # DASH_SOLID_WHITE -> SOLID_DASH_WHITE, solid_dashed -> dashed_solid
        i = up.index("SOLID")
        parts[i], parts[dash] = parts[dash], parts[i]
        return "_".join(parts)
    table = {"SOLID": "DASH" if up[0] == "DOUBLE" else "DASHED", "DASHED": "SOLID", "DASH": "SOLID"}
    new = "_".join(table.get(p, p) for p in up)
    return new.lower() if v.islower() else new


def _offset_line(xy: F64, d: float) -> F64:
    """``xy`` moved sideways by ``d`` (left positive); the longest part where the offset splits it."""
    off = shapely.offset_curve(shapely.LineString(xy), d, join_style="round")
    parts = [p for p in shapely.get_parts(off) if not p.is_empty]
    if not parts:
        return xy + 0.0
    return np.asarray(max(parts, key=lambda p: p.length).coords, dtype=np.float64)


def _piece(xy: F64, rng: np.random.Generator, max_len: float) -> F64:
    line = shapely.LineString(xy)
    if line.length <= max_len:
        return xy
    start = float(rng.uniform(0.0, line.length - max_len))
    return np.asarray(substring(line, start, start + max_len).coords, dtype=np.float64)


def _ghost_lines(
    source: list[tuple[int, MapElement]], n: int, rng: np.random.Generator, cfg: HdExConfig, offset: tuple[float, float]
) -> list[tuple[int, F64]]:
    """Old lines beside today's: pieces of length-weighted random elements, moved sideways."""
    if not source or n == 0:
        return []
    lengths = np.array([max(e.length_m, 1e-6) for _, e in source])
    out = []
    for k in rng.choice(len(source), size=n, p=lengths / lengths.sum()):
        idx, e = source[k]
        d = float(rng.uniform(*offset)) * (1.0 if rng.random() < 0.5 else -1.0)
        out.append((idx, _offset_line(_piece(e.xy, rng, cfg.ghost_max_length_m), d)))
    return out


def _ghost_crossings(world: MapWorld, n: int, rng: np.random.Generator, cfg: HdExConfig) -> list[F64]:
    """Removed crossings: bands across random lane positions, away from today's crossings."""
    lanes = [e.xy for e in car_lanes(world)]
    if not lanes or n == 0:
        return []
    today = [shapely.Polygon(e.xy) for e in world.of(LAYER_HD, PED_CROSSING)]
    today_u = shapely.union_all(today) if today else None
    seg_a = np.concatenate([xy[:-1] for xy in lanes])
    seg_b = np.concatenate([xy[1:] for xy in lanes])
    seg_len = np.linalg.norm(seg_b - seg_a, axis=1)
    p = seg_len / seg_len.sum()
    out: list[F64] = []
    for _ in range(20 * n):
        if len(out) == n:
            break
        i = int(rng.choice(len(seg_len), p=p))
        c = seg_a[i] + (seg_b[i] - seg_a[i]) * rng.random()
        if today_u is not None and today_u.distance(shapely.Point(c)) < cfg.ghost_crossing_clearance_m:
            continue
        t = (seg_b[i] - seg_a[i]) / seg_len[i]
        nrm = np.array([-t[1], t[0]])
        hw, hl = cfg.ghost_crossing_width_m / 2.0, cfg.ghost_crossing_length_m / 2.0
        corners = [c - t * hw - nrm * hl, c + t * hw - nrm * hl, c + t * hw + nrm * hl, c - t * hw + nrm * hl]
        out.append(np.asarray(corners + corners[:1]))
    return out


def hdex_world(world: MapWorld, config: HdExConfig | None = None) -> MapWorld:
    """The outdated vendor map of ``world`` (HD layer only; lane centerlines get the offsets, not changes)."""
    cfg = config or HdExConfig()
    name = world.meta.name
    change = rng_for(cfg.seed, "hdex", cfg.mode, name, "change")
    ghost_rng = rng_for(cfg.seed, "hdex", cfg.mode, name, "ghost")
    items: list[tuple[int, str, F64, dict[str, Any]]] = []  # (source index, cls, xy, attributes)
    n_today: Counter[str] = Counter()
    lead = _chain_leads(world)
    draws: dict[int, NDArray[np.float64]] = {}
    for i, e in enumerate(world.elements):
        if e.layer != LAYER_HD:
            continue
        attrs = dict(e.attributes)
        xy, state = e.xy, KEPT
        if cfg.mode == "outdated" and e.cls in HD_CLASSES:
            n_today[e.cls] += 1
            # One draw of each kind per element, always made, so the fractions do not interact by order.
            draws[i] = change.random(5)
            u_missing, u_restripe = draws[i][:2]
            _, _, u_shift, u_side, u_size = draws[lead.get(i, i)]  # a line's records move together
            if u_missing < cfg.missing(e.cls):
                continue
            if e.cls == DIVIDER and u_shift < cfg.shift_fraction:
                lo, hi = cfg.shift_lanes
                d = (lo + (hi - lo) * u_size) * cfg.lane_width_m * (1.0 if u_side < 0.5 else -1.0)
                xy, state = _offset_line(e.xy, d), SHIFTED
                attrs["hdex_shift_m"] = round(float(d), 3)  # a plain float: stores serialize attributes as JSON
            elif e.cls == DIVIDER and u_restripe < cfg.restripe_fraction:
                attrs, state = swap_dash(attrs), RESTRIPED
        attrs["hdex"] = state
        items.append((i, e.cls, xy, attrs))
    if cfg.mode == "outdated":
        for cls, side in ((DIVIDER, cfg.ghost_divider_offset_m), (BOUNDARY, cfg.ghost_boundary_offset_m)):
            n = int(ghost_rng.binomial(n_today[cls], cfg.ghosts(cls))) if n_today[cls] else 0
            pool = [(i, e) for i, e in enumerate(world.elements) if e.layer == LAYER_HD and e.cls == cls]
            for _, xy in _ghost_lines(pool, n, ghost_rng, cfg, side):
                attrs = {"hdex": GHOST} if cls == BOUNDARY else {"hdex": GHOST, "mark_type": "SOLID_WHITE"}
                items.append((-1, cls, xy, attrs))
        n = int(ghost_rng.binomial(n_today[PED_CROSSING], cfg.ghost_crossing)) if n_today[PED_CROSSING] else 0
        items.extend((-1, PED_CROSSING, ring, {"hdex": GHOST}) for ring in _ghost_crossings(world, n, ghost_rng, cfg))
    # The paper's offset, one per line of the old map (ghosts and shifted ones included), drawn last: the records
    # of one line (``_chain_leads``) take the draw of its first record, so no seam opens between them.
    shifts = rng_for(cfg.seed, "hdex", cfg.mode, name, "offset").normal(0.0, cfg.offset_std_m, (len(items), 2))
    first_row: dict[int, int] = {}
    out = []
    for k, (src, cls, xy, attrs) in enumerate(items):
        off = shifts[first_row.setdefault(lead.get(src, src), k)] if src >= 0 else shifts[k]
        attrs = {**attrs, "hdex_source": src, "hdex_offset_m": [round(float(off[0]), 4), round(float(off[1]), 4)]}
        out.append((LAYER_HD, cls, xy + off, attrs))
    meta = replace(world.meta, version=f"{world.meta.version}+hdex-{cfg.mode}-s{cfg.seed}")
    return MapWorld.from_xy(meta, world.origin, out)


def _chain_leads(world: MapWorld) -> dict[int, int]:
    """For every HD line record that continues another one end to end (``model.geometry.join.line_chains``, per
    class), the index of the first record of its line; records on their own are left out."""
    out: dict[int, int] = {}
    for cls in {e.cls for e in world.elements if e.layer == LAYER_HD and e.cls != PED_CROSSING}:
        idx = [i for i, e in enumerate(world.elements) if e.layer == LAYER_HD and e.cls == cls and len(e.xy) >= 2]
        chain = line_chains([world.elements[i].xy for i in idx])
        first: dict[int, int] = {}
        for i, c in zip(idx, chain.tolist(), strict=True):
            first.setdefault(c, i)
        sizes = Counter(chain.tolist())
        out.update({i: first[c] for i, c in zip(idx, chain.tolist(), strict=True) if sizes[c] > 1})
    return out


def hdex_summary(world: MapWorld, hdex: MapWorld) -> dict[str, dict[str, int]]:
    """Per HD class: today's count, how many are missing, and the old map's kept/shifted/restriped/ghosts."""
    out: dict[str, dict[str, int]] = {}
    present = {int(e.attributes["hdex_source"]) for e in hdex.elements}
    for cls in HD_CLASSES:
        today = [i for i, e in enumerate(world.elements) if e.layer == LAYER_HD and e.cls == cls]
        states = Counter(str(e.attributes["hdex"]) for e in hdex.of(LAYER_HD, cls))
        row = {"today": len(today), "missing": sum(1 for i in today if i not in present)}
        row.update({s: states.get(s, 0) for s in (KEPT, SHIFTED, RESTRIPED, GHOST)})
        out[cls] = row
    return out


def element_offsets(hdex: MapWorld) -> F64:
    """(K, 2) translations of the old map's elements (for statistics; the paper mode's only error)."""
    off = [e.attributes["hdex_offset_m"] for e in hdex.elements]
    return np.asarray(off, dtype=np.float64).reshape(-1, 2)


def offset_of(hdex: MapWorld, world: MapWorld) -> F64:
    """(K, 2) measured mean displacement of every kept (unchanged) element from its source: a geometric check
    of the recorded offsets."""
    rows = []
    for e in hdex.elements:
        if e.attributes["hdex"] in (KEPT, RESTRIPED):
            src = world.elements[int(e.attributes["hdex_source"])]
            rows.append((e.xy - src.xy).mean(axis=0))
    return np.asarray(rows, dtype=np.float64).reshape(-1, 2)


def prior_map(hdex: MapWorld) -> MapWorld:
    """An HD-EX map as a prior layer, what the store imports and PriorBench's frames are cut from: the three map
    classes (no lane centerlines), and overlapping crossings merged into their union, MapTR's crossing rule
    (GT applies it after clipping; (A | B) & W = (A & W) | (B & W), so merging first gives the same parts).
    A merged crossing takes the place and attributes of its first member."""
    keep = [e for e in hdex.elements if e.layer == LAYER_HD and e.cls in HD_CLASSES]
    cross = [i for i, e in enumerate(keep) if e.cls == PED_CROSSING]
    polys = shapely.make_valid(np.array([shapely.Polygon(keep[i].xy) for i in cross], dtype=object))
    parts = [p for p in shapely.get_parts(shapely.union_all(polys)) if isinstance(p, shapely.Polygon) and p.area > 0]
    placed: dict[int, list[tuple[shapely.Polygon, int]]] = {}  # first member's index -> (union part, members)
    if parts:
        tree = shapely.STRtree(polys)
        for part in parts:
            hits = sorted(cross[int(h)] for h in tree.query(part, predicate="intersects"))
            if hits:
                placed.setdefault(hits[0], []).append((part, len(hits)))
    items: list[tuple[str, str, F64, dict[str, Any]]] = []
    for i, e in enumerate(keep):
        if e.cls != PED_CROSSING:
            items.append((e.layer, e.cls, e.xy, e.attributes))
            continue
        for part, n in placed.get(i, []):
            ring = np.asarray(shapely.orient_polygons(part).exterior.coords, dtype=np.float64)
            items.append((e.layer, e.cls, ring, {**e.attributes, "merged_crossings": n} if n > 1 else e.attributes))
    return MapWorld.from_xy(hdex.meta, hdex.origin, items)
