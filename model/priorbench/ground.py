"""What the ground looks like to the LiDAR around one pose: paint, crossings, and which side of a curb is raised.

Per world (once, cached): the divider and boundary segments flattened in index-chunk order with their paint
style, and on which side of every boundary the road lies. Per frame: a fine boolean paint raster (dividers
drawn as bands of the paint width, dashes and double lines included), the crossings as polygons, and a
coarse raster holding, for every cell, the boundary segment nearest to it (Euclidean distance transform).
The raised test of a point is then exact against that segment: on its non-drivable side, within
``sidewalk_max_m``.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import NDArray
from scipy import ndimage

from model.conventions import BOUNDARY, CENTERLINE, DIVIDER, LAYER_HD, PED_CROSSING
from model.priorbench.lidar_config import LidarConfig
from model.worlds.world import MapWorld

F64 = NDArray[np.float64]
WorldPose = tuple[float, float, float]  # a pose in the world frame: x, y (metres), yaw (ENU radians)

# Loaders whose boundaries are contours oriented with the drivable area on the right (docs/worlds.md).
CONTOUR_SOURCES = frozenset({"av2", "osm", "nuscenes"})
_SIDE_PROBE_M = 0.5  # line sources: compare centerline distances this far to either side of a boundary
_SIDE_REACH_M = 20.0  # no centerline this close on either side: keep the contour convention
_PROBE_STEP_M = 2.0
_MEDIAN_RATIO = 0.6  # |d_left - d_right| below this share of the probe spacing: lanes on both sides
_ROAD_SUBTYPES = frozenset({"road", "highway", "play_street", "bus_lane", "emergency_lane", ""})


@dataclass
class _Segments:
    a: F64  # (S, 2) world metres
    b: F64
    s0: F64  # arc length of ``a`` from the element's start (dash phase)
    dashed: NDArray[np.bool_]
    double: NDArray[np.bool_]
    drivable_left: NDArray[np.bool_]  # boundaries: the road lies left of a -> b
    owner: NDArray[np.int64]  # world element of each segment
    curb: NDArray[np.bool_]  # boundaries: a kerb with one raised side (False: median kerb, left out)
    chunk_start: NDArray[np.int64]  # per world chunk (all classes): first segment, -1 for other classes
    chunk_stop: NDArray[np.int64]

    def of_chunks(self, chunks: NDArray[np.int64]) -> NDArray[np.int64]:
        start, stop = self.chunk_start[chunks], self.chunk_stop[chunks]
        ok = start >= 0
        start, stop = start[ok], stop[ok]
        n = stop - start
        if not n.sum():
            return np.zeros(0, dtype=np.int64)
        return np.repeat(start - np.cumsum(n) + n, n) + np.arange(n.sum())


def _paint_style(attrs: dict[str, object]) -> tuple[bool, bool]:
    """(dashed, double) from AV2 ``mark_type``, Lanelet2 ``subtype`` or the synthesizer's ``kind``."""
    mark = str(attrs.get("mark_type", "")).upper()
    sub = str(attrs.get("subtype", "")).lower()
    if mark:
        return ("DASH" in mark and "SOLID" not in mark), ("DOUBLE" in mark or ("DASH" in mark and "SOLID" in mark))
    if sub:
        return sub == "dashed", sub in ("solid_solid", "solid_dashed", "dashed_solid", "dashed_dashed")
    return attrs.get("kind") == "lane", False  # synthesized: lane lines dashed, centre lines solid


