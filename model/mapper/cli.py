"""``priordrive train`` and ``priordrive predict`` (registered by cli/app.py; torch loads only when they run).

Bad input (unknown experiment, a folder that is no dataset, an unknown split, priors a model cannot take)
prints one ``error: ...`` line and exits with 2.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import typer
from rich.console import Console

from model.cli_common import fail
from model.cli_common import stderr as _stderr

if TYPE_CHECKING:
    from model.evaluation.samples import Sample
    from model.priorbench.loader import BenchReader


def train_command(
    config: str = typer.Option(..., "--config", help="experiment name (model/mapper/experiments.py)"),
    data: Path = typer.Option(..., help="a built PriorBench dataset folder (priordrive bench build)"),
    out: Path = typer.Option(..., help="run folder: checkpoint, log.jsonl, experiment.json"),
    seed: int = typer.Option(0),
    threads: int = typer.Option(
        2, help="torch CPU threads; 0 = auto (all cores when the machine is otherwise idle, else one)"
    ),
    resume: bool = typer.Option(False, help="continue the checkpoint in --out"),
    progress: bool = typer.Option(True, help="show a progress bar"),
    local_priors: list[Path] = typer.Option(
        [], "--local-priors", help="prediction files (predict --npz) to use as online local priors; repeatable"
    ),
    stop_after: int | None = typer.Option(None, min=1, help="stop after this many epochs (resume later)"),
    init: str | None = typer.Option(
        None, help="a checkpoint whose tensors of the same name and shape start the run (fine-tuning)"
    ),
) -> None:
    """Train a mapper experiment on the train split; validation mAP on the val split."""
    import torch

    from model.mapper.experiments import get
    from model.mapper.train import train
    from model.priorbench.loader import BenchDataError

    try:
        exp = get(config)
    except KeyError as e:
        fail(f"--config: {e.args[0]}")
    torch.set_num_threads(max(1, threads))
    try:
        state = train(exp, data, out, seed=seed, resume=resume, progress=progress, console=Console(stderr=True),
                      stop_after=stop_after, local_predictions=local_priors, auto_threads=threads == 0,
                      init=init)  # fmt: skip
    except (BenchDataError, ValueError, FileNotFoundError) as e:
        fail(str(e))
    last = state["history"][-1] if state["history"] else {}
    print(json.dumps({"experiment": exp.name, "seed": seed, "out": str(out), **last}))


def predict_command(
    weights: str = typer.Option(..., help="a checkpoint folder or the name of a shipped model under weights/"),
    data: Path = typer.Option(..., help="a built PriorBench dataset folder"),
    split: str = typer.Option(..., help="split to predict (train / val / test, a --split name, or 'all')"),
    out: Path | None = typer.Option(None, help="predictions in the evaluator's format (.json or .json.gz)"),
    npz: Path | None = typer.Option(None, help="also (or only) write them as a local-prior file for --local-priors"),
    local_priors: list[Path] = typer.Option([], "--local-priors", help="prediction files to use as local priors"),
    priors: str | None = typer.Option(None, help="comma-separated subset of the model's prior layers"),
    no_priors: bool = typer.Option(False, "--no-priors", help="feed no prior at all"),
    threads: int = typer.Option(2, help="torch CPU threads"),
    batch_size: int = typer.Option(8, min=1),
    hd_mode: str | None = typer.Option(None, "--hd-mode", help="HD-EX mode: paper or outdated (default: the weights')"),
    other_trips_only: bool | None = typer.Option(
        None, "--other-trips-only/--any-trip", help="local priors only from other trips (default: the weights')"
    ),
    standin_local: bool = typer.Option(
        False, "--standin-local", help="allow the build's stand-in maps (degraded GT) as local priors"
    ),
    decode: str = typer.Option(
        "queries", help="queries (the decoder's rows) or segmentation (its BEV raster vectorized, no decoder)"
    ),
    seg_classes: str | None = typer.Option(
        None,
        "--seg-classes",
        help="with queries: classes taken from the vectorized raster instead of the rows "
        "(comma-separated, or 'none'; default: the weights' seg_decode_classes)",
    ),
    seg_threshold: float | None = typer.Option(
        None, "--seg-threshold", help="with --seg-classes: the raster's probability threshold (default: the weights')"
    ),
    seg_flip_mean: bool | None = typer.Option(
        None,
        "--seg-flip-mean/--no-seg-flip-mean",
        help="segment the mean of the grid and its three mirrored views (default: the weights' seg_flip_mean)",
    ),
) -> None:
    """Run a mapper over a split and write PRED.json (tokens as ``priordrive bench export-gt``).

    A model with a local layer takes its local priors from ``--local-priors`` files (a mapper's own maps); the
    build's stand-in maps are made from ground truth and are used only with ``--standin-local``."""
    import torch

    from model.conventions import LAYER_LOCAL
    from model.mapper.model import DECODES
    from model.mapper.predictor import Predictor, WeightsError, seg_class_list
    from model.mapper.train import check_window, predict, weights_dataset
    from model.priorbench.loader import HD_MODES, BenchDataError, BenchReader
    from model.priors.vectors import ordered_layers

    torch.set_num_threads(max(1, threads))
    try:
        predictor = Predictor.load(weights)  # loaded once; the same object the service serves
    except WeightsError as e:
        fail(f"--weights: {e}")
    cfg, meta = predictor.cfg, predictor.meta
    if decode not in DECODES:
        fail(f"--decode: expected one of {', '.join(DECODES)}, got {decode!r}")
    if decode == "segmentation" and predictor.model.seg_head is None:
        fail(f"--decode: {weights} has no segmentation head; decode it with its queries")
    if seg_threshold is not None and seg_classes is None:
        fail("--seg-threshold needs --seg-classes")
    if seg_classes is not None:
        try:  # the config's own checks: known classes, a segmentation head (w_seg > 0), a threshold in (0, 1)
            predictor.set_seg_classes(seg_class_list(seg_classes), seg_threshold)
        except ValueError as e:
            fail(f"--seg-{'threshold' if 'threshold' in str(e) else 'classes'}: {e}")
    if seg_flip_mean is not None:
        try:
            predictor.set_seg_flip_mean(seg_flip_mean)
        except ValueError as e:
            fail(f"--seg-flip-mean: {e}")
    if priors is not None and no_priors:
        fail("--priors and --no-priors exclude each other")
    layers = list(cfg.priors)
    if no_priors:
        layers = []
    elif priors is not None:
        layers = [p.strip() for p in priors.split(",") if p.strip()]
        bad = [p for p in layers if p not in cfg.priors]
        if bad:
            fail(f"--priors: {', '.join(bad)} not among this model's prior layers ({', '.join(cfg.priors) or 'none'})")
    layers = list(ordered_layers(layers))
    if out is None and npz is None:
        fail("give --out and/or --npz")
    if LAYER_LOCAL in layers and not local_priors and not standin_local:
        fail("--local-priors: this model takes local priors; give prediction files (predict --npz) of a "
                    "mapper, --priors without local, or --standin-local for the build's stand-in maps")  # fmt: skip
    if hd_mode is not None and hd_mode not in HD_MODES:
        fail(f"--hd-mode: expected one of {', '.join(HD_MODES)}, got {hd_mode!r}")
    try:
        reader = BenchReader(data)
        check_window(reader, cfg)
        splits = reader.splits if split == "all" else [split]
        datasets = [
            weights_dataset(
                data, s, layers, meta, local_priors, hd_mode, other_trips_only, join_hd_lines=cfg.join_hd_prior
            )
            for s in splits
        ]
        samples = [s for ds in datasets for s in predict(predictor.model, ds, batch_size, decode=decode)]
    except (BenchDataError, ValueError) as e:
        fail(f"--data: {e}")
    write_predictions(samples, reader, out, npz, producer=str(weights))
    _stderr.print(f"{len(samples)} frames of {', '.join(splits)} -> {', '.join(str(p) for p in (out, npz) if p)}",
                  soft_wrap=True)  # fmt: skip


def write_predictions(
    samples: Sequence[Sample], reader: BenchReader, out: Path | None, npz: Path | None, producer: str
) -> None:
    """A split's predictions as the evaluator's PRED file (``out``) and / or a local-prior file (``npz``): what
    ``priordrive predict`` writes, in process or through a server."""
    from model.conventions import NUM_POINTS
    from model.evaluation.io import evaluator_pred_document, write_json
    from model.priorbench.loader import save_predictions

    if out is not None:
        write_json(out, evaluator_pred_document(samples))
    if npz is not None:
        maps = {reader.token_id(s.token): (np.asarray(np.stack(s.points) if len(s.points) else np.zeros((0, NUM_POINTS, 2)), np.float32),
                                          np.asarray(s.labels, np.int64),
                                          np.asarray(s.scores, np.float32)) for s in samples}  # fmt: skip
        save_predictions(npz, maps, producer=producer)
