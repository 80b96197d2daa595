"""A frame's prior vectors as the one packer takes them (numpy only; the torch side is ``model.priors.packing``).

Whoever fetches the priors (PriorBench's reader, the service's store for ``POST /v1/predict``) hands them over
as :class:`FramePriors`: one flat list of vectors resampled to P points in the ego frame, in ``PRIOR_ORDER``
(the official code's HD-EX, SD, then local maps nearest first), which decides what survives the vector cap.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from model.conventions import BOUNDARY, CLASS_IDS, DIVIDER, LAYER_HD, LAYER_IDS, LAYER_LOCAL, LAYER_SD, NUM_POINTS
from model.geometry.join import join_pieces
from model.geometry.resample import resample_polylines

# The official code's prior order, which decides what survives the vector cap.
PRIOR_ORDER: tuple[str, ...] = (LAYER_HD, LAYER_SD, LAYER_LOCAL)


def ordered_layers(layers: Sequence[str]) -> tuple[str, ...]:
    """``layers`` (any order, unknown names rejected) in ``PRIOR_ORDER``."""
    bad = [layer for layer in layers if layer not in PRIOR_ORDER]
    if bad:
        raise ValueError(f"unknown prior layers {bad} (expected some of {', '.join(PRIOR_ORDER)})")
    return tuple(layer for layer in PRIOR_ORDER if layer in layers)


@dataclass
class FramePriors:
    """A frame's priors as one flat list of M vectors, in ``PRIOR_ORDER`` (local maps by retrieval rank)."""

    points: NDArray[np.float32]  # (M, P, 2) ego frame metres
    cls: NDArray[np.int64]  # (M,) CLASS_IDS
    layer: NDArray[np.int64]  # (M,) LAYER_IDS
    local_index: NDArray[np.int64]  # (M,) retrieval rank of its local map, -1 for sd / hd
    score: NDArray[np.float32]  # (M,) predicted score (local), 1 for maps
    age_days: NDArray[np.float32]  # (M,) local: query time - map time; 0 for sd / hd
    age_valid: NDArray[np.bool_]  # (M,)

    def __len__(self) -> int:
        return len(self.cls)

    @classmethod
    def empty(cls, num_points: int = NUM_POINTS) -> FramePriors:
        z = np.zeros(0)
        return cls(np.zeros((0, num_points, 2), np.float32), z.astype(np.int64), z.astype(np.int64),
                   z.astype(np.int64), z.astype(np.float32), z.astype(np.float32), z.astype(bool))  # fmt: skip

    @classmethod
    def layer_of(
        cls,
        layer: str,
        points: np.ndarray,
        class_ids: np.ndarray,
        local_index: int = -1,
        score: np.ndarray | None = None,
        age_days: float | None = None,
    ) -> FramePriors:
        """One layer's (or one local map's) vectors: ``points`` (n, P, 2), ``class_ids`` (n,); maps get score 1
        and no age."""
        n = len(class_ids)
        p = np.asarray(points, np.float32)
        p = p.reshape(n, p.shape[-2] if p.ndim == 3 else NUM_POINTS, 2)
        return cls(
            points=p,
            cls=np.asarray(class_ids, np.int64).reshape(n),
            layer=np.full(n, LAYER_IDS[layer], np.int64),
            local_index=np.full(n, local_index, np.int64),
            score=np.ones(n, np.float32) if score is None else np.asarray(score, np.float32).reshape(n),
            age_days=np.full(n, 0.0 if age_days is None else age_days, np.float32),
            age_valid=np.full(n, age_days is not None, bool),
        )

    @classmethod
    def concat(cls, parts: Sequence[FramePriors], num_points: int = NUM_POINTS) -> FramePriors:
        """Parts given in ``PRIOR_ORDER`` (checked: a wrong order would change what the cap keeps)."""
        parts = [p for p in parts if len(p)]
        if not parts:
            return cls.empty(num_points)
        rank = {LAYER_IDS[name]: i for i, name in enumerate(PRIOR_ORDER)}
        keys = [(rank[int(lay)], int(li)) for p in parts for lay, li in zip(p.layer, p.local_index, strict=True)]
        if keys != sorted(keys):
            raise ValueError(f"prior vectors must come in the order {PRIOR_ORDER} (local maps by rank)")
        return cls(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in dataclasses.fields(cls)))

    def take(self, rows: NDArray[np.intp]) -> FramePriors:
        return FramePriors(*(getattr(self, f.name)[rows] for f in dataclasses.fields(self)))

    def joined_map_lines(self, classes: Sequence[str] = (DIVIDER, BOUNDARY)) -> FramePriors:
        """The HD layer's lines of each of ``classes`` joined where they meet end to end (``model.geometry.join``:
        one line split into map records becomes one vector, as in the GT) and resampled to P again; every other
        vector unchanged, the HD layer still first."""
        hd = self.layer == LAYER_IDS[LAYER_HD]
        ids = [CLASS_IDS[c] for c in classes]
        lines = hd & np.isin(self.cls, ids)
        if lines.sum() < 2:
            return self
        p = self.points.shape[1]
        joined = []
        for c in ids:
            rows = np.flatnonzero(lines & (self.cls == c))
            if len(rows):
                out = join_pieces([self.points[i].astype(np.float64) for i in rows])
                pts = resample_polylines(out, p).reshape(len(out), p, 2)
                joined.append(FramePriors.layer_of(LAYER_HD, pts, np.full(len(out), c)))
        hd_rest, others = self.take(np.flatnonzero(hd & ~lines)), self.take(np.flatnonzero(~hd))
        return FramePriors.concat([*joined, hd_rest, others], p)
