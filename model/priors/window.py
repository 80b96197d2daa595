"""Clip + resample into a window, written once: map elements in an ego frame -> the window's parts, each
resampled to a fixed point count. The service's fused priors and PriorBench's priors (local maps at read time,
the SD and HD-EX layers at build time, from the same WGS84 records the store holds: :class:`MapLayer`) all go
through it, so the two give the model the same bytes."""

from __future__ import annotations

from collections.abc import Hashable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from model.conventions import DEFAULT_WINDOW, LABEL_IDS, NUM_POINTS, PED_CROSSING, RING_CLASSES, Window
from model.geometry.clip import clip_elements
from model.geometry.frames import GeoPose, lines_to_ego, lonlat_bbox_of_window
from model.geometry.morton import morton_order
from model.geometry.resample import resample_polylines

F64 = NDArray[np.float64]


def clip_resample(
    lines: Sequence[ArrayLike], rings: Sequence[bool], window: Window, num_points: int = NUM_POINTS
) -> tuple[F64, NDArray[np.intp]]:
    """Elements (each (n, 2) ego metres; ``rings``: closed ones stay closed) clipped to ``window``; every part
    left resampled by arc length. Returns the parts (M, P, 2) and the index of the element each came from (M,)."""
    parts = clip_elements([np.asarray(p, dtype=np.float64) for p in lines], list(rings), window)
    owner = np.array([i for i, ps in enumerate(parts) for _ in ps], dtype=np.intp)
    flat = [p for ps in parts for p in ps]
    return resample_polylines(flat, num_points).reshape(len(flat), num_points, 2), owner


def clip_and_resample(
    points: np.ndarray, labels: NDArray[np.int64], scores: np.ndarray, window: Window = DEFAULT_WINDOW
) -> tuple[NDArray[np.float32], NDArray[np.int64], NDArray[np.float32]]:
    """HD elements (K, P, 2) with label ids (``LABEL_IDS``) and scores carried into a frame: :func:`clip_resample`,
    labels and scores following their parts; float32 as PriorBench stores vectors."""
    if not len(points):
        return np.zeros((0, NUM_POINTS, 2), np.float32), np.zeros(0, np.int64), np.zeros(0, np.float32)
    rings = [int(lab) == LABEL_IDS[PED_CROSSING] for lab in labels]
    res, owner = clip_resample(list(points), rings, window, NUM_POINTS)
    return res.astype(np.float32), np.asarray(labels)[owner].astype(np.int64), np.asarray(scores, np.float32)[owner]


def resample_groups(parts: Sequence[F64], groups: Sequence[Hashable], num_points: int) -> F64:
    """:func:`resample_polylines` per group of parts (a map layer, one local map), (M, P, 2) in input order.
    Resampling lays a call's parts end to end, so a part's low bits depend on the parts before it in the call:
    the service and PriorBench resample the same groups, each in one call, to get the same bytes."""
    out = np.zeros((len(parts), num_points, 2))
    members: dict[Hashable, list[int]] = {}
    for i, g in enumerate(groups):
        members.setdefault(g, []).append(i)
    for idx in members.values():
        out[idx] = resample_polylines([parts[i] for i in idx], num_points).reshape(len(idx), num_points, 2)
    return out


@dataclass(frozen=True)
class MapLayer:
    """One map layer as the store holds it: its elements' WGS84 lines in the store's order, their classes and
    their lon/lat boxes. PriorBench cuts a frame's SD and HD-EX priors from it the way the service's ``gather`` cuts
    a stored layer (boxes meeting the window's, point-wise to ego, clip, one resample per layer)."""

    lonlats: list[NDArray[np.float64]]
    classes: list[str]
    boxes: F64  # (E, 4) min lon, min lat, max lon, max lat

    @classmethod
    def of(cls, lonlats: Sequence[ArrayLike], classes: Sequence[str]) -> MapLayer:
        """Elements in import order, kept in the order the store writes (and so serves) them: the Z-order of
        their boxes."""
        lines = [np.asarray(a, dtype=np.float64).reshape(-1, 2) for a in lonlats]
        boxes = np.array([(*a.min(axis=0), *a.max(axis=0)) for a in lines]).reshape(len(lines), 4)
        order = morton_order(boxes)
        return cls([lines[i] for i in order], [classes[i] for i in order], boxes[order])

    def cut(self, pose: GeoPose, window: Window, num_points: int = NUM_POINTS) -> tuple[F64, NDArray[np.intp]]:
        """The layer around ``pose``: its parts in the ego frame, clipped to ``window``, resampled (M, P, 2),
        and the index of the element each part came from (M,)."""
        x0, y0, x1, y1 = lonlat_bbox_of_window(pose, window)
        b = self.boxes
        sel = np.flatnonzero((b[:, 0] <= x1) & (b[:, 2] >= x0) & (b[:, 1] <= y1) & (b[:, 3] >= y0))
        ego = lines_to_ego(pose, [self.lonlats[i] for i in sel])
        parts, owner = clip_resample(ego, [self.classes[i] in RING_CLASSES for i in sel], window, num_points)
        return parts, sel[owner]
