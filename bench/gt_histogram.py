"""GT elements per frame of a built PriorBench dataset, per split, side by side (docs/priorbench.md).

    PYTHONPATH=. python bench/gt_histogram.py DIR [--png docs/img/gt_per_frame.png]

A table (frames, median, mean, p90, max per split; then per world of each split) and, as the last line, one
JSON object ``{"splits": {split: {...}}, "worlds": {split: {world: {...}}}}``; ``--png`` draws the three
histograms side by side.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from model.priorbench.loader import BenchDataError, BenchReader


def _summary(counts: list[int]) -> dict[str, Any]:
    c = np.asarray(counts, dtype=np.float64)
    if not len(c):
        return {"frames": 0}
    return {"frames": len(c), "median": float(np.median(c)), "mean": round(float(c.mean()), 2),
            "p90": float(np.percentile(c, 90)), "max": int(c.max())}  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path)
    ap.add_argument("--png", type=Path, default=None)
    args = ap.parse_args()
    try:
        reader = BenchReader(args.root)
    except BenchDataError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    trips = reader.manifest["trips"]
    per_split: dict[str, list[int]] = {}
    per_world: dict[str, dict[str, list[int]]] = {}
    for split in reader.splits:
        for fid in reader.frame_ids(split):
            n = len(reader.gt_labels(int(fid)))
            per_split.setdefault(split, []).append(n)
            world = trips[reader.meta(int(fid))[2]]["world"]
            per_world.setdefault(split, {}).setdefault(world, []).append(n)
    splits = {s: _summary(c) for s, c in per_split.items()}
    worlds = {s: {w: _summary(c) for w, c in sorted(ws.items())} for s, ws in per_world.items()}
    print(f"{'split / world':44s} {'frames':>7s} {'median':>7s} {'mean':>7s} {'p90':>6s} {'max':>5s}")
    for s, v in splits.items():
        print(f"{s:44s} {v['frames']:7d} {v['median']:7.1f} {v['mean']:7.2f} {v['p90']:6.1f} {v['max']:5d}")
        for w, u in worlds[s].items():
            print(f"  {w:42s} {u['frames']:7d} {u['median']:7.1f} {u['mean']:7.2f} {u['p90']:6.1f} {u['max']:5d}")
    if args.png is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        top = max((max(c) for c in per_split.values() if c), default=1)
        bins = np.arange(0, top + 2) - 0.5
        fig, axes = plt.subplots(1, len(per_split), figsize=(4 * len(per_split), 3), sharex=True)
        for ax, (s, c) in zip(np.atleast_1d(axes), per_split.items(), strict=True):
            ax.hist(c, bins=bins, color="tab:blue")
            ax.set_title(f"{s}: {len(c)} frames, median {np.median(c):.0f}")
            ax.set_xlabel("GT elements per frame")
        np.atleast_1d(axes)[0].set_ylabel("frames")
        fig.tight_layout()
        args.png.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.png, dpi=90)
    print(json.dumps({"splits": splits, "worlds": worlds}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
