"""Packing free-form prior maps into padded UVE tensors (pre-training patches, tests, benchmarks).

The mapper's priors take the one path of ``model.priors.packing`` (``FramePriors`` in ``PRIOR_ORDER`` ->
``PriorBatch``); this module holds the :class:`PriorBatch` itself and the route for vectors of any point count.

A prior map is a sequence of :class:`PriorVector` (ego-frame metres, any number of points, a class, a source
layer and optionally a score and an age). :func:`pack_map` resamples every vector to P points by arc length,
adds unit direction vectors and normalises coordinates by the window; :func:`collate` pads a list of packed maps
to a :class:`PriorBatch` with a vector mask. Vectors beyond ``cfg.max_vectors`` are dropped (in input order,
so put the most important layer first).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import ArrayLike
from torch import Tensor

from model.conventions import CLASS_IDS, LAYER_HD
from model.geometry.resample import direction_vectors, resample_polyline
from model.uve.config import UVEConfig, source_id


@dataclass(frozen=True)
class PriorVector:
    """One prior element: ``points`` (n >= 1, 2) in the ego frame, metres; ``age`` in days."""

    points: ArrayLike
    cls: str | int
    layer: str = LAYER_HD
    local_index: int = 0  # which retrieved local map (layer ``local`` only)
    score: float | None = None
    age: float | None = None


PriorMap = Sequence[PriorVector]


@dataclass(frozen=True)
class PackedMap:
    """One map, resampled and normalised, not yet padded. V = number of vectors kept."""

    xy: Tensor  # (V, P, 2) window-normalised x / range_x, y / range_y
    dirs: Tensor  # (V, P, 2) unit direction to the next point (metric), zeros for degenerate vectors
    cls: Tensor  # (V,) long, CLASS_IDS
    source: Tensor  # (V,) long, config.source_id
    score: Tensor  # (V,) float, 0 where absent
    score_valid: Tensor  # (V,) bool
    age: Tensor  # (V,) float days, 0 where absent
    age_valid: Tensor  # (V,) bool

    @property
    def num_vectors(self) -> int:
        return int(self.xy.shape[0])


@dataclass(frozen=True)
class PriorBatch:
    """Padded batch. Padded vector slots are zeros with ``vec_mask`` False."""

    xy: Tensor  # (B, V, P, 2)
    dirs: Tensor  # (B, V, P, 2)
    cls: Tensor  # (B, V)
    source: Tensor  # (B, V)
    score: Tensor  # (B, V)
    score_valid: Tensor  # (B, V)
    age: Tensor  # (B, V)
    age_valid: Tensor  # (B, V)
    vec_mask: Tensor  # (B, V) bool, True = real vector
    point_flag: Tensor  # (B, V, P) bool, True = coordinates masked (pre-training); raises the mask embedding

    @property
    def shape(self) -> tuple[int, int, int]:
        b, v, p, _ = self.xy.shape
        return b, v, p

    def replace(self, **changes: Tensor) -> PriorBatch:
        return dataclasses.replace(self, **changes)

    def to(self, device: torch.device | str) -> PriorBatch:
        return PriorBatch(**{f.name: getattr(self, f.name).to(device) for f in dataclasses.fields(self)})

    def select(self, index: Tensor | slice) -> PriorBatch:
        """Sub-batch along B."""
        return PriorBatch(**{f.name: getattr(self, f.name)[index] for f in dataclasses.fields(self)})


def _class_id(cls: str | int) -> int:
    if isinstance(cls, str):
        if cls not in CLASS_IDS:
            raise ValueError(f"unknown class {cls!r}; expected one of {sorted(CLASS_IDS)}")
        return CLASS_IDS[cls]
    if not 0 <= int(cls) < len(CLASS_IDS):
        raise ValueError(f"class id {cls} out of range")
    return int(cls)


def pack_map(vectors: PriorMap, cfg: UVEConfig) -> PackedMap:
    """Resample, add directions, normalise. Keeps the first ``cfg.max_vectors`` vectors."""
    vectors = list(vectors)[: cfg.max_vectors]
    v, p = len(vectors), cfg.num_points
    xy = np.zeros((v, p, 2), dtype=np.float64)
    dirs = np.zeros((v, p, 2), dtype=np.float64)
    cls = np.zeros(v, dtype=np.int64)
    src = np.zeros(v, dtype=np.int64)
    score = np.zeros(v, dtype=np.float64)
    age = np.zeros(v, dtype=np.float64)
    score_valid = np.zeros(v, dtype=bool)
    age_valid = np.zeros(v, dtype=bool)
    for i, vec in enumerate(vectors):
        pts = np.asarray(vec.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0:
            raise ValueError(f"vector {i}: points must be a non-empty (n, 2) array, got shape {pts.shape}")
        if not np.isfinite(pts).all():
            raise ValueError(f"vector {i}: non-finite coordinates")
        res = resample_polyline(pts, p)
        xy[i] = res
        dirs[i] = direction_vectors(res)
        cls[i] = _class_id(vec.cls)
        src[i] = source_id(vec.layer, vec.local_index)
        if vec.score is not None:
            score[i], score_valid[i] = float(vec.score), True
        if vec.age is not None:
            age[i], age_valid[i] = max(float(vec.age), 0.0), True
    xy /= np.array([cfg.range_x, cfg.range_y])
    return PackedMap(
        xy=torch.from_numpy(xy).float(),
        dirs=torch.from_numpy(dirs).float(),
        cls=torch.from_numpy(cls),
        source=torch.from_numpy(src),
        score=torch.from_numpy(score).float(),
        score_valid=torch.from_numpy(score_valid),
        age=torch.from_numpy(age).float(),
        age_valid=torch.from_numpy(age_valid),
    )


def collate_maps(maps: Sequence[PackedMap], pad_to: int | None = None) -> PriorBatch:
    """Pad to the largest map of the batch (at least one slot, so shapes stay valid for empty maps)."""
    if not maps:
        raise ValueError("collate needs at least one map")
    p = int(maps[0].xy.shape[1])
    v = max(1, max(m.num_vectors for m in maps))
    if pad_to is not None:
        if pad_to < v:
            raise ValueError(f"pad_to={pad_to} is smaller than the largest map ({v} vectors)")
        v = pad_to
    b = len(maps)
    out = PriorBatch(
        xy=torch.zeros(b, v, p, 2),
        dirs=torch.zeros(b, v, p, 2),
        cls=torch.zeros(b, v, dtype=torch.long),
        source=torch.zeros(b, v, dtype=torch.long),
        score=torch.zeros(b, v),
        score_valid=torch.zeros(b, v, dtype=torch.bool),
        age=torch.zeros(b, v),
        age_valid=torch.zeros(b, v, dtype=torch.bool),
        vec_mask=torch.zeros(b, v, dtype=torch.bool),
        point_flag=torch.zeros(b, v, p, dtype=torch.bool),
    )
    for i, m in enumerate(maps):
        n = m.num_vectors
        if int(m.xy.shape[1]) != p:
            raise ValueError("all maps of a batch must be packed with the same number of points")
        for name in ("xy", "dirs", "cls", "source", "score", "score_valid", "age", "age_valid"):
            getattr(out, name)[i, :n] = getattr(m, name)
        out.vec_mask[i, :n] = True
    return out


def pack_maps(maps: Sequence[PriorMap], cfg: UVEConfig, pad_to: int | None = None) -> PriorBatch:
    """Lists of vectors -> padded batch: ``collate_maps([pack_map(m) for m in maps])``."""
    return collate_maps([pack_map(m, cfg) for m in maps], pad_to=pad_to)
