"""``priordrive bench ...``: build a PriorBench dataset, export its GT, draw a frame (registered by cli/app.py).

Bad input prints one ``error: ...`` line naming the option and exits with 2 (no traceback).
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import typer
from typer.core import TyperCommand

from model.cli_common import fail, progress_bar
from model.cli_common import stderr as _err

app = typer.Typer(help="PriorBench: datasets of trips through real maps with priors and LiDAR.", no_args_is_help=True)

# The dataset is ``--data DIR``, as in every other command. The 0.1 positional form (``bench export-gt DIR ...``)
# still works for this one release, hidden from the help and with a warning on stderr; the next one drops it.
_DATA = typer.Option(None, "--data", help="A built dataset folder (priordrive bench build --out). Required.")
_DATA_POSITIONAL = typer.Argument(None, hidden=True, help="Deprecated: use --data DIR.")


class _DataCommand(TyperCommand):
    """A ``bench`` command reading a dataset: its usage line leaves out the hidden positional dataset."""

    def collect_usage_pieces(self, ctx: Any) -> list[str]:  # ctx: typer's own click Context
        pieces = [self.options_metavar] if self.options_metavar else []
        for param in self.get_params(ctx):
            if not getattr(param, "hidden", False):
                pieces.extend(param.get_usage_pieces(ctx))
        return pieces


def _dataset(data: Path | None, positional: Path | None) -> Path:
    """The dataset folder of a ``bench`` command, from ``--data`` or (deprecated) its positional argument."""
    if positional is not None:
        if data is not None:
            fail(f"--data: given twice ({data} and the positional {positional}); give only --data DIR")
        _err.print(f"warning: the dataset as a positional argument is deprecated; use --data {positional}",
                   highlight=False, soft_wrap=True)  # fmt: skip
        return positional
    if data is None:
        fail("--data: missing; a built dataset folder (priordrive bench build --out) is required")
    return data


def _emit(table: object, doc: Mapping[str, object], out: Path | None) -> None:
    """A scoring command's answer: its table on stderr, the JSON line on stdout (and in ``out``)."""
    from model.evaluation.io import write_json

    _err.print(table)
    if out is not None:
        try:
            write_json(out, doc)
        except OSError as exc:
            fail(f"--out: cannot write {out} ({exc})")
    print(json.dumps(doc))