def _segments(world: MapWorld, cls: str) -> _Segments:
    key = f"{LAYER_HD}/{cls}"
    n_chunks = len(world.chunk_xy)
    start = np.full(n_chunks, -1, dtype=np.int64)
    stop = np.full(n_chunks, -1, dtype=np.int64)
    a_parts: list[F64] = []
    s_parts: list[F64] = []
    style: list[tuple[bool, bool, int]] = []
    owners: list[tuple[int, int]] = []
    run: dict[int, float] = {}
    count = 0
    for c in np.flatnonzero(world.chunk_key == key):
        xy = world.chunk_xy[c]
        owner = int(world.chunk_owner[c])
        if world.elements[owner].attributes.get("level", 0) != 0:
            continue  # synthesized bridges and tunnels: the sensor sees the ground level only
        seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        s = run.get(owner, 0.0)
        a_parts.append(np.stack([xy[:-1], xy[1:]], axis=1))
        s_parts.append(s + np.concatenate([[0.0], np.cumsum(seg)[:-1]]))
        run[owner] = s + float(seg.sum())
        dashed, double = _paint_style(world.elements[owner].attributes)
        style.append((dashed, double, len(seg)))
        owners.append((owner, len(seg)))
        start[c], stop[c] = count, count + len(seg)
        count += len(seg)
    ab = np.concatenate(a_parts) if a_parts else np.zeros((0, 2, 2))
    reps = [n for _, _, n in style]
    return _Segments(
        a=ab[:, 0].copy(),
        b=ab[:, 1].copy(),
        s0=np.concatenate(s_parts) if s_parts else np.zeros(0),
        dashed=np.repeat([d for d, _, _ in style], reps).astype(bool),
        double=np.repeat([d for _, d, _ in style], reps).astype(bool),
        drivable_left=np.zeros(count, dtype=bool),
        owner=np.repeat([o for o, _ in owners], [n for _, n in owners]).astype(np.int64),
        curb=np.ones(count, dtype=bool),
        chunk_start=start,
        chunk_stop=stop,
    )


def is_road_lane(attrs: dict[str, object]) -> bool:
    """A lane centerline that cars drive on (not Lanelet2 walkways, crosswalks, rails or AV2 bike lanes)."""
    sub = str(attrs.get("subtype", "road"))
    return sub in _ROAD_SUBTYPES and str(attrs.get("lane_type", "VEHICLE")) != "BIKE"


def _road_lanes(world: MapWorld) -> list[F64]:
    return [e.xy for e in world.of(LAYER_HD, CENTERLINE) if len(e.xy) >= 2 and is_road_lane(e.attributes)]


def _road_side(world: MapWorld, seg: _Segments) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """(drivable_left, is_curb) per boundary segment.

    Contour sources: road on the right, every contour a curb. Line sources (Lanelet2 kerbs, hand-made
    worlds): probes every ``_PROBE_STEP_M`` along the line, ``_SIDE_PROBE_M`` to either side; a probe pair
    votes for the side nearer to a road lane. If the same lane is nearest to both probes, the two distances
    differ by about twice the offset; much less means lanes on both sides (a median kerb), which raises
    neither side and is left out. One decision per element; no lane near: the contour convention.
    """
    m = len(seg.a)
    left_out, curb = np.zeros(m, dtype=bool), np.ones(m, dtype=bool)
    lanes = _road_lanes(world)
    if world.meta.source in CONTOUR_SOURCES or not lanes or not m:
        return left_out, curb
    tree = shapely.STRtree([shapely.LineString(xy) for xy in lanes])
    d = seg.b - seg.a
    length = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
    nrm = np.stack([-d[:, 1], d[:, 0]], axis=1) / length[:, None]
    k = np.ceil(length / _PROBE_STEP_M).astype(np.int64)
    owner = np.repeat(np.arange(m), k)
    t = (np.arange(k.sum()) - np.repeat(np.cumsum(k) - k, k) + 0.5) / np.repeat(k, k)
    mid = seg.a[owner] + t[:, None] * d[owner]
    off = _SIDE_PROBE_M * nrm[owner]
    probes = shapely.points(np.concatenate([mid + off, mid - off]))
    idx, dist = tree.query_nearest(probes, max_distance=_SIDE_REACH_M, return_distance=True, all_matches=False)
    best = np.full(len(probes), np.inf)
    best[idx[0]] = dist
    left, right = best[: len(mid)], best[len(mid) :]
    seen = np.isfinite(left) | np.isfinite(right)
    with np.errstate(invalid="ignore"):  # inf - inf where neither side has a lane near
        diff = np.where(seen, right - left, 0.0)
    both = seen & (np.abs(diff) < _MEDIAN_RATIO * 2 * _SIDE_PROBE_M)
    elem = seg.owner[owner]
    n_el = int(seg.owner.max()) + 1
    votes = np.bincount(elem, weights=np.where(both, 0.0, np.sign(diff)), minlength=n_el)
    n_both = np.bincount(elem, weights=both, minlength=n_el)
    n_seen = np.bincount(elem, weights=seen, minlength=n_el)
    median = n_both > 0.5 * np.maximum(n_seen, 1)
    return votes[seg.owner] > 0, ~median[seg.owner]


