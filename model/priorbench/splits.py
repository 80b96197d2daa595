"""Geographic splits: every place belongs to one split, and splits stay ``gap_m`` apart (docs/priorbench.md).

As StreamMapNet's geographic re-split of nuScenes, frames are split by where they are, not by drive. A world
is cut into square tiles of ``tile_m`` in its own frame; each tile gets a split (seeded by the world name and
the tile, so it does not depend on other worlds). A frame is kept only if it lies at least ``gap_m / 2`` from
every tile of another split: two frames of different splits then lie at least ``gap_m`` apart (the straight
line between them leaves the one split's area and enters the other's).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import NDArray

from model.priorbench.common import F64, rng_for

TRAIN, VAL, TEST = "train", "val", "test"
SPLITS = (TRAIN, VAL, TEST)


@dataclass(frozen=True)
class SplitConfig:
    seed: int = 0
    tile_m: float = 400.0
    gap_m: float = 100.0  # no frame of one split within this distance of a frame of another
    val_fraction: float = 0.2  # of the train/val tiles


@dataclass(frozen=True)
class WorldSplit:
    """How one world is split: ``mode`` ``trainval`` (tiles train or val), ``test`` (everything test),
    ``partial`` (tiles whose centre lies east of ``test_from_x`` are test, the rest train or val), ``tiles``
    (each tile test with probability ``test_fraction``, else train or val: a geographic three-way split inside
    one map) or ``fixed`` (everything in the split ``fixed``)."""

    mode: str
    test_from_x: float = float("inf")
    fixed: str = TRAIN
    test_fraction: float = 0.0
    tile_m: float | None = None  # this world's tile size (a small map needs smaller tiles); None: the build's

    def __post_init__(self) -> None:
        if self.mode not in SPLIT_MODES:
            raise ValueError(f"split mode must be one of {SPLIT_MODES}, not {self.mode!r}")
        if not 0.0 <= self.test_fraction < 1.0:
            raise ValueError(f"test_fraction must lie in [0, 1), got {self.test_fraction}")
        if self.tile_m is not None and self.tile_m <= 0:
            raise ValueError(f"tile_m must be positive, got {self.tile_m}")


SPLIT_MODES = ("trainval", "test", "partial", "tiles", "fixed")


def _tile_splits(name: str, ij: NDArray[np.int64], centres_x: F64, ws: WorldSplit, cfg: SplitConfig) -> list[str]:
    out = []
    for (i, j), cx in zip(ij, centres_x, strict=True):
        if ws.mode == "fixed":
            out.append(ws.fixed)
        elif ws.mode == "test" or (ws.mode == "partial" and cx >= ws.test_from_x):
            out.append(TEST)
        else:
            # One draw per tile: [0, test_fraction) test, then val_fraction of the rest val (trainval and
            # partial have test_fraction 0, so their tiles split as before).
            u = rng_for(cfg.seed, "split", name, int(i), int(j)).random()
            t = ws.test_fraction if ws.mode == "tiles" else 0.0
            out.append(TEST if u < t else VAL if (u - t) / (1 - t) < cfg.val_fraction else TRAIN)
    return out


def assign_splits(name: str, xy: F64, ws: WorldSplit, cfg: SplitConfig) -> NDArray[np.object_]:
    """Split name per position (world frame), or None where the position is within ``gap_m / 2`` of another
    split's tiles."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    out = np.full(len(xy), None, dtype=object)
    if not len(xy):
        return out
    t = cfg.tile_m if ws.tile_m is None else ws.tile_m
    ij = np.floor(xy / t).astype(np.int64)
    # Every tile within reach of a point's clearance test: the points' tiles and one ring around them.
    near = np.unique(np.concatenate([ij + (di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1)]), axis=0)
    splits = np.asarray(_tile_splits(name, near, (near[:, 0] + 0.5) * t, ws, cfg), dtype=object)
    boxes = shapely.box(near[:, 0] * t, near[:, 1] * t, (near[:, 0] + 1) * t, (near[:, 1] + 1) * t)
    lookup = {(int(i), int(j)): s for (i, j), s in zip(near, splits, strict=True)}
    own = np.array([lookup[(int(i), int(j))] for i, j in ij], dtype=object)
    pts = shapely.points(xy)
    clear = np.full(len(xy), np.inf)
    for s in set(splits.tolist()):
        others = shapely.union_all(boxes[splits != s]) if (splits != s).any() else None
        mine = own == s
        if others is not None and mine.any():
            clear[mine] = shapely.distance(pts[mine], others)
    keep = clear >= cfg.gap_m / 2.0
    out[keep] = own[keep]
    return out
