"""Poses for worlds without a recorded trajectory: points along lane (or road) centerlines, facing along."""

from __future__ import annotations

import numpy as np

from model.conventions import CENTERLINE, LAYER_HD, LAYER_SD
from model.geometry.frames import GeoPose
from model.worlds.world import MapWorld


def sample_poses(world: MapWorld, n: int, seed: int = 0) -> list[GeoPose]:
    """``n`` poses at random arc positions of the HD lane centerlines (SD centerlines if there are none),
    length-weighted, heading along the line (a recorded trajectory, where the world has one, is better)."""
    lines = [e.xy for e in world.of(LAYER_HD, CENTERLINE)] or [e.xy for e in world.of(LAYER_SD, CENTERLINE)]
    lines = [xy for xy in lines if len(xy) >= 2]
    if not lines:
        raise ValueError(f"{world.meta.name}: no centerlines to place poses on")
    seg_a = np.concatenate([xy[:-1] for xy in lines])
    seg_b = np.concatenate([xy[1:] for xy in lines])
    seg_len = np.linalg.norm(seg_b - seg_a, axis=1)
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(seg_len), size=n, p=seg_len / seg_len.sum())
    t = rng.random(n)
    pos = seg_a[pick] + (seg_b[pick] - seg_a[pick]) * t[:, None]
    d = seg_b[pick] - seg_a[pick]
    heading = np.arctan2(d[:, 1], d[:, 0])
    return [world.world_to_pose(float(p[0]), float(p[1]), float(h)) for p, h in zip(pos, heading, strict=True)]