@dataclass
class _Vertices:
    """Per boundary segment: the pseudo-normals (mean of the adjacent segments' left normals) at its start and
    end vertex, and whether that vertex ends the line. A point nearest to a vertex takes its side from the
    vertex pseudo-normal, which is what makes the side test right around corners."""

    start_normal: F64
    end_normal: F64
    start_open: NDArray[np.bool_]
    end_open: NDArray[np.bool_]


def _vertices(seg: _Segments) -> _Vertices:
    d = seg.b - seg.a
    n = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)[:, None]
    m = len(seg.a)
    i = np.arange(m)
    prev, nxt = i - 1, i + 1
    first = np.ones(m, dtype=bool)
    first[1:] = seg.owner[1:] != seg.owner[:-1]
    last = np.ones(m, dtype=bool)
    last[:-1] = first[1:]
    f_idx, l_idx = np.flatnonzero(first), np.flatnonzero(last)
    ring = np.all(np.abs(seg.a[f_idx] - seg.b[l_idx]) < 1e-9, axis=1)  # a closed contour wraps around
    prev[f_idx] = np.where(ring, l_idx, -1)
    nxt[l_idx] = np.where(ring, f_idx, -1)

    def pseudo(other: NDArray[np.int64]) -> F64:
        v = n + np.where((other >= 0)[:, None], n[np.maximum(other, 0)], 0.0)
        return v / np.maximum(np.hypot(v[:, 0], v[:, 1]), 1e-12)[:, None]

    return _Vertices(pseudo(prev), pseudo(nxt), prev < 0, nxt < 0)


@dataclass
class WorldGround:
    dividers: _Segments
    boundaries: _Segments
    vertices: _Vertices
    crossing_chunks: NDArray[np.int64]


_CACHE: weakref.WeakKeyDictionary[MapWorld, WorldGround] = weakref.WeakKeyDictionary()


def world_ground(world: MapWorld) -> WorldGround:
    """The per-world segment tables (built on first use, kept while the world lives)."""
    got = _CACHE.get(world)
    if got is None:
        bnd = _segments(world, BOUNDARY)
        bnd.drivable_left, bnd.curb = _road_side(world, bnd)
        crossing = np.flatnonzero(world.chunk_key == f"{LAYER_HD}/{PED_CROSSING}")
        got = WorldGround(_segments(world, DIVIDER), bnd, _vertices(bnd), crossing)
        _CACHE[world] = got
    return got


def _to_ego(p: F64, frame: WorldPose) -> F64:
    x0, y0, yaw = frame
    c, s = math.cos(yaw), math.sin(yaw)
    return (p - (x0, y0)) @ np.array([[c, -s], [s, c]])


