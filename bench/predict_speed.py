"""Benchmark: mapper inference at batch 1 on this CPU (2 threads), per component and end to end.

    python bench/predict_speed.py [--data DIR] [--frames 60]

Frames come from the test split of a built PriorBench dataset (``--data``; default: the ``small`` build made
into a temporary folder first): real simulated sweeps and the real prior counts of dense urban frames
(HD-EX, SD and up to five local maps, capped at the mapper's 96 vectors). Weights are the shipped ones where
they exist, else a random initialisation of the same configuration (speed does not depend on the values).
Each model's frames are read as its weights take them (HD-EX mode; the build's own local maps: counts, not values,
matter here). Components, as the paper's runtime table: the HD prior's lines joined (``join_hd_prior`` models),
pillarization, BEV encoder, the mirrored views' BEV passes and segmentation (``seg_flip_mean`` models), UVE,
decoder (HPQuery + decoder layers), post-processing (top-k). Median over frames after warm-up. Prints a table;
the last line is one JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from statistics import median
from typing import Any

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from model.mapper.checkpoint import load_mapper  # noqa: E402
from model.mapper.data import priors_of, sweeps_of  # noqa: E402
from model.mapper.experiments import get  # noqa: E402
from model.mapper.model import Mapper, build_mapper, postprocess  # noqa: E402
from model.mapper.train import weights_dataset  # noqa: E402
from model.priorbench.torch_data import Batch, collate  # noqa: E402

COMPONENTS = ("pillarize", "bev_encoder", "flip_views", "uve", "decoder", "postprocess")
ALL = ("hd_join", *COMPONENTS)


def model_for(name: str) -> tuple[Mapper, dict[str, Any], str]:
    try:
        model, meta = load_mapper(name)
        return model, meta, f"shipped weights/{name}"
    except FileNotFoundError:
        exp = get(name)
        meta = {"data": exp.data.to_dict()}
        return build_mapper(exp.model).eval(), meta, f"random init of experiment {name!r} (no shipped weights)"


@torch.no_grad()
def time_frame(model: Mapper, batch: Batch) -> dict[str, float]:
    from model.mapper.bev import pillarize

    t: dict[str, float] = {}
    t0 = time.perf_counter()
    pil = pillarize(sweeps_of(batch), model.cfg)
    t1 = time.perf_counter()
    bev = model.bev(pil)
    t2 = time.perf_counter()
    seg = model.flip_mean_seg(pil, bev) if model.uses_flip_mean else None  # as Mapper.forward
    t3 = time.perf_counter()
    pb = priors_of(batch, model.cfg) if model.cfg.uses_priors else None
    prior = model.encode_priors(pb)
    t4 = time.perf_counter()
    out = model.decode(bev, prior, None if pb is None else pb.xy, seg)
    t5 = time.perf_counter()
    postprocess(out, model.cfg)
    t6 = time.perf_counter()
    marks = (t0, t1, t2, t3, t4, t5, t6)
    for k, a, b in zip(COMPONENTS, marks[:-1], marks[1:], strict=True):
        t[k] = (b - a) * 1e3
    t["total"] = (t6 - t0) * 1e3
    return t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, help="a built PriorBench dataset (default: build 'small' first)")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--warmup", type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(2)
    tmp = None
    data = args.data
    if data is None:
        from model.priorbench.build import build_bench
        from model.priorbench.config import preset

        tmp = tempfile.TemporaryDirectory()
        data = Path(tmp.name) / "small"
        build_bench(preset("small", 0), data)
    rows: dict[str, dict[str, Any]] = {}
    for name in ("baseline", "priordrive"):
        model, meta, source = model_for(name)
        ds = weights_dataset(data, "test", model.cfg.priors, meta, join_hd_lines=False)  # joined below, timed
        n = min(len(ds), args.frames + args.warmup)
        times, vectors = [], []
        for i in range(n):
            item = ds[i]
            t0 = time.perf_counter()
            if model.cfg.join_hd_prior:
                item = dataclasses.replace(item, priors=item.priors.joined_map_lines())
            join_ms = (time.perf_counter() - t0) * 1e3
            batch = collate([item])
            t = time_frame(model, batch)
            t["hd_join"] = join_ms
            t["total"] += join_ms
            if i >= args.warmup:
                times.append(t)
                vectors.append(
                    min(int(batch.priors.mask.sum()), model.cfg.max_prior_vectors) if model.cfg.uses_priors else 0
                )
        rows[name] = {
            "source": source, "frames": len(times),
            "ms": {k: round(median(t[k] for t in times), 2) for k in (*ALL, "total")},
            "prior_vectors_median": median(vectors) if vectors else 0,
        }  # fmt: skip
        rows[name]["fps"] = round(1000.0 / rows[name]["ms"]["total"], 1)
    print(f"mapper inference, batch 1, 2 threads, torch {torch.__version__}, load {os.getloadavg()[0]:.2f}")
    print(f"{'component':<14}" + "".join(f"{n:>14}" for n in rows))
    for k in (*ALL, "total"):
        print(f"{k + ' ms':<14}" + "".join(f"{r['ms'][k]:>14.2f}" for r in rows.values()))
    print(f"{'FPS':<14}" + "".join(f"{r['fps']:>14.1f}" for r in rows.values()))
    print(f"{'prior vectors':<14}" + "".join(f"{r['prior_vectors_median']:>14}" for r in rows.values()))
    for n, r in rows.items():
        print(f"{n}: {r['source']}, {r['frames']} frames of the test split")
    pd = rows["priordrive"]
    print(json.dumps({"fps": pd["fps"], "ms": pd["ms"], "baseline_fps": rows["baseline"]["fps"],
                      "baseline_ms": rows["baseline"]["ms"], "prior_vectors_median": pd["prior_vectors_median"],
                      "threads": 2, "load_avg": round(os.getloadavg()[0], 2)}))  # fmt: skip
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
