"""UVE inference speed: efficient encoder vs the dense-mask version of the same maths (same weights).

128 vectors x 20 points, batch 1 and 16, ``torch.set_num_threads(2)``, CPU, eval mode, ``torch.inference_mode``.
Medians of many timed runs after warm-up; the versions are timed in alternating rounds (at batch 1: 10 efficient
runs, 4 dense-mask runs, 2 runs of the dense version with explicit BERT-style attention) so that all see the same
load on a shared machine. ``speedup`` is dense-mask (SDPA with a dense mask) over efficient.

Roofline: the matmul FLOPs of both versions are counted (``matmul_flops``) and this machine's matmul rate is
measured on the encoder's own GEMM shapes (and one large square one); FLOPs / best rate is the time the encoder
would take if every FLOP ran at that rate and softmax, LayerNorm and GELU were free: a lower bound on batch 1.
The dense / efficient FLOP ratio is the speed-up the two would show at equal FLOP rates.
Prints a table, then as the very last line one JSON object.

    PYTHONPATH=. python bench/uve_speed.py [--rounds 5] [--rounds16 3] [--no-dense-batch16]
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
from model.uve.model import UVEOutput, build_uve
from model.uve.packing import PriorBatch, PriorVector, pack_maps
from model.uve.reference import dense_forward, matmul_flops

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
    return pack_maps(maps, cfg)


def _time_ms(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) * 1e3


def median_ms(fn: Callable[[], object], runs: int, warmup: int = WARMUP) -> float:
    for _ in range(warmup):
        fn()
    return statistics.median(_time_ms(fn) for _ in range(runs))


def rounds_ms(fns: dict[str, tuple[Callable[[], object], int]], rounds: int) -> dict[str, list[float]]:
    """Alternating rounds: each round times every function its number of times, in order, so that all versions
    see the same load (the machine is shared). The first function also gets one untimed call per round: right
    after a dense call its caches are cold."""
    first = next(iter(fns.values()))[0]
    for _ in range(WARMUP):
        first()
    for fn, _ in fns.values():
        fn()
    out: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(rounds):
        first()
        for name, (fn, runs) in fns.items():
            out[name] += [_time_ms(fn) for _ in range(runs)]
    return out


def matmul_rates(cfg: UVEConfig, tokens: int) -> dict[str, float]:
    """GFLOP/s of x @ W for the encoder's linear shapes at ``tokens`` rows and of a 2048^3 product."""
    f = cfg.ffn_mult * cfg.dim
    shapes = {
        f"{tokens}x{cfg.dim}@{cfg.dim}x{3 * cfg.dim} (qkv)": (tokens, cfg.dim, 3 * cfg.dim),
        f"{tokens}x{cfg.dim}@{cfg.dim}x{f} (ffn in)": (tokens, cfg.dim, f),
        f"{tokens}x{f}@{f}x{cfg.dim} (ffn out)": (tokens, f, cfg.dim),
        "2048x2048@2048x2048": (2048, 2048, 2048),
    }
    out = {}
    gen = torch.Generator().manual_seed(0)
    for name, (m, k, n) in shapes.items():
        a, w = torch.randn(m, k, generator=gen), torch.randn(k, n, generator=gen)
        out[name] = 2 * m * k * n / median_ms(partial(torch.matmul, a, w), 20) / 1e6
    return out


