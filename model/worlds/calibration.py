"""What a world looks like from the car, for calibrating the OSM synthesizer against real HD maps
(``bench/synth_calibration.py``, docs/worlds.md "Calibration").

Three figures per world, each measured the same way on every source:
- GT elements per frame: ``frame_gt`` at poses along the lane centerlines (or the world's trajectory);
- lane width: twice the distance from points along the lane centerlines to the nearest divider or boundary
  (unpainted lane borders are no divider, so a lane between two unpainted borders reads wider: this is the
  width a LiDAR mapper sees between painted lines and kerbs);
- ped crossings per km of lane centerline.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely

from model.conventions import BOUNDARY, CENTERLINE, DIVIDER, LAYER_HD, PED_CROSSING
from model.geometry.resample import resample_polyline
from model.worlds.gt import frame_gt
from model.worlds.poses import sample_poses
from model.worlds.world import MapWorld

WIDTH_SAMPLE_STEP_M = 5.0  # points along each lane centerline where the lane width is read
MAX_HALF_WIDTH_M = 6.0  # a nearest line farther than this is no lane border (an open area, a map edge)


@dataclass(frozen=True)
class WorldProfile:
    name: str
    frames: int
    elements_per_frame: list[int]
    lane_width_m: list[float]
    crossings: int
    lane_km: float

    @property
    def crossings_per_km(self) -> float:
        return self.crossings / self.lane_km if self.lane_km > 0 else 0.0

    def summary(self) -> dict[str, Any]:
        e = np.asarray(self.elements_per_frame, dtype=np.float64)
        w = np.asarray(self.lane_width_m, dtype=np.float64)
        return {
            "frames": self.frames,
            "elements_median": float(np.median(e)) if len(e) else 0.0,
            "elements_mean": round(float(e.mean()), 2) if len(e) else 0.0,
            "elements_p90": float(np.percentile(e, 90)) if len(e) else 0.0,
            "lane_width_median_m": round(float(np.median(w)), 2) if len(w) else 0.0,
            "lane_width_p10_p90_m": [round(float(v), 2) for v in np.percentile(w, [10, 90])] if len(w) else [],
            "crossings_per_km": round(self.crossings_per_km, 2),
            "lane_km": round(self.lane_km, 2),
        }


def _lane_widths(world: MapWorld) -> list[float]:
    borders = [e.xy for e in world.elements if e.layer == LAYER_HD and e.cls in (DIVIDER, BOUNDARY) and len(e.xy) >= 2]
    lanes = [e.xy for e in world.of(LAYER_HD, CENTERLINE) if len(e.xy) >= 2]
    if not borders or not lanes:
        return []
    tree = shapely.STRtree([shapely.LineString(b) for b in borders])
    pts = []
    for xy in lanes:
        length = float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())
        n = max(2, int(length // WIDTH_SAMPLE_STEP_M) + 1)
        pts.append(resample_polyline(xy, n)[1:-1])  # lane ends sit in junctions: no border there
    flat = shapely.points(np.concatenate(pts)) if pts else shapely.points(np.zeros((0, 2)))
    if not len(flat):
        return []
    _, dist = tree.query_nearest(flat, max_distance=MAX_HALF_WIDTH_M, return_distance=True, all_matches=False)
    return [float(2 * d) for d in dist]


def world_profile(world: MapWorld, frames: int = 200, seed: int = 0) -> WorldProfile:
    """The three figures of ``world`` over ``frames`` poses (its trajectory, evenly spread, if it has one)."""
    traj = world.trajectory
    if traj is not None and len(traj) >= frames:
        idx = np.linspace(0, len(traj) - 1, frames).astype(int)
        poses = [traj.pose(int(i)) for i in idx]
    else:
        poses = sample_poses(world, frames, seed)
    counts = [len(frame_gt(world, p)) for p in poses]
    lane_m = sum(e.length_m for e in world.of(LAYER_HD, CENTERLINE))
    return WorldProfile(world.meta.name, len(poses), counts, _lane_widths(world),
                        len(world.of(LAYER_HD, PED_CROSSING)), lane_m / 1000.0)  # fmt: skip
