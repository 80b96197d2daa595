"""``priordrive eval`` and ``priordrive plot`` (registered by cli/app.py).

Bad input of any kind prints one ``error: ...`` line naming the file, token and field, and exits with 2.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer
from rich.table import Table

from model.cli_common import fail
from model.cli_common import stderr as _stderr
from model.conventions import HD_CLASSES
from model.evaluation.constants import DEFAULT_THRESHOLDS
from model.evaluation.evaluator import EvalResult, check_thresholds, evaluate_checked, threshold_key
from model.evaluation.io import load_samples, read_json, write_json
from model.evaluation.samples import EvalInputError

DEFAULT_THRESHOLDS_TEXT = ",".join(threshold_key(t) for t in DEFAULT_THRESHOLDS)


def parse_thresholds(text: str) -> tuple[float, ...]:
    try:
        values = [float(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise EvalInputError(
            f"--thresholds: expected comma-separated metres like {DEFAULT_THRESHOLDS_TEXT}, got {text!r}"
        ) from None
    try:
        return check_thresholds(values)
    except EvalInputError as exc:
        raise EvalInputError(f"--{exc}") from None


def result_table(result: EvalResult) -> Table:
    """Per class and threshold AP, their mean, counts; mAP in the last row (percent, as papers print)."""
    table = Table(title=f"Chamfer AP ({result.samples} samples)")
    table.add_column("class")
    for t in result.thresholds:
        table.add_column(f"AP@{threshold_key(t)}m", justify="right")
    for name in ("AP", "GT", "pred"):
        table.add_column(name, justify="right")
    for i, c in enumerate(HD_CLASSES):
        cells = [f"{100 * result.ap_per_threshold[t][c]:.2f}" for t in result.thresholds]
        table.add_row(
            c,
            *cells,
            f"{100 * result.ap[c]:.2f}",
            str(result.num_gt[c]),
            str(result.num_pred[c]),
            end_section=i == len(HD_CLASSES) - 1,
        )
    per_thr = [sum(result.ap_per_threshold[t].values()) / len(HD_CLASSES) for t in result.thresholds]
    table.add_row("mAP", *[f"{100 * v:.2f}" for v in per_thr], f"[bold]{100 * result.map:.2f}[/]", "", "")
    return table


def eval_command(
    gt: Path = typer.Option(..., "--gt", help='Ground truth: JSON or .json.gz, {"samples": [...elements]}.'),
    pred: Path = typer.Option(..., "--pred", help='Predictions: JSON or .json.gz, {"samples": [...predictions]}.'),
    thresholds: str = typer.Option(DEFAULT_THRESHOLDS_TEXT, "--thresholds", help="Chamfer thresholds, metres."),
    out: Path | None = typer.Option(None, "--out", help="Write the JSON result here instead of stdout."),
    workers: int = typer.Option(0, "--workers", help="Processes for matching; 0 = one per available core."),
) -> None:
    """Chamfer AP (MapTRv2 protocol): table on stderr, JSON result on stdout or --out."""
    try:
        thr = parse_thresholds(thresholds)
        gts = load_samples(gt, is_pred=False)
        preds = load_samples(pred, is_pred=True)
        result = evaluate_checked(gts, preds, thr, workers=workers or None, sources=(str(gt), str(pred)))
    except EvalInputError as exc:
        fail(str(exc))
    _stderr.print(result_table(result))
    doc = result.to_dict()
    if out is None:
        sys.stdout.write(json.dumps(doc, indent=2) + "\n")
        return
    try:
        write_json(out, doc)
    except OSError as exc:
        fail(f"{out}: cannot write result ({exc})")
    _stderr.print(f"wrote {out}", highlight=False)


def plot_command(
    gt: Path = typer.Option(..., "--gt", help="Ground-truth file (as for eval)."),
    pred: list[Path] = typer.Option(..., "--pred", help="Prediction file (as for eval); repeatable: a panel each."),
    label: list[str] = typer.Option([], "--label", help="Title of each --pred panel, in order (default: file name)."),
    token: str = typer.Option(..., "--token", help="Sample token to draw."),
    out: Path = typer.Option(..., "--out", help="PNG to write."),
    priors: Path | None = typer.Option(None, "--priors", help="Priors JSON (prior service response shape)."),
    points: Path | None = typer.Option(None, "--points", help="LiDAR sweep .npy, ego frame, columns x, y, ..."),
    min_score: float | None = typer.Option(None, "--min-score", help="Hide predictions below this score."),
) -> None:
    """Draw one frame in the ego frame (x forward = up): GT and predictions side by side, priors muted."""
    from model.evaluation import plot  # matplotlib only when plotting

    if label and len(label) != len(pred):
        fail(f"--label: give one per --pred ({len(pred)}), got {len(label)}")
    try:
        found = []
        for path, is_pred in ((gt, False), *((p, True) for p in pred)):
            match = [s for s in load_samples(path, is_pred) if s.token == token]
            if not match:
                raise EvalInputError(f"{path}: sample token {token!r} not found")
            found.append(match[0])
        prior_layers = plot.parse_priors(read_json(priors), str(priors)) if priors is not None else None
        lidar = plot.load_lidar(points) if points is not None else None
        score = plot.PLOT_MIN_SCORE if min_score is None else min_score
        names = label or [p.name for p in pred]
        preds = found[1] if len(pred) == 1 and not label else list(zip(names, found[1:], strict=True))
        plot.plot_frame(found[0], preds, out, prior_layers, lidar, score)
    except EvalInputError as exc:
        fail(str(exc))
    except OSError as exc:
        fail(f"{out}: cannot write plot ({exc})")
    _stderr.print(f"wrote {out}", highlight=False)
