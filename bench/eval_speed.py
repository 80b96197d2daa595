"""Speed of the Chamfer-AP evaluator on a seeded synthetic validation-sized set.

    PYTHONPATH=. python bench/eval_speed.py [--samples 1500] [--seed 0] [--repeat 3]

Times (median of --repeat runs) the in-memory call training uses (one process, and one per core) and the
whole ``priordrive eval`` path (read the gzipped JSON files, validate, evaluate). Prints a table, then as
its very last line one JSON object ``{"samples": n, "seconds": t}`` where t is the file path's median.
"""

from __future__ import annotations

import gzip
import json
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from model.evaluation import Sample, evaluate, evaluate_checked
from model.evaluation.evaluator import EvalResult
from model.evaluation.io import load_samples
from model.evaluation.synthetic import synthetic_set


def _write(path: Path, samples: list[Sample], is_pred: bool) -> None:
    key = "predictions" if is_pred else "elements"
    rows = []
    for s in samples:
        items = []
        for i, (label, pts) in enumerate(zip(s.labels, s.points, strict=True)):
            item = {"label": label, "points": np.asarray(pts, dtype=np.float64).tolist()}
            if is_pred and s.scores is not None:
                item["score"] = float(s.scores[i])
            items.append(item)
        rows.append({"token": s.token, key: items})
    with gzip.open(path, "wt", encoding="utf-8") as fh:
        json.dump({"samples": rows}, fh)


def _median_time(fn: Callable[[], EvalResult], repeat: int) -> tuple[float, EvalResult]:
    times, result = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    assert result is not None
    return statistics.median(times), result


def main(
    samples: int = typer.Option(1500, help="Synthetic samples."),
    seed: int = typer.Option(0, help="Seed of the synthetic set."),
    repeat: int = typer.Option(3, min=1, help="Runs per variant; the median is reported."),
) -> None:
    gt, pred = synthetic_set(samples, seed)
    n_gt = sum(len(s.labels) for s in gt)
    n_pred = sum(len(s.labels) for s in pred)
    with tempfile.TemporaryDirectory() as tmp:
        gt_path, pred_path = Path(tmp) / "gt.json.gz", Path(tmp) / "pred.json.gz"
        _write(gt_path, gt, False)
        _write(pred_path, pred, True)

        def from_files() -> EvalResult:
            return evaluate_checked(load_samples(gt_path, False), load_samples(pred_path, True), workers=None)

        variants = [
            ("in-memory, 1 process", lambda: evaluate(gt, pred, workers=1)),
            ("in-memory, 1 process per core", lambda: evaluate(gt, pred, workers=None)),
            ("files (.json.gz) + evaluate, as priordrive eval", from_files),
        ]
        rows = [(name, *_median_time(fn, repeat)) for name, fn in variants]
    maps = {round(r.map, 12) for _, _, r in rows}
    assert len(maps) == 1, f"variants disagree: {maps}"
    result = rows[0][2]
    table = Table(title="Chamfer-AP evaluator speed")
    table.add_column("variant")
    table.add_column(f"median of {repeat} (s)", justify="right")
    for name, seconds, _ in rows:
        table.add_row(name, f"{seconds:.2f}")
    console = Console(width=110)
    console.print(
        f"synthetic set: {samples} samples, {n_gt} GT, {n_pred} predictions (seed {seed}); "
        f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at the end",
        highlight=False,
    )
    console.print(table)
    console.print(
        f"mAP {100 * result.map:.2f}; eligibility: {result.stats['fast_proofs']} pairs by the fast proof, "
        f"{result.stats['shapely_tests']} by shapely buffers",
        highlight=False,
    )
    print(json.dumps({"samples": samples, "seconds": round(rows[-1][1], 3)}))


if __name__ == "__main__":
    typer.run(main)