def sdpa_rate(cfg: UVEConfig, tokens: int) -> float:
    """GFLOP/s of one inter-layer attention call (SDPA), counted as its QK^T and AV products."""
    q = torch.randn(1, cfg.heads, tokens, cfg.dim // cfg.heads, generator=torch.Generator().manual_seed(0))
    sdpa = partial(torch.nn.functional.scaled_dot_product_attention, q, q, q)
    return 4 * tokens * tokens * cfg.dim / median_ms(sdpa, 20) / 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5, help="rounds at batch 1 (10 efficient, 4 + 2 dense runs each)")
    ap.add_argument("--rounds16", type=int, default=3, help="rounds at batch 16 (3 efficient + 2 dense runs each)")
    ap.add_argument("--no-dense-batch16", action="store_true", help="skip the dense batch-16 run (~2 GB)")
    args = ap.parse_args()

    torch.set_num_threads(THREADS)
    torch.manual_seed(0)
    cfg = UVEConfig()
    model = build_uve(cfg).eval()
    rows: list[tuple[str, int, float, int]] = []
    res: dict[str, object] = {}
    tokens = NUM_VECTORS * (cfg.num_points + 1)
    with torch.inference_mode():
        for b in BATCHES:
            batch = make_batch(cfg, b)
            eff: UVEOutput = model(batch)
            dense_wanted = b == 1 or not args.no_dense_batch16
            if dense_wanted:
                refs = [dense_forward(model, batch)] + ([dense_forward(model, batch, explicit=True)] if b == 1 else [])
                err = max(
                    max((eff.instance - r.instance).abs().max().item(), (eff.points - r.points).abs().max().item())
                    for r in refs
                )
                assert err < 1e-4, f"efficient and dense outputs differ by {err}"
                res[f"max_abs_diff_batch{b}"] = err
            fns: dict[str, tuple[Callable[[], object], int]] = {
                "efficient": (partial(model, batch), 10 if b == 1 else 3)
            }
            if dense_wanted:
                fns["dense-mask"] = (partial(dense_forward, model, batch), 4 if b == 1 else 2)
            if b == 1:  # the classic BERT attention (explicit softmax), for context only
                fns["dense-explicit"] = (partial(dense_forward, model, batch, explicit=True), 2)
            times = rounds_ms(fns, args.rounds if b == 1 else args.rounds16)
            med = {name: statistics.median(t) for name, t in times.items()}
            for name, ts in times.items():
                rows.append((name, b, med[name], len(ts)))
            res[f"batch{b}_ms"] = round(med["efficient"], 2)
            if b == 1:
                batch1, batch1_med = batch, med
            if dense_wanted:
                res[f"dense_batch{b}_ms"] = round(med["dense-mask"], 2)
                res[f"speedup_batch{b}"] = round(med["dense-mask"] / med["efficient"], 2)
            if "dense-explicit" in med:
                res[f"dense_explicit_batch{b}_ms"] = round(med["dense-explicit"], 2)
            if b == 1:  # where the time goes
                x = model.embed(batch)
                stages = {
                    "embed": partial(model.embed, batch),
                    "intra (M layers)": partial(model.encode_intra, x),
                    "inter (N layers)": partial(model.encode_inter, x, batch.vec_mask),
                }
                for name, fn in stages.items():
                    t = median_ms(fn, 30)
                    rows.append((f"  {name}", b, t, 30))
                    res[f"stage_{name.split()[0]}_ms"] = round(t, 2)
    res["speedup"] = res["speedup_batch1"]

    # Roofline at batch 1.
    flops, dense_flops = matmul_flops(model, batch1), matmul_flops(model, batch1, dense=True)
    rates = matmul_rates(cfg, tokens)
    peak = max(rates.values())
    attention = sdpa_rate(cfg, tokens)
    bound_ms = flops / peak / 1e6
    res.update(
        gflop_per_sample=round(flops / 1e9, 3),
        dense_gflop_per_sample=round(dense_flops / 1e9, 3),
        flop_ratio=round(dense_flops / flops, 2),
        matmul_peak_gflops=round(peak, 1),
        sdpa_gflops=round(attention, 1),
        lower_bound_batch1_ms=round(bound_ms, 2),
        efficient_gflops=round(flops / batch1_med["efficient"] / 1e6, 1),
        dense_gflops=round(dense_flops / batch1_med["dense-mask"] / 1e6, 1),
        gflops_needed_for_10ms=round(flops / 10 / 1e6, 1),
    )
    res.update(
        vectors=NUM_VECTORS,
        points=cfg.num_points,
        tokens_per_sample=tokens,
        threads=THREADS,
        torch=torch.__version__,
        cpu=platform.processor() or platform.machine(),
        params=sum(p.numel() for p in model.parameters()),
    )

    print(
        f"UVE speed, {NUM_VECTORS} vectors x {cfg.num_points} points, D={cfg.dim}, "
        f"M={cfg.intra_layers}, N={cfg.inter_layers}, {THREADS} threads, torch {torch.__version__}"
    )
    print(f"{'encoder':<18} {'batch':>5} {'median ms':>10} {'ms/sample':>10} {'runs':>5}")
    for name, b, t, n in rows:
        print(f"{name:<18} {b:>5} {t:>10.2f} {t / b:>10.2f} {n:>5}")
    print(
        f"speedup (dense / efficient): batch 1 {res['speedup_batch1']}x"
        + (f", batch 16 {res['speedup_batch16']}x" if "speedup_batch16" in res else "")
    )
    print()
    print("roofline at batch 1 (matmul FLOPs; softmax, LayerNorm, GELU not counted)")
    print(f"{'matmul rate':<40} {'GFLOP/s':>8}")
    for name, r in rates.items():
        print(f"{name:<40} {r:>8.1f}")
    print(f"{f'sdpa (1, {cfg.heads}, {tokens}, {cfg.dim // cfg.heads})':<40} {attention:>8.1f}")
    print(
        f"efficient {res['gflop_per_sample']} GFLOP at {res['efficient_gflops']} GFLOP/s; "
        f"dense-mask {res['dense_gflop_per_sample']} GFLOP at {res['dense_gflops']} GFLOP/s (ratio {res['flop_ratio']}x)"
    )
    print(
        f"lower bound at the best rate ({res['matmul_peak_gflops']} GFLOP/s): {res['lower_bound_batch1_ms']} ms; "
        f"10 ms needs {res['gflops_needed_for_10ms']} GFLOP/s"
    )
    print(json.dumps(res))


if __name__ == "__main__":
    main()