@app.command("build")
def build_command(
    out: Path = typer.Option(..., "--out", help="Folder to write (shards + manifest.json)."),
    size: str = typer.Option("small", "--size", help="small (seconds, for tests) or full (all maps)."),
    seed: int = typer.Option(0, "--seed", help="Build seed: the same seed gives byte-identical shards."),
    source: list[str] = typer.Option(
        [],
        "--source",
        help="KIND:PATH (av2:DIR, lanelet2:FILE, opendrive:FILE, osm:FILE), repeatable: build from these maps.",
    ),
    split: str = typer.Option("", "--split", help="With --source: the one split all frames go to."),
    window: str = typer.Option("", "--window", help="X,Y half-ranges of the ego window in metres (default 30,15)."),
) -> None:
    """Build a dataset: the standard --size preset, or every frame of the --source maps in one --split."""
    from rich.progress import TextColumn

    from model.priorbench.build import build_bench
    from model.priorbench.config import BenchBuildError, parse_window, preset, sources_config
    from model.priorbench.malloc import keep_freed_memory
    from model.worlds.errors import WorldSourceError

    keep_freed_memory()  # the LiDAR frames' numpy temporaries: reused, not faulted in again every frame

    try:
        if source:
            cfg = sources_config(source, split, seed)
        elif split:
            raise BenchBuildError("--split: only with --source (the presets have geographic splits)")
        else:
            cfg = preset(size, seed)
        if window:
            cfg = replace(cfg, window=parse_window(window))
        if out.exists() and not out.is_dir():
            raise BenchBuildError(f"--out: {out} exists and is not a folder")
    except BenchBuildError as exc:
        fail(str(exc))
    t0 = time.perf_counter()
    with progress_bar(TextColumn("frames"), console=_err) as bar:
        task = bar.add_task("frames", total=None)

        def progress(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        try:
            result = build_bench(cfg, out, progress=progress)
        except (BenchBuildError, WorldSourceError) as exc:
            fail(str(exc))
        except OSError as exc:
            fail(f"--out: cannot write {out} ({exc})")
    c = result.manifest["counts"]
    per_split = ", ".join(f"{k} {v['frames']}" for k, v in result.manifest["splits"].items())
    _err.print(
        f"wrote {out}: {c['frames']} frames ({per_split}), {c['trips']} trips, {c['bytes'] / 1e6:.1f} MB "
        f"in {time.perf_counter() - t0:.1f} s",
        highlight=False,
    )


@app.command("export-gt", cls=_DataCommand)
def export_gt_command(
    positional: Path | None = _DATA_POSITIONAL,
    data: Path | None = _DATA,
    split: str = typer.Option(..., "--split", help="Split to export (train, val, test or a --source split)."),
    out: Path = typer.Option(..., "--out", help="GT JSON to write (.json.gz: gzipped), as priordrive eval reads."),
    pred_out: Path | None = typer.Option(
        None, "--pred-out", help="Also write the frames' stand-in predictions in the prediction format."
    ),
    npz: Path | None = typer.Option(
        None,
        "--npz",
        help="Also write the GT as a local-prior file for --local-priors: a diagnostic of how much a "
        "mapper takes from true local maps (GT-derived: never a realistic prior).",
    ),
) -> None:
    """Write the evaluator's GT format for a split (tokens = frame tokens, f0000042)."""
    root = _dataset(data, positional)
    from model.evaluation.io import write_json
    from model.priorbench.loader import (
        GT_LOCAL_PRODUCER,
        BenchDataError,
        BenchReader,
        gt_document,
        gt_local_maps,
        save_predictions,
        standin_prediction_document,
    )

    try:
        reader = BenchReader(root)
        doc = gt_document(reader, split)
        pred = standin_prediction_document(reader, split) if pred_out is not None else None
        maps = gt_local_maps(reader, split) if npz is not None else None
    except BenchDataError as exc:
        fail(str(exc))
    try:
        write_json(out, doc)
        if pred_out is not None:
            write_json(pred_out, pred)
        if npz is not None and maps is not None:
            save_predictions(npz, maps, producer=GT_LOCAL_PRODUCER)
    except OSError as exc:
        fail(f"--out: cannot write ({exc})")
    _err.print(f"wrote {out}: {len(doc['samples'])} samples", highlight=False)


@app.command("frame", cls=_DataCommand)
def frame_command(
    positional: Path | None = _DATA_POSITIONAL,
    data: Path | None = _DATA,
    token: str = typer.Option(..., "--token", help="Frame token (f0000042)."),
    out_dir: Path = typer.Option(..., "--out-dir", help="Folder for gt.json, pred.json, priors.json, sweep.npy."),
    hd_mode: str = typer.Option("paper", "--hd-mode", help="HD-EX mode of the hd layer: paper or outdated."),
    plot: Path | None = typer.Option(None, "--plot", help="Also draw it (as priordrive plot) into this PNG."),
) -> None:
    """Write one frame as the files ``priordrive plot`` reads (GT, stand-in prediction, priors, sweep)."""
    root = _dataset(data, positional)
    import numpy as np

    from model.evaluation.io import write_json
    from model.priorbench.loader import HD_MODES, BenchDataError, BenchReader, frame_token, priors_document

    if hd_mode not in HD_MODES:
        fail(f"--hd-mode: expected one of {', '.join(HD_MODES)}, got {hd_mode!r}")
    try:
        reader = BenchReader(root)
        f = reader.frame(reader.token_id(token))
        gt = {"samples": [{"token": f.token, "elements": [
            {"label": _hd(int(c)), "points": line.astype(float).round(4).tolist()}
            for c, line in zip(f.gt_labels, f.gt_lines, strict=True)]}]}  # fmt: skip
        pred = {"samples": [{"token": frame_token(f.frame_id), "predictions": [
            {"label": _hd(int(c)), "points": p.astype(float).round(4).tolist(), "score": float(s)}
            for p, c, s in zip(f.pred_points, f.pred_labels, f.pred_scores, strict=True)]}]}  # fmt: skip
        priors = priors_document(reader, f, hd_mode)
    except BenchDataError as exc:
        fail(str(exc))
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        write_json(out_dir / "gt.json", gt)
        write_json(out_dir / "pred.json", pred)
        (out_dir / "priors.json").write_text(json.dumps(priors))
        np.save(out_dir / "sweep.npy", f.sweep)
    except OSError as exc:
        fail(f"--out-dir: cannot write {out_dir} ({exc})")
    _err.print(f"wrote {out_dir}: gt.json, pred.json, priors.json, sweep.npy ({f.trip_id} #{f.seq})", highlight=False)
    if plot is not None:
        from model.evaluation.io import parse_samples
        from model.evaluation.plot import PLOT_MIN_SCORE, parse_priors, plot_frame

        gs, ps = parse_samples(gt, False)[0], parse_samples(pred, True)[0]
        try:
            plot_frame(gs, ps, plot, parse_priors(priors), f.sweep[:, :2].astype(float), PLOT_MIN_SCORE)
        except OSError as exc:
            fail(f"--plot: cannot write {plot} ({exc})")
        _err.print(f"wrote {plot}", highlight=False)


def _hd(class_id: int) -> str:
    from model.conventions import HD_CLASSES

    return HD_CLASSES[class_id]


@app.command("subsets", cls=_DataCommand)
def subsets_command(
    positional: Path | None = _DATA_POSITIONAL,
    data: Path | None = _DATA,
    pred: Path = typer.Option(..., "--pred", help="Predictions of the split's frames (priordrive predict --out)."),
    split: str = typer.Option("test", "--split", help="Split the predictions cover."),
    out: Path | None = typer.Option(None, "--out", help="Also write the results as JSON here."),
) -> None:
    """Score predictions on the split's subsets: all, heavy occlusion, rain, fog, far range (|x| >= 20 m).

    A table on stderr; the last line on stdout is one JSON object with every subset's frames, mAP and APs,
    GT counts per class and the mean AP over the classes with GT there (``mAP_classes_with_gt``)."""
    root = _dataset(data, positional)
    from rich.table import Table

    from model.conventions import HD_CLASSES
    from model.evaluation.io import load_samples
    from model.evaluation.samples import EvalInputError
    from model.priorbench.loader import BenchDataError, BenchReader
    from model.priorbench.subsets import evaluate_subsets

    try:
        results = evaluate_subsets(BenchReader(root), split, load_samples(pred, is_pred=True))
    except (BenchDataError, EvalInputError) as exc:
        fail(str(exc))
    # GT elements per class: a class without GT in a subset scores AP 0 (the protocol), which caps its mAP.
    table = Table("subset", "frames", "mAP", *HD_CLASSES, "GT " + " / ".join(HD_CLASSES), "mAP of classes with GT",
                  title=f"{pred} on {split}")  # fmt: skip
    doc: dict[str, dict[str, object]] = {}
    for name, (frames, res) in results.items():
        if res is None:
            table.add_row(name, "0", "-", *["-"] * len(HD_CLASSES), "-", "-")
            doc[name] = {"frames": 0}
            continue
        aps = {k: round(100 * v, 2) for k, v in res.ap.items()}
        with_gt = None if res.map_with_gt is None else round(100 * res.map_with_gt, 2)
        table.add_row(name, str(frames), f"{100 * res.map:.2f}", *[f"{aps[c]:.2f}" for c in HD_CLASSES],
                      " / ".join(str(res.num_gt[c]) for c in HD_CLASSES), "-" if with_gt is None else f"{with_gt:.2f}")  # fmt: skip
        doc[name] = {"frames": frames, "mAP": round(100 * res.map, 2), "AP": aps, "num_gt": dict(res.num_gt),
                     "mAP_classes_with_gt": with_gt}  # fmt: skip
    _emit(table, doc, out)


@app.command("passthrough", cls=_DataCommand)
def passthrough_command(
    positional: Path | None = _DATA_POSITIONAL,
    data: Path | None = _DATA,
    split: str = typer.Option("test", "--split", help="Split to score."),
    rows: str | None = typer.Option(
        None,
        "--rows",
        help="Comma-separated rows: hd-paper, hd-outdated, hd-paper-joined, hd-outdated-joined, local, sd (default: all)",
    ),
    local_priors: list[Path] = typer.Option(
        [], "--local-priors", help="prediction files (predict --npz) as the local maps; default: the build's stand-in"
    ),
    other_trips_only: bool = typer.Option(
        True, "--other-trips-only/--any-trip", help="local row: the nearest map of another trip"
    ),
    out: Path | None = typer.Option(None, "--out", help="Also write the results as JSON here."),
) -> None:
    """Score each prior layer copied as the prediction (HD-EX paper / outdated, the nearest local map, SD
    centerlines as dividers): what a prior-aware mapper's gain must be read beside.

    A table on stderr; the last line on stdout is one JSON object with every row's mAP and APs."""
    root = _dataset(data, positional)
    from rich.table import Table

    from model.conventions import HD_CLASSES
    from model.priorbench.loader import BenchDataError, BenchReader
    from model.priorbench.passthrough import PASSTHROUGH_ROWS, evaluate_passthrough

    names = list(PASSTHROUGH_ROWS) if rows is None else [r.strip() for r in rows.split(",") if r.strip()]
    try:
        reader = BenchReader(root, local_priors)
        reader.frame_ids(split)
        results = evaluate_passthrough(reader, split, names, other_trips_only)
    except BenchDataError as exc:
        fail(str(exc))
    local = "stand-in (degraded GT)" if not local_priors else ", ".join(str(p) for p in local_priors)
    table = Table("row", "mAP", *HD_CLASSES, title=f"priors copied as the prediction, {split}; local maps: {local}")
    doc: dict[str, object] = {"split": split, "local_maps": local}
    for name, res in results.items():
        aps = {k: round(100 * v, 2) for k, v in res.ap.items()}
        table.add_row(name, f"{100 * res.map:.2f}", *[f"{aps[c]:.2f}" for c in HD_CLASSES])
        doc[name] = {"mAP": round(100 * res.map, 2), "AP": aps, "samples": res.samples}
    _emit(table, doc, out)
