"""LiDAR coverage of a PriorBench build: the share of the mapper's 0.5 m pillar cells that hold a return, near
(|x| < 10 m) and far (|x| > 20 m) in the ego window, and the points per frame.

    PYTHONPATH=. python bench/lidar_coverage.py DIR [--every 5]

``DIR``: a built dataset (``priordrive bench build``); every ``--every``-th frame of every split is read. Cells
and the z range are the mapper's (``MapperConfig``: window x [-30, 30], y [-15, 15], 0.5 m, z in [-2.5, 1.5]).
Prints a table per split, then as the last line one JSON object ``{"near": share, "far": share, ...}`` over
all read frames.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from model.mapper.config import MapperConfig
from model.priorbench.loader import BenchDataError, BenchReader

NEAR_M, FAR_M = 10.0, 20.0


def coverage(points: np.ndarray, cfg: MapperConfig) -> tuple[float, float]:
    """(near share, far share) of the pillar cells with at least one return."""
    h, w = cfg.grid_hw
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    ix = np.floor((x + cfg.range_x) / cfg.cell_m).astype(np.int64)
    iy = np.floor((y + cfg.range_y) / cfg.cell_m).astype(np.int64)
    keep = (ix >= 0) & (ix < h) & (iy >= 0) & (iy < w) & (z >= cfg.z_min) & (z <= cfg.z_max)
    hit = np.zeros(h * w, dtype=bool)
    hit[ix[keep] * w + iy[keep]] = True
    cx = np.abs(-cfg.range_x + (np.arange(h) + 0.5) * cfg.cell_m)  # cell centre |x| per row
    near, far = np.repeat(cx < NEAR_M, w), np.repeat(cx > FAR_M, w)
    return float(hit[near].mean()), float(hit[far].mean())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", type=Path)
    ap.add_argument("--every", type=int, default=5, help="read every n-th frame of each split")
    args = ap.parse_args()
    try:
        reader = BenchReader(args.dir)
    except BenchDataError as exc:
        print(exc, file=sys.stderr)
        return 2
    cfg = MapperConfig()
    sensor = reader.manifest.get("sensor", {"name": "hdl32 (format 1)", "beams": 32, "sweeps_accumulated": 1})
    print(f"{args.dir}: sensor {sensor['name']}, {sensor['beams']} beams, {sensor['sweeps_accumulated']} sweep(s)")
    print(f"{'split':8s} {'frames':>6s} {'near %':>7s} {'far %':>6s} {'points':>8s}")
    rows: dict[str, dict[str, float]] = {}
    allv: list[tuple[float, float, int]] = []
    for split in reader.splits:
        vals = []
        for fid in reader.frame_ids(split)[:: args.every]:
            pts = reader.frame(int(fid)).sweep
            vals.append((*coverage(pts, cfg), len(pts)))
        a = np.array(vals)
        rows[split] = {"frames": len(a), "near": round(float(a[:, 0].mean()), 4), "far": round(float(a[:, 1].mean()), 4),
                       "points": round(float(a[:, 2].mean()))}  # fmt: skip
        allv += vals
        print(f"{split:8s} {len(a):6d} {100 * a[:, 0].mean():7.1f} {100 * a[:, 1].mean():6.1f} {a[:, 2].mean():8.0f}")
    a = np.array(allv)
    print(f"{'all':8s} {len(a):6d} {100 * a[:, 0].mean():7.1f} {100 * a[:, 1].mean():6.1f} {a[:, 2].mean():8.0f}")
    summary = {"near": round(float(a[:, 0].mean()), 4), "far": round(float(a[:, 1].mean()), 4),
               "points_per_frame": round(float(a[:, 2].mean())), "frames": len(a), "per_split": rows,
               "sensor": sensor}  # fmt: skip
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
