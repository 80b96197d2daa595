"""Bird's-eye-view plot of one frame like the paper's qualitative figures (matplotlib, headless Agg).

Ego frame drawn with x (forward) pointing up and y (left) pointing left (the horizontal axis is inverted
so its ticks are true y values): what a driver looking ahead sees from above. Two panels side by side,
ground truth and predictions; priors (by layer, muted) and LiDAR points (grey) lie underneath both.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from model.conventions import DEFAULT_WINDOW, HD_CLASSES, LAYERS, Window  # noqa: E402
from model.evaluation.samples import Checked, EvalInputError, polyline  # noqa: E402

F64 = NDArray[np.float64]

# Class colours as in MapTR's figures; muted layer colours for priors.
CLASS_COLOURS: Mapping[str, str] = {
    "ped_crossing": "tab:blue",
    "divider": "tab:orange",
    "boundary": "tab:green",
}
LAYER_COLOURS: Mapping[str, str] = {"sd": "#9e9e9e", "hd": "#c3aed6", "local": "#e3c9a8"}
LAYER_STYLES: Mapping[str, str] = {"sd": "--", "hd": "-", "local": "-"}
# Predictions below this score are not drawn (MapTR's visualisation threshold).
PLOT_MIN_SCORE = 0.4
ELEMENT_WIDTH = 2.0
PRIOR_WIDTH = 3.5
PRIOR_ALPHA = 0.8
START_MARKER_SIZE = 2.5  # a dot marks each element's first point (its direction)
EGO_ARROW_M = (-2.0, 2.5)  # tail and head of the ego arrow along x
LIDAR_SIZE = 0.3
LIDAR_COLOUR = "#c8c8c8"
PANEL_INCHES = (3.0, 6.0)
DPI = 150
# Margin around the window, metres.
PLOT_MARGIN_M = 1.0


def _uv(points: F64) -> tuple[F64, F64]:
    """Ego (x forward, y left) to plot coordinates (horizontal y on an inverted axis, vertical x)."""
    return points[:, 1], points[:, 0]


def parse_priors(doc: Any, source: str = "priors") -> dict[str, list[tuple[str, F64]]]:
    """Layer -> [(class, points)] from the prior service's response shape.

    ``{"layers": {"sd": [{"class", "points"}], "hd": [...], "local": [{"elements": [...]}]}}``; a layer
    item that has ``elements`` (one uploaded local map) contributes all of them.
    """
    layers = doc.get("layers", doc) if isinstance(doc, dict) else None
    if not isinstance(layers, dict):
        raise EvalInputError(f'{source}: malformed file: expected an object with "layers"')
    out: dict[str, list[tuple[str, F64]]] = {}
    for layer, items in layers.items():
        if layer not in LAYERS:
            raise EvalInputError(f"{source}: layers.{layer}: unknown layer (expected one of {', '.join(LAYERS)})")
        if not isinstance(items, list):
            raise EvalInputError(f"{source}: layers.{layer}: must be a list")
        flat: list[tuple[str, Any, str]] = []
        for i, item in enumerate(items):
            if isinstance(item, dict) and isinstance(item.get("elements"), list):
                flat += [(f"layers.{layer}[{i}].elements[{j}]", e, layer) for j, e in enumerate(item["elements"])]
            else:
                flat.append((f"layers.{layer}[{i}]", item, layer))
        elements = []
        for loc, el, _ in flat:
            if not isinstance(el, dict) or "points" not in el:
                raise EvalInputError(f"{source}: {loc}.points: missing field")
            elements.append(
                (str(el.get("class", el.get("label", ""))), polyline(el["points"], f"{source}: {loc}.points"))
            )
        out[layer] = elements
    return out


def _draw_priors(ax: Axes, priors: Mapping[str, Sequence[tuple[str, F64]]]) -> None:
    for layer, elements in priors.items():
        for _, pts in elements:
            ax.plot(
                *_uv(pts),
                color=LAYER_COLOURS[layer],
                ls=LAYER_STYLES[layer],
                lw=PRIOR_WIDTH,
                alpha=PRIOR_ALPHA,
                zorder=1,
                solid_capstyle="round",
            )


def _draw_elements(ax: Axes, sample: Checked, min_score: float | None) -> None:
    for i, (lab, pts) in enumerate(zip(sample.labels.tolist(), sample.points, strict=True)):
        if len(pts) < 2 or (min_score is not None and sample.scores[i] < min_score):
            continue
        ax.plot(*_uv(pts), color=CLASS_COLOURS[HD_CLASSES[lab]], lw=ELEMENT_WIDTH, zorder=3)
        ax.plot(*_uv(pts[:1]), "o", color=CLASS_COLOURS[HD_CLASSES[lab]], ms=START_MARKER_SIZE, zorder=3)


def _frame(ax: Axes, window: Window, title: str) -> None:
    m = PLOT_MARGIN_M
    ax.set_xlim(window.range_y + m, -window.range_y - m)  # inverted: +y (left) on the left
    ax.set_ylim(-window.range_x - m, window.range_x + m)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("y (m, left)", fontsize=7)
    ax.set_ylabel("x (m, forward)", fontsize=7)
    ax.tick_params(labelsize=6)
    ax.add_patch(
        plt.Rectangle(
            (-window.range_y, -window.range_x),
            2 * window.range_y,
            2 * window.range_x,
            fill=False,
            lw=0.5,
            color="0.6",
            zorder=0,
        )
    )
    # Ego vehicle: a small arrow at the origin pointing forward (up).
    ax.annotate(
        "",
        xy=(0, EGO_ARROW_M[1]),
        xytext=(0, EGO_ARROW_M[0]),
        arrowprops={"arrowstyle": "-|>", "color": "black", "lw": 1.5},
        zorder=4,
    )


def plot_frame(
    gt: Checked,
    pred: Checked | Sequence[tuple[str, Checked]],
    out: Path | str,
    priors: Mapping[str, Sequence[tuple[str, F64]]] | None = None,
    lidar: F64 | None = None,
    min_score: float = PLOT_MIN_SCORE,
    window: Window = DEFAULT_WINDOW,
) -> None:
    """Write a PNG of one frame: the GT panel, then one panel per prediction (``pred``: one sample, or
    (label, sample) pairs side by side), the same priors / LiDAR underneath each."""
    preds = [("predictions", pred)] if isinstance(pred, Checked) else list(pred)
    n = 1 + len(preds)
    fig, axes = plt.subplots(1, n, figsize=(n * PANEL_INCHES[0], PANEL_INCHES[1]), dpi=DPI)
    panels: list[tuple[Axes, Checked, float | None, str]] = [(axes[0], gt, None, f"ground truth ({len(gt.labels)})")]
    for ax, (label, sample) in zip(axes[1:], preds, strict=True):
        shown = sum(1 for s in sample.scores.tolist() if s >= min_score)
        panels.append((ax, sample, min_score, f"{label}, score >= {min_score:g} ({shown})"))
    for ax, sample, thr, title in panels:
        if lidar is not None and len(lidar):
            ax.scatter(*_uv(lidar), s=LIDAR_SIZE, c=LIDAR_COLOUR, lw=0, zorder=0.5, rasterized=True)
        if priors:
            _draw_priors(ax, priors)
        _draw_elements(ax, sample, thr)
        _frame(ax, window, title)
    handles = [Line2D([], [], color=c, lw=ELEMENT_WIDTH, label=n) for n, c in CLASS_COLOURS.items()]
    handles += [
        Line2D([], [], color=LAYER_COLOURS[n], ls=LAYER_STYLES[n], lw=PRIOR_WIDTH, label=f"{n} prior")
        for n in (priors or {})
        if (priors or {})[n]
    ]
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=7, frameon=False)
    fig.suptitle(f"sample {gt.token}", fontsize=10)
    fig.tight_layout(rect=(0, 0.07, 1, 0.97))
    fig.savefig(out, dpi=DPI)
    plt.close(fig)


def load_lidar(path: Path | str) -> F64:
    """(N, 2) ego-frame x, y of a ``.npy`` sweep with at least two columns (x, y, ...)."""
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise EvalInputError(f"{path}: unreadable point file ({exc})") from None
    if arr.ndim != 2 or arr.shape[1] < 2 or arr.dtype.kind not in "iuf":
        raise EvalInputError(f"{path}: points must be a numeric (N, >=2) array, got {arr.dtype} {arr.shape}")
    xy = arr[:, :2].astype(np.float64)
    return xy[np.isfinite(xy).all(axis=1)]
