"""LiDAR simulator speed: milliseconds per accumulated frame (``simulate_frame``: the sensor's last
``LidarConfig.sweeps`` sweeps, carried into the frame's ego frame and voxel-downsampled) on real worlds, per
weather mode.

    PYTHONPATH=. python bench/lidar_speed.py [--frames 200] [--warmup 10] [--sources av2,lanelet2] [--sensor av2]
        [--default-malloc]

``av2``: the AV2 log with tracked cuboids (adcf7d18), its recorded poses replayed at 10 Hz, frames spread over
the log, each sweep with the real occluders of its own time. ``lanelet2``: the Karlsruhe map, frames of
synthesized trips along its lane centerlines, occluders sampled along the lanes and moved along their headings
between sweeps (their sampling is timed separately, ``occ ms``). ``--sensor hdl32``: the single 32-beam unit,
one sweep a frame (format version 1). ``cpu ms``: the median process CPU time per frame (on a shared machine
the wall time also holds the time other work took the core). Pure numpy (no torch), single process, with glibc's
malloc set to keep freed memory as the build sets it (``model.priorbench.malloc.keep_freed_memory``;
``--default-malloc``: glibc's defaults, under which the time depends on the heap's layout). Prints a table,
then as the last line one JSON object ``{"ms_per_frame": median ms of the first source in clear weather,
"points": its mean points, "sweeps": sweeps per frame, "malloc": "kept" or "default", ...}``. Data come from
``PRIORDRIVE_DATA_DIR`` (default ../shared/data).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from model.data_paths import data_dir
from model.priorbench.lidar import SweepAt, accumulation_poses, simulate_frame
from model.priorbench.lidar_config import WEATHER_MODES, LidarConfig, lidar_preset
from model.priorbench.malloc import keep_freed_memory
from model.priorbench.occluders import load_av2_tracks, sample_occluders
from model.priorbench.trips import TripConfig, make_trips, replay_trip
from model.worlds.loader import load_world
from model.worlds.world import MapWorld

AV2_TRACKED = "av2/adcf7d18-0510-35b0-a2fa-b4cea13a6d76"
LANELET2 = "lanelet2/mapping_example.osm"


def _frames(name: str, root: Path, n: int, cfg: LidarConfig) -> tuple[MapWorld, list[list[SweepAt]], float]:
    """The world, the sweeps of each of ``n`` frames, and the mean ms to get one frame's occluders."""
    rng = np.random.default_rng(0)
    frames: list[list[SweepAt]] = []
    t0 = time.perf_counter()
    if name == "av2":
        world = load_world(root / AV2_TRACKED)
        tracks = load_av2_tracks(root / AV2_TRACKED, world)
        trip = replay_trip(world, TripConfig(replay_rate_hz=cfg.rate_hz))
        assert tracks is not None and trip is not None
        t0 = time.perf_counter()
        for i in np.linspace(0, len(trip) - 1, n).astype(int):
            poses = accumulation_poses(trip.times_s, trip.x, trip.y, trip.yaw_world, int(i), cfg)
            stamp = int(trip.timestamps_ns[i])
            frames.append([SweepAt(f, lag, tracks.at(stamp - round(lag * 1e9))) for f, lag in poses])
    elif name == "lanelet2":
        world = load_world(root / LANELET2)
        trips = make_trips(world, TripConfig(num_routes=8, trips_per_route=1, replay_log=False))
        picks = [(t, i) for t in trips for i in range(len(t))]
        t0 = time.perf_counter()
        for k in np.linspace(0, len(picks) - 1, n).astype(int):
            trip, i = picks[k]
            occ = sample_occluders(world, trip.world_pose(i), rng)
            poses = accumulation_poses(trip.times_s, trip.x, trip.y, trip.yaw_world, i, cfg)
            frames.append([SweepAt(f, lag, occ.moved(-lag)) for f, lag in poses])
    else:
        raise SystemExit(f"unknown source {name!r} (av2, lanelet2)")
    occ_ms = 1000 * (time.perf_counter() - t0) / n
    return world, frames, occ_ms


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200, help="timed frames per source and weather mode")
    ap.add_argument("--warmup", type=int, default=10)
    ap.add_argument("--sources", default="av2,lanelet2")
    ap.add_argument("--sensor", default="av2", help="LiDAR preset: av2 (default) or hdl32")
    ap.add_argument("--default-malloc", action="store_true", help="glibc's malloc defaults, not the build's setting")
    args = ap.parse_args()
    malloc = "default" if args.default_malloc or not keep_freed_memory() else "kept"
    root = data_dir()
    if not root.is_dir():
        print(f"no data folder at {root}", file=sys.stderr)
        return 2
    base = lidar_preset(args.sensor)
    load0 = os.getloadavg()[0]
    print(f"sensor {base.name}: {base.num_units} x {base.beams_per_unit} beams, {base.azimuth_steps} columns, "
          f"{base.sweeps} sweep(s) a frame at {base.rate_hz:g} Hz, voxel {base.voxel_m:g} m, malloc {malloc}")  # fmt: skip
    print(
        f"{'source':10s} {'weather':8s} {'median ms':>10s} {'p90 ms':>8s} {'cpu ms':>7s} {'points':>8s} {'sweeps':>6s} "
        f"{'occ ms':>7s}"
    )
    rows: dict[str, dict[str, dict[str, float]]] = {}
    for name in args.sources.split(","):
        world, frames, occ_ms = _frames(name, root, args.frames, base)
        rows[name] = {}
        for weather in WEATHER_MODES:
            cfg = replace(base, weather=weather)
            for k in range(args.warmup):  # world tables, ray directions, allocator
                simulate_frame(world, frames[k % len(frames)], cfg, k)
            ms, cpu, pts = [], [], []
            for k, sweeps in enumerate(frames):
                t0, c0 = time.perf_counter(), time.process_time()
                p = simulate_frame(world, sweeps, cfg, k)
                ms.append(1000 * (time.perf_counter() - t0))
                cpu.append(1000 * (time.process_time() - c0))
                pts.append(len(p.points))
            med, p90 = float(np.median(ms)), float(np.percentile(ms, 90))
            n_sw = float(np.mean([len(f) for f in frames]))
            c_med = float(np.median(cpu))
            rows[name][weather] = {"median_ms": round(med, 2), "p90_ms": round(p90, 2), "cpu_median_ms": round(c_med, 2),
                                   "points": round(np.mean(pts)), "sweeps": round(n_sw, 2)}  # fmt: skip
            print(f"{name:10s} {weather:8s} {med:10.2f} {p90:8.2f} {c_med:7.2f} {np.mean(pts):8.0f} {n_sw:6.2f} "
                  f"{occ_ms:7.2f}")  # fmt: skip
    load1 = os.getloadavg()[0]
    print(f"load average (1 min) {load0:.2f} before, {load1:.2f} after, on {os.cpu_count()} cores")
    first = rows[args.sources.split(",")[0]]["clear"]
    summary = {
        "ms_per_frame": first["median_ms"],
        "points": first["points"],
        "p90_ms": first["p90_ms"],
        "cpu_median_ms": first["cpu_median_ms"],
        "sweeps": base.sweeps,
        "malloc": malloc,
        "sensor": base.manifest(),
        "per_source": rows,
        "load_avg": [round(load0, 2), round(load1, 2)],
    }
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
