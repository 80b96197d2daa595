"""LiDAR simulator speed: milliseconds per sweep of ``simulate_sweep`` on real worlds, per weather mode.

    PYTHONPATH=. python bench/lidar_speed.py [--sweeps 200] [--warmup 10] [--sources av2,lanelet2]

``av2``: the AV2 log with tracked cuboids (adcf7d18), its recorded poses spread over the log and the real
occluders of each pose's nearest annotated sweep. ``lanelet2``: the Karlsruhe map, poses sampled along its
lane centerlines, occluders sampled along the lanes (their sampling is timed separately, ``occ ms``).
Pure numpy (no torch), single process. Prints a table, then as the last line one JSON object
``{"ms_per_sweep": median ms of the first source in clear weather, "points": its mean points, ...}``.
Data come from ``PRIORDRIVE_DATA_DIR`` (default ../shared/data).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from model.data_paths import data_dir
from model.geometry.frames import Pose
from model.priorbench.lidar import simulate_sweep
from model.priorbench.lidar_config import WEATHER_MODES, LidarConfig
from model.priorbench.occluders import Occluders, frame_occluders, load_av2_tracks
from model.worlds.loader import load_world
from model.worlds.poses import sample_poses
from model.worlds.world import MapWorld

AV2_TRACKED = "av2/adcf7d18-0510-35b0-a2fa-b4cea13a6d76"
LANELET2 = "lanelet2/mapping_example.osm"


def _frames(name: str, root: Path, n: int) -> tuple[MapWorld, list[tuple[Pose, Occluders]], float]:
    """The world, (pose, occluders) per sweep, and the mean ms to get one frame's occluders."""
    rng = np.random.default_rng(0)
    if name == "av2":
        world = load_world(root / AV2_TRACKED)
        tracks = load_av2_tracks(root / AV2_TRACKED, world)
        traj = world.trajectory
        assert traj is not None and tracks is not None
        idx = np.linspace(0, len(traj) - 1, n).astype(int)
        poses = [traj.pose(int(i)) for i in idx]
        stamps = [int(traj.timestamps_ns[i]) for i in idx]
    elif name == "lanelet2":
        world = load_world(root / LANELET2)
        tracks, poses, stamps = None, sample_poses(world, n, seed=0), [0] * n
    else:
        raise SystemExit(f"unknown source {name!r} (av2, lanelet2)")
    t0 = time.perf_counter()
    occ = [frame_occluders(world, p, rng, tracks, s if tracks else None) for p, s in zip(poses, stamps, strict=True)]
    occ_ms = 1000 * (time.perf_counter() - t0) / n
    return world, list(zip(poses, occ, strict=True)), occ_ms


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sweeps", type=int, default=200, help="timed sweeps per source and weather mode")
    ap.add_argument("--warmup", type=int, default=10)
    ap.add_argument("--sources", default="av2,lanelet2")
    args = ap.parse_args()
    root = data_dir()
    if not root.is_dir():
        print(f"no data folder at {root}", file=sys.stderr)
        return 2
    load0 = os.getloadavg()[0]
    print(f"{'source':10s} {'weather':8s} {'median ms':>10s} {'p90 ms':>8s} {'points':>8s} {'occ ms':>7s}")
    rows: dict[str, dict[str, dict[str, float]]] = {}
    for name in args.sources.split(","):
        world, frames, occ_ms = _frames(name, root, args.sweeps)
        rows[name] = {}
        for weather in WEATHER_MODES:
            cfg = LidarConfig(weather=weather)
            for k in range(args.warmup):  # world tables, ray directions, allocator
                simulate_sweep(world, frames[k % len(frames)][0], frames[k % len(frames)][1], cfg, k)
            ms, pts = [], []
            for k, (pose, occ) in enumerate(frames):
                t0 = time.perf_counter()
                p = simulate_sweep(world, pose, occ, cfg, k)
                ms.append(1000 * (time.perf_counter() - t0))
                pts.append(len(p))
            med, p90 = float(np.median(ms)), float(np.percentile(ms, 90))
            rows[name][weather] = {"median_ms": round(med, 2), "p90_ms": round(p90, 2), "points": round(np.mean(pts))}
            print(f"{name:10s} {weather:8s} {med:10.2f} {p90:8.2f} {np.mean(pts):8.0f} {occ_ms:7.2f}")
    load1 = os.getloadavg()[0]
    print(f"load average (1 min) {load0:.2f} before, {load1:.2f} after, on {os.cpu_count()} cores")
    first = rows[args.sources.split(",")[0]]["clear"]
    summary = {
        "ms_per_sweep": first["median_ms"],
        "points": first["points"],
        "p90_ms": first["p90_ms"],
        "per_source": rows,
        "load_avg": [round(load0, 2), round(load1, 2)],
    }
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
