"""UVE inference speed: efficient encoder vs the dense-mask version of the same maths (same weights).

128 vectors x 20 points, batch 1 and 16, ``torch.set_num_threads(2)``, CPU, eval mode, ``torch.inference_mode``.
Median of many timed runs after warm-up. Prints a table, then as the very last line one JSON object.

    PYTHONPATH=. python bench/uve_speed.py [--runs 50] [--dense-runs 15] [--batch16-runs 10]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from collections.abc import Callable
from functools import partial

import numpy as np
import torch

from model.uve.config import UVEConfig
from model.uve.model import UVEOutput, build
from model.uve.packing import PriorBatch, PriorVector, pack_priors
from model.uve.reference import dense_forward

THREADS = 2
NUM_VECTORS = 128
BATCHES = (1, 16)
WARMUP = 5
CLASSES = ("ped_crossing", "divider", "boundary", "centerline")


def make_batch(cfg: UVEConfig, batch: int, seed: int = 0) -> PriorBatch:
    rng = np.random.default_rng(seed)
    maps = []
    for _ in range(batch):
        vecs = []
        for i in range(NUM_VECTORS):
            start = rng.uniform(-1, 1, 2) * (cfg.range_x, cfg.range_y)
            pts = start + np.cumsum(rng.normal(0, 1.5, (int(rng.integers(2, 40)), 2)), axis=0)
            vecs.append(PriorVector(pts, CLASSES[i % len(CLASSES)], layer="hd"))
        maps.append(vecs)
    return pack_priors(maps, cfg)


def median_ms(fn: Callable[[], object], runs: int, warmup: int = WARMUP) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=50, help="timed runs of the efficient encoder at batch 1")
    ap.add_argument("--dense-runs", type=int, default=15, help="timed runs of the dense version at batch 1")
    ap.add_argument("--batch16-runs", type=int, default=10, help="timed runs at batch 16 (each version)")
    ap.add_argument("--no-dense-batch16", action="store_true", help="skip the dense batch-16 run (~2 GB)")
    args = ap.parse_args()

    torch.set_num_threads(THREADS)
    torch.manual_seed(0)
    cfg = UVEConfig()
    model = build(cfg).eval()
    rows: list[tuple[str, int, float]] = []
    res: dict[str, object] = {}
    with torch.inference_mode():
        for b in BATCHES:
            batch = make_batch(cfg, b)
            eff: UVEOutput = model(batch)
            dense_wanted = b == 1 or not args.no_dense_batch16
            if dense_wanted:
                ref = dense_forward(model, batch)
                err = max(
                    (eff.instance - ref.instance).abs().max().item(), (eff.points - ref.points).abs().max().item()
                )
                assert err < 1e-4, f"efficient and dense outputs differ by {err}"
                res[f"max_abs_diff_batch{b}"] = err
            runs = args.runs if b == 1 else args.batch16_runs
            dense_runs = args.dense_runs if b == 1 else max(3, args.batch16_runs // 3)
            t_eff = median_ms(partial(model, batch), runs)
            rows.append(("efficient", b, t_eff))
            res[f"batch{b}_ms"] = round(t_eff, 2)
            if b == 1:  # where the time goes
                x = model.embed(batch)
                stages = {
                    "embed": partial(model.embed, batch),
                    "intra (M layers)": partial(model.encode_intra, x),
                    "inter (N layers)": partial(model.encode_inter, x, batch.vec_mask),
                }
                for name, fn in stages.items():
                    t = median_ms(fn, max(5, runs // 2))
                    rows.append((f"  {name}", b, t))
                    res[f"stage_{name.split()[0]}_ms"] = round(t, 2)
            if dense_wanted:
                t_dense = median_ms(partial(dense_forward, model, batch), dense_runs, warmup=2)
                rows.append(("dense-mask", b, t_dense))
                res[f"dense_batch{b}_ms"] = round(t_dense, 2)
                res[f"speedup_batch{b}"] = round(t_dense / t_eff, 2)
    res["speedup"] = res["speedup_batch1"]
    res.update(
        vectors=NUM_VECTORS,
        points=cfg.num_points,
        tokens_per_sample=NUM_VECTORS * (cfg.num_points + 1),
        threads=THREADS,
        torch=torch.__version__,
        cpu=platform.processor() or platform.machine(),
        params=sum(p.numel() for p in model.parameters()),
    )

    print(
        f"UVE speed, {NUM_VECTORS} vectors x {cfg.num_points} points, D={cfg.dim}, "
        f"M={cfg.intra_layers}, N={cfg.inter_layers}, {THREADS} threads, torch {torch.__version__}"
    )
    print(f"{'encoder':<18} {'batch':>5} {'median ms':>10} {'ms/sample':>10}")
    for name, b, t in rows:
        print(f"{name:<18} {b:>5} {t:>10.2f} {t / b:>10.2f}")
    print(
        f"speedup (dense / efficient): batch 1 {res['speedup_batch1']}x"
        + (f", batch 16 {res['speedup_batch16']}x" if "speedup_batch16" in res else "")
    )
    print(json.dumps(res))


if __name__ == "__main__":
    main()
