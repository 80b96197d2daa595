"""Ground truth of one frame in the ego frame, MapTR-style vectorization.

Rules (see docs/worlds.md):
- dividers: clipped to the window, split into single lines;
- dividers and boundaries: pieces of different map elements that meet end to end where no third piece meets
  (a lanelet's bound continuing into the next lanelet's, one kerb split into map records) are joined into one
  line (``model.geometry.join``): where a map splits a line is not visible to a sensor, and the protocol's
  boundaries are whole contours of the drivable area (PriorBench format 4; earlier formats kept the pieces);
- ped crossings: the union of the overlapping crossings, clipped to the window, as closed rings;
- boundaries: the world's boundary lines (contours of the union of drivable polygons where the source has
  them) clipped by the window shrunk by 0.2 m, so the window edge itself never becomes a boundary;
- every element resampled to ``NUM_POINTS`` by arc length;
- permutation-equivalent target orders: an open line in both directions, a closed ring every roll of its
  start point in both directions, padded with ``PAD_VALUE`` to ``num_orders(num_points)`` orders.

The world-to-ego step is a 2-D rigid transform from the world tangent plane (position and heading of the
pose carried exactly through ``model.geometry.frames``); its error against the per-point WGS84 -> ego
conversion is far below a millimetre within a few kilometres of the world origin (tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import shapely
from numpy.typing import NDArray

from model.conventions import (
    BOUNDARY,
    DEFAULT_WINDOW,
    DIVIDER,
    HD_CLASSES,
    LABEL_IDS,
    LAYER_HD,
    NUM_POINTS,
    PED_CROSSING,
    Window,
)
from model.geometry.clip import clip_elements
from model.geometry.frames import GeoPose
from model.geometry.join import join_pieces
from model.geometry.resample import resample_polylines
from model.worlds.world import MapWorld

F64 = NDArray[np.float64]

PAD_VALUE = -10000.0  # MapTR's padding of unused target orders
BOUNDARY_SHRINK_M = 0.2
MIN_LENGTH_M = 1e-3  # clip slivers shorter than this are numerical noise, not map elements


def num_orders(num_points: int = NUM_POINTS) -> int:
    """Closed rings have ``num_points - 1`` distinct start points, times two directions."""
    return 2 * (num_points - 1)


@dataclass
class FrameGT:
    """Ground truth of one frame; instances ordered by label id (ped crossings, dividers, boundaries)."""

    polylines: list[F64]  # clipped, before resampling (evaluation resamples these to its own count)
    labels: NDArray[np.int64]  # model.conventions.LABEL_IDS
    closed: NDArray[np.bool_]
    points: F64  # (M, num_points, 2)
    orders: F64  # (M, num_orders, num_points, 2), padded with PAD_VALUE
    order_mask: NDArray[np.bool_]  # (M, num_orders): True where the order is real

    def __len__(self) -> int:
        return len(self.labels)

    def of_class(self, cls: str) -> list[F64]:
        """Resampled points of the instances of one class."""
        return [p for p, lab in zip(self.points, self.labels, strict=True) if lab == LABEL_IDS[cls]]


@lru_cache(maxsize=8)
def _order_index(num_points: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Gather indices: closed (num_orders, num_points) into a ring's distinct points; open (2, num_points)."""
    n = num_points - 1
    k = np.arange(n)[:, None]
    fwd = (k + np.arange(n)[None, :]) % n
    rev = (n - 1) - fwd
    closed = np.concatenate([fwd, rev], axis=0)
    closed = np.concatenate([closed, closed[:, :1]], axis=1)  # close each order again
    opened = np.stack([np.arange(num_points), np.arange(num_points)[::-1]])
    return closed, opened


def target_orders(points: F64, closed: NDArray[np.bool_]) -> tuple[F64, NDArray[np.bool_]]:
    """Permutation-equivalent orders of resampled instances ``points`` (M, P, 2)."""
    m, p = points.shape[0], points.shape[1]
    k = num_orders(p)
    orders = np.full((m, k, p, 2), PAD_VALUE, dtype=np.float64)
    mask = np.zeros((m, k), dtype=bool)
    cidx, oidx = _order_index(p)
    if closed.any():
        orders[closed] = points[closed][:, cidx]
        mask[closed] = True
    if (~closed).any():
        orders[~closed, :2] = points[~closed][:, oidx]
        mask[~closed, :2] = True
    return orders, mask


def _to_ego(arrays: list[F64], x0: float, y0: float, yaw: float) -> list[F64]:
    if not arrays:
        return []
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s], [s, c]])  # row vector (dx, dy) @ rot = (dx c + dy s, -dx s + dy c)
    flat = (np.concatenate(arrays, axis=0) - (x0, y0)) @ rot
    return np.split(flat, np.cumsum([len(a) for a in arrays])[:-1])


def _merge_by_owner(pieces: list[F64], owners: list[int]) -> list[F64]:
    """Rejoin the pieces of one element that touch end to end (chunk seams, a ring's start vertex), for all
    elements in one vectorized line merge; elements come out in owner order."""
    order = np.argsort(np.asarray(owners), kind="stable")
    own = np.asarray(owners)[order]
    pcs = [pieces[i] for i in order]
    first = np.concatenate([[True], own[1:] != own[:-1]])
    group = np.cumsum(first) - 1
    counts = np.bincount(group)
    single = counts[group] == 1
    out: list[tuple[int, F64]] = [(int(own[i]), pcs[i]) for i in np.flatnonzero(single)]
    multi = np.flatnonzero(~single)
    if len(multi):
        flat = np.concatenate([pcs[i] for i in multi])
        lines = shapely.linestrings(flat, indices=np.repeat(np.arange(len(multi)), [len(pcs[i]) for i in multi]))
        _, first_of, g = np.unique(group[multi], return_index=True, return_inverse=True)
        merged = shapely.line_merge(shapely.multilinestrings(lines, indices=g))
        parts, idx = shapely.get_parts(merged, return_index=True)
        coords, cidx = shapely.get_coordinates(parts, return_index=True)
        split = np.split(coords, np.cumsum(np.bincount(cidx, minlength=len(parts)))[:-1])
        merged_owner = own[multi][first_of]
        out.extend((int(merged_owner[i]), c) for i, c in zip(idx, split, strict=True))
    out.sort(key=lambda t: t[0])
    return [c for _, c in out]


