"""Ground-truth speed per map source: frames per second of ``frame_gt`` from a loaded world.

    PYTHONPATH=. python bench/world_gt.py [--frames 500] [--skip-large]

AV2 logs use their recorded poses (evenly spread over the log); the other worlds use poses sampled along
their lane centerlines. One line per source, then a last JSON line ``{"frames_per_s": {source: f}}``.
Data come from ``PRIORDRIVE_DATA_DIR`` (default ../shared/data).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from model.data_paths import data_dir
from model.worlds.gt import frame_gt
from model.worlds.loader import load_world
from model.worlds.poses import sample_poses


def sources(root: Path, skip_large: bool) -> list[tuple[str, Path, bool]]:
    out = [(f"av2:{d.name[:8]}", d, False) for d in sorted((root / "av2").glob("*-*")) if d.is_dir()]
    out += [(f"av2-forecasting:{d.name[:8]}", d, False) for d in sorted((root / "av2-forecasting").glob("*-*"))
            if d.is_dir()]  # fmt: skip
    out += [(f"lanelet2:{p.stem}", p, False) for p in sorted((root / "lanelet2").rglob("*.osm"))]
    out += [(f"opendrive:{p.stem}", p, False) for p in sorted((root / "opendrive").rglob("*.xodr"))]
    for p in sorted((root / "osm").glob("*.osm.pbf")):
        if skip_large and p.stat().st_size > 1_000_000:
            continue
        out.append((f"osm_synthesized_hd:{p.name.split('.')[0]}", p, True))
    return out


def world_bench_args(description: str, frames: int) -> tuple[argparse.Namespace, Path] | None:
    """``--frames`` and ``--skip-large`` of a per-world benchmark, and the data folder (None: it is missing,
    said on stderr)."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--frames", type=int, default=frames)
    ap.add_argument("--skip-large", action="store_true", help="skip OSM extracts over 1 MB (slow to build)")
    args = ap.parse_args()
    root = data_dir()
    if not root.is_dir():
        print(f"no data folder at {root}", file=sys.stderr)
        return None
    return args, root


def main() -> int:
    got = world_bench_args(__doc__.splitlines()[0], 500)
    if got is None:
        return 2
    args, root = got
    fps: dict[str, float] = {}
    for name, path, synth in sources(root, args.skip_large):
        t0 = time.perf_counter()
        world = load_world(path, synthesize_hd=synth)
        load_s = time.perf_counter() - t0
        traj = world.trajectory
        if traj is not None:
            idx = np.linspace(0, len(traj) - 1, min(args.frames, len(traj))).astype(int)
            poses = [traj.pose(int(i)) for i in idx]
        else:
            poses = sample_poses(world, args.frames, seed=0)
        frame_gt(world, poses[0])  # warm caches
        n_inst = 0
        t0 = time.perf_counter()
        for p in poses:
            n_inst += len(frame_gt(world, p))
        dt = time.perf_counter() - t0
        fps[name] = round(len(poses) / dt, 1)
        print(
            f"{name:32s} {fps[name]:8.1f} frames/s  {1000 * dt / len(poses):6.2f} ms/frame  "
            f"{n_inst / len(poses):5.1f} instances/frame  (load {load_s:.1f} s, {len(poses)} frames)"
        )
    print(json.dumps({"frames_per_s": fps}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
