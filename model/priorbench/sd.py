"""SD prior of a world: real OpenStreetMap road centerlines, or road lines derived from the HD lanes.

Worlds read from OpenStreetMap have their real SD layer (``world.sd``): it is used as mapped. HD-only worlds
(AV2, Lanelet2) get road-level centerlines *derived* from their lanes, marked ``derived`` on every element and in
the version (docs/priorbench.md, "SD"):

1. car lanes, without the turning connectors of intersections, are sampled every ``sample_spacing_m``;
2. at each sample the cross-section is the chain of parallel lanes (either direction) reached from it with gaps
   of at most ``lane_gap_max_m``; the road centre is the middle of that chain (a divided road with a wider
   median stays two roads, as OpenStreetMap maps it);
3. the road-centre samples of all lanes of a road coincide: one is kept per ``dedup_m``, runs become lines,
   their ends are snapped together within ``snap_m`` and merged, simplified (Douglas-Peucker,
   ``simplify_m``) and short pieces dropped;
4. a seeded smooth displacement field (random Fourier features, correlation length about
   ``offset_wavelength_m``) moves every line sideways by ``offset_rms_m`` RMS: connected roads stay connected;
5. minor roads (at most ``minor_max_lanes`` lanes in their cross-section) are dropped with probability
   ``drop_minor_fraction``, seeded.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import shapely
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from model.conventions import CENTERLINE, LAYER_SD
from model.geometry.resample import resample_polyline
from model.priorbench.common import F64, car_lanes, rng_for
from model.worlds.world import NO_HD, MapElement, MapWorld

REAL = "real OpenStreetMap"
DERIVED = "derived from HD lanes"


@dataclass(frozen=True)
class SdConfig:
    """Every parameter of the SD prior (the derivation runs only for worlds without an SD layer)."""

    seed: int = 0
    sample_spacing_m: float = 1.0  # lane sampling step
    parallel_max_deg: float = 20.0  # lanes within this angle (either direction) are parallel
    lane_gap_max_m: float = 4.5  # neighbouring parallel lanes closer than this belong to one road
    search_m: float = 15.0  # how far sideways a cross-section looks
    bridge_max_m: float = 40.0  # road ends facing each other across a junction this close are joined
    bridge_max_deg: float = 20.0  # ... when both ends and the gap are within this angle of one direction
    centre_smooth: int = 7  # samples: running median of the road-centre offset along a lane
    dedup_m: float = 3.0  # a road-centre sample this close to a kept one (and parallel) is the same road
    snap_m: float = 3.0  # line ends this close are joined
    simplify_m: float = 0.5  # Douglas-Peucker tolerance (OpenStreetMap ways are sparse)
    min_length_m: float = 5.0  # shorter road pieces are dropped
    min_run: int = 4  # samples: shorter new (or covered) stretches of a lane are noise of the dedup
    offset_rms_m: float = 2.0  # smooth lateral offset, RMS per axis (= RMS of the sideways component)
    offset_wavelength_m: float = 150.0  # typical wavelength of the offset field
    offset_components: int = 8  # Fourier components of the field
    minor_max_lanes: int = 1  # roads with at most this many lanes in their cross-section are minor
    drop_minor_fraction: float = 0.3  # share of minor roads missing from the SD map
    real_offset_rms_m: float = 0.0  # optional offset of real OpenStreetMap lines (0: as mapped)


@dataclass
class SdPrior:
    """An SD-only world (``prior_worlds.frame_prior(prior_worlds.prior_layer(prior.world, LAYER_SD), pose, window)`` gives a frame's SD prior) and where it came from."""

    world: MapWorld
    provenance: str  # REAL or DERIVED
    config: SdConfig

    @property
    def derived(self) -> bool:
        return self.provenance == DERIVED


Field = Callable[[F64], F64]


def displacement_field(seed: int, name: str, rms_m: float, wavelength_m: float, components: int) -> Field:
    """A smooth, seeded 2-D displacement field ``f(xy (N, 2)) -> (N, 2)`` with ``rms_m`` RMS per axis."""
    rng = rng_for(seed, "sd-offset", name)
    k = 2.0 * math.pi / (wavelength_m * rng.uniform(0.5, 2.0, components))
    ang = rng.uniform(0.0, 2.0 * math.pi, components)
    wave = np.stack([k * np.cos(ang), k * np.sin(ang)], axis=1)  # (C, 2)
    phase = rng.uniform(0.0, 2.0 * math.pi, (components, 2))
    amp = rms_m * math.sqrt(2.0 / components)  # each cosine has variance amp^2 / 2

    def field(xy: F64) -> F64:
        arg = np.asarray(xy, dtype=np.float64) @ wave.T  # (N, C)
        return amp * np.stack([np.cos(arg + phase[:, 0]).sum(1), np.cos(arg + phase[:, 1]).sum(1)], axis=1)

    return field


def _normals(xy: F64) -> tuple[F64, F64]:
    d = np.gradient(xy, axis=0)
    t = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    return t, np.stack([-t[:, 1], t[:, 0]], axis=1)


def _lateral(lines: list[F64], field) -> list[F64]:  # type: ignore[no-untyped-def]
    """Each line moved by the sideways component of the field (the along-road part changes nothing)."""
    out = []
    for xy in lines:
        _, n = _normals(xy)
        out.append(xy + n * (field(xy) * n).sum(axis=1, keepdims=True))
    return out


def road_lanes(world: MapWorld, cfg: SdConfig) -> list[MapElement]:
    """Car lanes outside intersections (AV2 ``is_intersection``; without that flag, a lane whose interior
    crosses another lane is in an intersection): connectors would smear the road line over the junction."""
    lanes = car_lanes(world)
    geoms = np.array([shapely.LineString(e.xy) for e in lanes], dtype=object)
    tree = shapely.STRtree(geoms)
    keep = []
    for i, e in enumerate(lanes):
        flag = e.attributes.get("is_intersection")
        if flag is None:
            flag = bool(len(tree.query(geoms[i], predicate="crosses")))
        if not flag:
            keep.append(e)
    return keep


def _bridge(lines: list[F64], cfg: SdConfig) -> list[F64]:
    """Join road ends that face each other across a junction (at most ``bridge_max_m`` apart, both ends and the
    gap within ``bridge_max_deg`` of one direction): OpenStreetMap ways run through junctions."""
    if len(lines) < 2:
        return lines
    ends, dirs, own = [], [], []
    for k, ln in enumerate(lines):
        for pt, prev in ((ln[0], ln[min(3, len(ln) - 1)]), (ln[-1], ln[max(len(ln) - 4, 0)])):
            d = pt - prev
            ends.append(pt)
            dirs.append(d / max(float(np.linalg.norm(d)), 1e-9))  # pointing out of the line
            own.append(k)
    e, u = np.asarray(ends), np.asarray(dirs)
    cos_max = math.cos(math.radians(cfg.bridge_max_deg))
    cands = []
    for a, b in cKDTree(e).query_pairs(cfg.bridge_max_m):
        gap = e[b] - e[a]
        dist = float(np.linalg.norm(gap))
        if own[a] == own[b] or dist < 1e-6:
            continue
        g = gap / dist
        if u[a] @ g >= cos_max and -(u[b] @ g) >= cos_max:
            cands.append((dist, a, b))
    used: set[int] = set()
    out = list(lines)
    for _, a, b in sorted(cands):
        if a in used or b in used:
            continue
        used.update((a, b))
        out.append(np.stack([e[a], e[b]]))
    return out


def _cross_sections(pts: F64, tan: F64, owner: NDArray[np.intp], cfg: SdConfig) -> tuple[F64, NDArray[np.intp]]:
    """Road-centre offset (along the sample's left normal) and lane count at every sample."""
    nrm = np.stack([-tan[:, 1], tan[:, 0]], axis=1)
    pairs = cKDTree(pts).query_pairs(cfg.search_m, output_type="ndarray")
    i = np.concatenate([pairs[:, 0], pairs[:, 1], np.arange(len(pts))])
    j = np.concatenate([pairs[:, 1], pairs[:, 0], np.arange(len(pts))])
    d = pts[j] - pts[i]
    along = (d * tan[i]).sum(1)
    lat = (d * nrm[i]).sum(1)
    par = np.abs((tan[i] * tan[j]).sum(1)) >= math.cos(math.radians(cfg.parallel_max_deg))
    ok = par & (np.abs(along) <= cfg.sample_spacing_m)
    i, j, lat = i[ok], j[ok], lat[ok]
    lo = np.zeros(len(pts))
    hi = np.zeros(len(pts))
    for side, bound in ((1.0, hi), (-1.0, lo)):
        # Walk outwards from the sample on one side: sorted distances, stop at the first gap over the limit.
        m = side * lat >= 0.0
        ii, dd = i[m], side * lat[m]
        order = np.lexsort((dd, ii))
        ii, dd = ii[order], dd[order]
        first = np.r_[True, ii[1:] != ii[:-1]]
        gap = np.diff(np.r_[0.0, dd])
        gap[first] = dd[first]
        broken = gap > cfg.lane_gap_max_m
        grp = np.cumsum(first) - 1
        run = np.cumsum(broken)
        start_run = run[np.flatnonzero(first)][grp] - broken[np.flatnonzero(first)][grp]
        inside = run == start_run
        np.maximum.at(bound, ii[inside], dd[inside])
    centre = (hi - lo) / 2.0
    # Lanes in the chain: distinct owners within [-lo, hi].
    lat_all = lat
    inside = (lat_all <= hi[i] + 1e-9) & (lat_all >= -lo[i] - 1e-9)
    key = np.unique(np.stack([i[inside], owner[j[inside]]], axis=1), axis=0)
    lanes = np.bincount(key[:, 0], minlength=len(pts))
    return centre, lanes


def _running_median(v: F64, width: int) -> F64:
    if width <= 1 or len(v) < 3:
        return v
    h = width // 2
    padded = np.pad(v, h, mode="edge")
    return np.median(np.lib.stride_tricks.sliding_window_view(padded, 2 * h + 1), axis=1)


def _runs(keep: NDArray[np.bool_], min_run: int) -> list[tuple[int, int]]:
    """(start, stop) of the True runs, after closing gaps shorter than ``min_run`` and dropping runs shorter than
    it; each run grown by one sample at both ends (to reach the road it joins)."""
    k = keep.copy()
    for value in (False, True):  # fill short gaps first, then drop short runs
        edges = np.flatnonzero(np.diff(np.r_[not value, k == value, not value]))
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            inner = a > 0 and b < len(k) if not value else True
            if b - a < min_run and inner:
                k[a:b] = not value
    idx = np.flatnonzero(np.diff(np.r_[0, k.astype(np.int8), 0]))
    return [(max(a - 1, 0), min(b + 1, len(k))) for a, b in zip(idx[::2], idx[1::2], strict=True)]


def _snap_and_merge(lines: list[F64], cfg: SdConfig) -> list[F64]:
    """Line ends within ``snap_m`` of an earlier end move onto it (no chaining), then lines are merged."""
    ends = np.array([[ln[0], ln[-1]] for ln in lines]).reshape(-1, 2)
    anchor = np.arange(len(ends))
    tree = cKDTree(ends)
    for k in range(len(ends)):
        if anchor[k] != k:
            continue
        for m in tree.query_ball_point(ends[k], cfg.snap_m):
            if m > k and anchor[m] == m:
                anchor[m] = k
    snapped = []
    for k, ln in enumerate(lines):
        ln = ln.copy()
        ln[0], ln[-1] = ends[anchor[2 * k]], ends[anchor[2 * k + 1]]
        if shapely.LineString(ln).length > 0:
            snapped.append(shapely.LineString(ln))
    merged = shapely.line_merge(shapely.MultiLineString(snapped))
    out = []
    for g in shapely.get_parts(shapely.simplify(merged, cfg.simplify_m)):
        if g.length >= cfg.min_length_m:
            out.append(np.asarray(g.coords, dtype=np.float64))
    return out


def derive_road_lines(world: MapWorld, cfg: SdConfig) -> tuple[list[F64], list[int]]:
    """Road centre lines of the lanes (steps 1-3 of the module docstring, no offset) and their lane counts."""
    lanes = road_lanes(world, cfg)
    lanes.sort(key=lambda e: -e.length_m)  # long lanes first: they give the longest road runs
    samples = []
    for e in lanes:
        n = max(int(math.ceil(e.length_m / cfg.sample_spacing_m)) + 1, 2)
        samples.append(resample_polyline(e.xy, n))
    if not samples:
        return [], []
    pts = np.concatenate(samples)
    owner = np.repeat(np.arange(len(samples)), [len(s) for s in samples])
    tan = np.concatenate([_normals(s)[0] for s in samples])
    centre, nlanes = _cross_sections(pts, tan, owner, cfg)
    centre = np.concatenate([_running_median(centre[owner == k], cfg.centre_smooth) for k in range(len(samples))])
    road = pts + np.stack([-tan[:, 1], tan[:, 0]], axis=1) * centre[:, None]
    # Greedy dedup in lane order: a sample is new unless a kept, parallel sample lies within dedup_m.
    keep = np.zeros(len(road), dtype=bool)
    cos_par = math.cos(math.radians(cfg.parallel_max_deg))
    for k, nbrs in enumerate(cKDTree(road).query_ball_point(road, cfg.dedup_m)):
        nb = np.asarray(nbrs, dtype=np.intp)
        nb = nb[keep[nb] & (owner[nb] != owner[k])]  # a lane never covers itself
        keep[k] = not len(nb) or not bool((np.abs(tan[nb] @ tan[k]) >= cos_par).any())
    pieces: list[F64] = []
    starts = np.r_[0, np.cumsum([len(s) for s in samples])]
    for a0, b0 in zip(starts[:-1], starts[1:], strict=True):
        for a, b in _runs(keep[a0:b0], cfg.min_run):
            if b - a >= 2:
                pieces.append(road[a0 + a : a0 + b])
    lines = _snap_and_merge(_bridge(_snap_and_merge(pieces, cfg), cfg), cfg) if pieces else []
    counts = []
    tree = cKDTree(road[keep])
    lane_kept = nlanes[keep]
    for ln in lines:
        _, nearest = tree.query(ln)
        counts.append(int(np.median(lane_kept[nearest])))
    return lines, counts


def sd_prior(world: MapWorld, config: SdConfig | None = None) -> SdPrior:
    """The SD prior of ``world``: its real OpenStreetMap layer, else road lines derived from its lanes."""
    cfg = config or SdConfig()
    name = world.meta.name
    if world.sd:
        els = world.sd
        if cfg.real_offset_rms_m > 0:
            f = displacement_field(cfg.seed, name, cfg.real_offset_rms_m, cfg.offset_wavelength_m,
                                   cfg.offset_components)  # fmt: skip
            moved = _lateral([e.xy for e in els], f)
            meta = replace(world.meta, version=f"{world.meta.version}+sdoffset-s{cfg.seed}")
            items = [
                (LAYER_SD, CENTERLINE, xy, {**e.attributes, "offset": True}) for e, xy in zip(els, moved, strict=True)
            ]
            return SdPrior(MapWorld.from_xy(meta, world.origin, items), REAL, cfg)
        return SdPrior(MapWorld(world.meta, world.origin, list(els)), REAL, cfg)
    lines, counts = derive_road_lines(world, cfg)
    f = displacement_field(cfg.seed, name, cfg.offset_rms_m, cfg.offset_wavelength_m, cfg.offset_components)
    drop = rng_for(cfg.seed, "sd-drop", name).random(len(lines))
    items = []
    for xy, n, u in zip(_lateral(lines, f), counts, drop, strict=True):
        if n <= cfg.minor_max_lanes and u < cfg.drop_minor_fraction:
            continue
        items.append((LAYER_SD, CENTERLINE, xy, {"derived": True, "highway": "derived", "lanes": n}))
    meta = replace(world.meta, version=f"{world.meta.version}+sdderived1-s{cfg.seed}", hd_provenance=NO_HD)
    return SdPrior(MapWorld.from_xy(meta, world.origin, items), DERIVED, cfg)