class FrameGround:
    """The ground around one pose, in its ego frame, for point look-ups."""

    def __init__(self, world: MapWorld, frame: WorldPose, cfg: LidarConfig, extra_m: float = 0.0) -> None:
        """``extra_m``: the rasters reach this much farther (sensors of earlier sweeps stood that far off)."""
        wg = world_ground(world)
        x0, y0, _ = frame
        self.half = cfg.ground_radius_m + 1.0 + extra_m
        h = self.half
        chunks = world.query_chunks((x0 - h, y0 - h, x0 + h, y0 + h))
        self.sidewalk_max = cfg.sidewalk_max_m
        self._paint(wg.dividers, wg.dividers.of_chunks(chunks), frame, cfg)
        curbs = wg.boundaries.of_chunks(chunks)
        self._curbs(wg.boundaries, wg.vertices, curbs[wg.boundaries.curb[curbs]], frame, cfg)
        near = chunks[np.isin(chunks, wg.crossing_chunks)]
        self.crossings = [shapely.Polygon(_to_ego(world.chunk_xy[c], frame)) for c in near]
        self.crossing_bounds = [poly.bounds for poly in self.crossings]
        # Curb raster cells touched by a crossing's bounding box (one cell of margin): points elsewhere skip
        # the per-crossing tests, which otherwise scan every point once per crossing.
        n, inv = self.curb_n, 1.0 / self.curb_cell
        # One cell more, at index -1: the points outside the raster (cell -1) are always tested.
        self._crossing_cells = np.zeros(n * n + 1, dtype=bool)
        self._crossing_cells[-1] = True
        cells = self._crossing_cells[:-1].reshape(n, n)
        for poly, (x_lo, y_lo, x_hi, y_hi) in zip(self.crossings, self.crossing_bounds, strict=True):
            shapely.prepare(poly)
            i0, i1 = (max(0, min(n, math.floor((v + h) * inv) + d)) for v, d in ((x_lo, -1), (x_hi, 2)))
            j0, j1 = (max(0, min(n, math.floor((v + h) * inv) + d)) for v, d in ((y_lo, -1), (y_hi, 2)))
            cells[i0:i1, j0:j1] = True
        self.crossing_cells = self._crossing_cells[:-1]

    # ------------------------------------------------------------------------------------------- paint
    def _paint(self, seg: _Segments, idx: NDArray[np.int64], frame: WorldPose, cfg: LidarConfig) -> None:
        cell = cfg.paint_raster_m
        self.paint_cell = cell
        self.paint_n = int(math.ceil(2 * self.half / cell))
        # One cell more, at index -1 (outside, cell -1): never painted, so look-ups need no range mask.
        self._paint_cells = np.zeros(self.paint_n * self.paint_n + 1, dtype=bool)
        self.paint = self._paint_cells[:-1]
        if not len(idx):
            return
        a, b = _to_ego(seg.a[idx], frame), _to_ego(seg.b[idx], frame)
        d = b - a
        length = np.hypot(d[:, 0], d[:, 1])
        # Samples one cell apart along every segment (vectorized over all segments), dashes cut out.
        n = np.maximum(np.ceil(length / cell).astype(np.int64), 1) + 1
        owner = np.repeat(np.arange(len(idx)), n)
        t = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n - 1, n)
        period = cfg.dash_length_m + cfg.dash_gap_m
        s = seg.s0[idx][owner] + t * length[owner]
        keep = ~seg.dashed[idx][owner] | (np.mod(s, period) < cfg.dash_length_m)
        owner, t = owner[keep], t[keep]
        px, py = a[owner, 0] + t * d[owner, 0], a[owner, 1] + t * d[owner, 1]
        inv = 1.0 / np.maximum(length[owner], 1e-9)
        nx, ny = -d[owner, 1] * inv, d[owner, 0] * inv  # left unit normal
        # Bands of the paint width: parallel sample rows less than a cell apart (two bands for double lines).
        w = cfg.paint_width_m / 2
        across = np.linspace(-w, w, int(math.ceil(cfg.paint_width_m / cell)) + 1)
        dbl = seg.double[idx][owner]
        sp = cfg.double_line_spacing_m / 2
        for centre, mask in ((0.0, ~dbl), (-sp, dbl), (sp, dbl)):
            if not mask.any():
                continue
            for off in centre + across:
                k = self._cells(px[mask] + off * nx[mask], py[mask] + off * ny[mask], cell, self.paint_n)
                self._paint_cells[k] = True  # outside: the extra cell, cleared below
        self._paint_cells[-1] = False

    def _cells(self, x: F64, y: F64, cell: float, n: int) -> NDArray[np.int64]:
        """Flat raster index of each point (-1 outside); rows are x, columns y, origin at (-half, -half)."""
        # In place, one temporary per axis: the look-ups run on every ray of every sweep.
        inv = 1.0 / cell
        fi, fj = np.add(x, self.half), np.add(y, self.half)
        fi *= inv
        fj *= inv
        i, j = np.floor(fi, out=fi).astype(np.int64), np.floor(fj, out=fj).astype(np.int64)
        out = i.view(np.uint64) >= n  # negative as unsigned: beyond n too
        out |= j.view(np.uint64) >= n
        i *= n
        i += j
        i[out] = -1
        return i

    def paint_at(self, x: F64, y: F64) -> NDArray[np.bool_]:
        return self._paint_cells[self._cells(x, y, self.paint_cell, self.paint_n)]

    def curb_cells(self, x: F64, y: F64) -> NDArray[np.int64]:
        """Flat index of each point's cell of the kerb raster (-1 outside): pass it to ``raised_mask``,
        ``raised_at`` and ``crossing_at`` of the same points (or a subset, indexed alike) to look it up once."""
        return self._cells(x, y, self.curb_cell, self.curb_n)

    def crossing_at(self, x: F64, y: F64, k: NDArray[np.int64] | None = None) -> NDArray[np.bool_]:
        """Per point: inside a crossing. ``k``: the points' ``curb_cells``, when known."""
        out = np.zeros(len(x), dtype=bool)
        if not self.crossings:
            return out
        if k is None:
            k = self.curb_cells(x, y)
        near = np.flatnonzero(self._crossing_cells[k])
        xn, yn = x[near], y[near]
        for poly, (x_lo, y_lo, x_hi, y_hi) in zip(self.crossings, self.crossing_bounds, strict=True):
            box = np.flatnonzero((xn >= x_lo) & (xn <= x_hi) & (yn >= y_lo) & (yn <= y_hi))
            if len(box):
                out[near[box]] |= shapely.contains_xy(poly, xn[box], yn[box])
        return out

    # ------------------------------------------------------------------------------------------- curbs
    def _curbs(
        self, seg: _Segments, vtx: _Vertices, idx: NDArray[np.int64], frame: WorldPose, cfg: LidarConfig
    ) -> None:
        cell = cfg.curb_raster_m
        self.curb_cell = cell
        self.curb_n = int(math.ceil(2 * self.half / cell))
        a = _to_ego(seg.a[idx], frame) if len(idx) else np.zeros((0, 2))
        b = _to_ego(seg.b[idx], frame) if len(idx) else np.zeros((0, 2))
        self.curb_ax, self.curb_ay = a[:, 0].copy(), a[:, 1].copy()
        self.curb_dx, self.curb_dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
        self.curb_len2 = np.maximum(self.curb_dx**2 + self.curb_dy**2, 1e-18)
        self.curb_left = seg.drivable_left[idx]
        c, s = math.cos(frame[2]), math.sin(frame[2])
        rot = np.array([[c, -s], [s, c]])  # world direction @ rot = ego direction
        self.start_normal, self.end_normal = vtx.start_normal[idx] @ rot, vtx.end_normal[idx] @ rot
        self.start_open, self.end_open = vtx.start_open[idx], vtx.end_open[idx]
        self.nearest: NDArray[np.int64] | None = None
        if not len(idx):
            return
        length = np.sqrt(self.curb_len2)
        n = np.maximum(np.ceil(length / (cell / 2)).astype(np.int64), 1) + 1
        owner = np.repeat(np.arange(len(idx)), n)
        t = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n - 1, n)
        k = self._cells(
            self.curb_ax[owner] + t * self.curb_dx[owner],
            self.curb_ay[owner] + t * self.curb_dy[owner],
            cell,
            self.curb_n,
        )
        ids = np.full(self.curb_n * self.curb_n, -1, dtype=np.int64)
        ids[k[k >= 0]] = owner[k >= 0]
        if (ids < 0).all():
            return
        grid = ids.reshape(self.curb_n, self.curb_n)
        near = ndimage.distance_transform_edt(grid < 0, return_distances=False, return_indices=True)
        self.nearest = grid[near[0], near[1]].ravel()
        # Filled on first look-up, cell by cell: a frame's rays land in about a third of the cells. One cell
        # more, at index -1: outside the raster (cell -1) nothing is raised.
        self._states = np.full(self.curb_n * self.curb_n + 1, -1, dtype=np.int8)
        self._states[-1] = 0
        self.state = self._states[:-1]

    def _cell_states(self, cells: NDArray[np.int64]) -> NDArray[np.int8]:
        """Per curb cell of ``cells`` (flat indices): 0 nothing raised in it, 1 all of it raised, 2 mixed
        (points need the exact test).

        A point's answer depends only on its cell's segment: on the side sign of its offset from the segment
        (or from a vertex's pseudo-normal beyond an end), whether it lies beyond an open end, and its distance
        against ``sidewalk_max``. Each of these is linear or 1-Lipschitz in the point, so where every one that
        can apply in the cell is farther than the cell's half diagonal from its threshold at the centre, the
        centre's answer holds for the whole cell."""
        n, cell = self.curb_n, self.curb_cell
        assert self.nearest is not None
        c = -self.half + (np.arange(n) + 0.5) * cell
        x, y = c[cells // n], c[cells % n]
        s = self.nearest[cells]
        hd = cell * math.sqrt(0.5) + 1e-6
        dx, dy, length = self.curb_dx[s], self.curb_dy[s], np.sqrt(self.curb_len2[s])
        rx, ry = x - self.curb_ax[s], y - self.curb_ay[s]
        along = (rx * dx + ry * dy) / length
        side_seg = (-rx * dy + ry * dx) / length
        side_a = rx * self.start_normal[s, 0] + ry * self.start_normal[s, 1]
        side_b = (rx - dx) * self.end_normal[s, 0] + (ry - dy) * self.end_normal[s, 1]
        use_seg = (along > -hd) & (along < length + hd)
        use_a, use_b = along < hd, along > length - hd
        pos = (use_seg & (side_seg > hd)) | (use_a & (side_a > hd)) | (use_b & (side_b > hd))
        neg = (use_seg & (side_seg < -hd)) | (use_a & (side_a < -hd)) | (use_b & (side_b < -hd))
        unsure = (use_seg & (np.abs(side_seg) <= hd)) | (use_a & (np.abs(side_a) <= hd))
        unsure |= (use_b & (np.abs(side_b) <= hd)) | (pos & neg)
        unsure |= (self.start_open[s] & (np.abs(along) <= hd)) | (self.end_open[s] & (np.abs(along - length) <= hd))
        t = np.clip(along / length, 0.0, 1.0)
        dist = np.hypot(rx - t * dx, ry - t * dy)
        unsure |= np.abs(dist - self.sidewalk_max) <= hd
        # The centre's exact answer (raised_at's rules, from the terms above): the side from the segment's
        # normal inside its span, from the vertex pseudo-normal beyond an end; nothing beyond an open end.
        at_a, at_b = along <= 0.0, along >= length
        side = np.where(at_a, side_a, np.where(at_b, side_b, side_seg))
        off_end = (at_a & self.start_open[s]) | (at_b & self.end_open[s])
        raised = ~off_end & (dist <= self.sidewalk_max) & np.where(self.curb_left[s], side < 0, side > 0)
        return np.where(unsure, 2, raised).astype(np.int8)

    def raised_mask(self, x: F64, y: F64, k: NDArray[np.int64] | None = None) -> NDArray[np.bool_]:
        """``raised_at(x, y)[0]``, from the cell states where a cell is all one way (the exact test elsewhere).
        ``k``: the points' ``curb_cells``, when known."""
        if self.nearest is None:
            return np.zeros(len(x), dtype=bool)
        if k is None:
            k = self.curb_cells(x, y)
        todo = np.zeros(len(self._states), dtype=bool)
        todo[k] = True  # outside: the extra cell, whose state is known
        todo &= self._states < 0
        fresh = np.flatnonzero(todo)
        if len(fresh):
            self._states[fresh] = self._cell_states(fresh)
        st = self._states[k]
        out = st == 1
        mixed = np.flatnonzero(st == 2)
        if len(mixed):
            out[mixed] = self.raised_at(x[mixed], y[mixed], k[mixed])[0]
        return out

    def raised_at(self, x: F64, y: F64, k: NDArray[np.int64] | None = None) -> tuple[NDArray[np.bool_], F64, F64, F64]:
        """Per point: on the raised (non-drivable) side of its nearest boundary; the distance to that
        boundary; the unit normal (x, y) there pointing into the raised side. Beyond the open end of a
        boundary line nothing is raised (a kerb ends where its line ends). ``k``: the points' ``curb_cells``,
        when known."""
        m = len(x)
        if self.nearest is None:
            return np.zeros(m, dtype=bool), np.full(m, np.inf), np.zeros(m), np.zeros(m)
        if k is None:
            k = self.curb_cells(x, y)
        s = self.nearest[np.maximum(k, 0)]
        dx, dy, len2 = self.curb_dx[s], self.curb_dy[s], self.curb_len2[s]
        rx, ry = x - self.curb_ax[s], y - self.curb_ay[s]
        t_raw = (rx * dx + ry * dy) / len2
        t = np.clip(t_raw, 0.0, 1.0)
        ex, ey = rx - t * dx, ry - t * dy  # from the nearest point of the segment to the point
        dist = np.hypot(ex, ey)
        inv = 1.0 / np.sqrt(len2)
        nx, ny = -dy * inv, dx * inv  # left normal of the segment; at a vertex its pseudo-normal
        at_start, at_end = t_raw <= 0.0, t_raw >= 1.0
        nx = np.where(at_start, self.start_normal[s, 0], np.where(at_end, self.end_normal[s, 0], nx))
        ny = np.where(at_start, self.start_normal[s, 1], np.where(at_end, self.end_normal[s, 1], ny))
        side = ex * nx + ey * ny  # > 0: left of the line
        off_end = (at_start & self.start_open[s]) | (at_end & self.end_open[s])
        road_left = self.curb_left[s]
        raised = (k >= 0) & ~off_end & (dist <= self.sidewalk_max) & np.where(road_left, side < 0, side > 0)
        sign = np.where(road_left, -1.0, 1.0)  # normal flipped to point into the raised side
        return raised, dist, nx * sign, ny * sign