def _lines(world: MapWorld, chunks: NDArray, frame: tuple[float, float, float], window: Window) -> list[F64]:
    if not len(chunks):
        return []
    ego = _to_ego([world.chunk_xy[i] for i in chunks], *frame)
    pieces: list[F64] = []
    owners: list[int] = []
    clipped = clip_elements(ego, [False] * len(ego), window)
    for owner, ps in zip(world.chunk_owner[chunks].tolist(), clipped, strict=True):
        pieces.extend(ps)
        owners.extend([owner] * len(ps))
    return _merge_by_owner(pieces, owners) if pieces else []


def _crossings(world: MapWorld, chunks: NDArray, frame: tuple[float, float, float], window: Window) -> list[F64]:
    if not len(chunks):
        return []
    ego = _to_ego([world.chunk_xy[i] for i in chunks], *frame)
    polys = shapely.make_valid(np.array([shapely.Polygon(a) for a in ego], dtype=object))
    union = shapely.union_all(polys)
    rings: list[F64] = []
    for part in shapely.get_parts(union):
        if isinstance(part, shapely.Polygon) and part.area > 0:
            rings.append(np.asarray(shapely.orient_polygons(part).exterior.coords, dtype=np.float64))
    out: list[F64] = []
    for ps in clip_elements(rings, [True] * len(rings), window):
        for ring in ps:
            out.append(np.asarray(shapely.orient_polygons(shapely.Polygon(ring)).exterior.coords))
    return out


def _long_enough(polylines: list[F64], labels: list[int]) -> tuple[list[F64], list[int]]:
    n = np.array([len(p) for p in polylines])
    starts = np.concatenate([[0], np.cumsum(n)[:-1]])
    seg = np.linalg.norm(np.diff(np.concatenate(polylines), axis=0), axis=1)
    seg = np.append(seg, 0.0)
    seg[starts[1:] - 1] = 0.0  # no segment across two polylines
    ok = np.add.reduceat(seg, starts) >= MIN_LENGTH_M
    return [p for p, k in zip(polylines, ok, strict=True) if k], [c for c, k in zip(labels, ok, strict=True) if k]


def _window_chunks(world: MapWorld, frame: tuple[float, float, float], window: Window, keys: list[str]) -> NDArray:
    x0, y0, yaw = frame
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    ex = c * window.range_x + s * window.range_y
    ey = s * window.range_x + c * window.range_y
    return world.query_chunks((x0 - ex, y0 - ey, x0 + ex, y0 + ey), keys)


def frame_lines(world: MapWorld, pose: GeoPose, layer: str, cls: str, window: Window = DEFAULT_WINDOW) -> list[F64]:
    """Ego-frame pieces of one open-line class of any layer (e.g. SD centerlines) inside the window, before
    resampling: the same clip and chunk merge as the GT dividers."""
    frame = world.pose_to_world(pose)
    return _lines(world, _window_chunks(world, frame, window, [f"{layer}/{cls}"]), frame, window)


def frame_gt(world: MapWorld, pose: GeoPose, window: Window = DEFAULT_WINDOW, num_points: int = NUM_POINTS) -> FrameGT:
    """MapTR-style ground truth of the HD layer around ``pose`` (see the module docstring)."""
    frame = world.pose_to_world(pose)
    hits = _window_chunks(world, frame, window, [f"{LAYER_HD}/{cls}" for cls in HD_CLASSES])
    key_of = world.chunk_key[hits]
    shrunk = Window(window.range_x - BOUNDARY_SHRINK_M, window.range_y - BOUNDARY_SHRINK_M)
    per_class = {
        PED_CROSSING: _crossings(world, hits[key_of == f"{LAYER_HD}/{PED_CROSSING}"], frame, window),
        DIVIDER: join_pieces(_lines(world, hits[key_of == f"{LAYER_HD}/{DIVIDER}"], frame, window)),
        BOUNDARY: join_pieces(_lines(world, hits[key_of == f"{LAYER_HD}/{BOUNDARY}"], frame, shrunk)),
    }
    polylines: list[F64] = []
    labels: list[int] = []
    for cls in HD_CLASSES:
        polylines.extend(per_class[cls])
        labels.extend([LABEL_IDS[cls]] * len(per_class[cls]))
    if polylines:  # drop numerical slivers
        polylines, labels = _long_enough(polylines, labels)
    closed = np.asarray(labels, dtype=np.int64) == LABEL_IDS[PED_CROSSING]
    if polylines:  # model.geometry.clip.is_closed, for all at once
        ends = np.array([(p[0], p[-1]) for p in polylines])
        n_pts = np.array([len(p) for p in polylines])
        closed |= (n_pts >= 4) & np.all(np.abs(ends[:, 0] - ends[:, 1]) <= 1e-9, axis=1)
    points = resample_polylines(polylines, num_points) if polylines else np.zeros((0, num_points, 2))
    orders, mask = target_orders(points, closed)
    return FrameGT(polylines, np.asarray(labels, dtype=np.int64), closed, points, orders, mask)
