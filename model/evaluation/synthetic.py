"""Seeded synthetic ground truth and predictions shaped like a nuScenes validation set (bench and tests).

Per sample about 9 GT elements (ped crossings as closed rectangles, dividers and boundaries as gently
curved polylines in the 60 m x 30 m window, a tenth of them short pieces) and about 10 predictions:
noisy 20-point copies of most GT elements, a few with the wrong class, plus false positives.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from model.conventions import BOUNDARY, DEFAULT_WINDOW, DIVIDER, NUM_POINTS, PED_CROSSING, Window
from model.evaluation.samples import Sample
from model.geometry.resample import resample_polyline

F64 = NDArray[np.float64]

# Mix of a frame (means of the Poisson counts) and noise levels, in metres.
GT_PER_CLASS = {PED_CROSSING: 2.0, DIVIDER: 4.0, BOUNDARY: 3.0}
DETECT_RATE = 0.85
WRONG_CLASS_RATE = 0.05
FALSE_POSITIVES = 2.3
# Share of lines that are short pieces (clipped at the window edge), where eligibility needs shapely.
SHORT_LINE_RATE = 0.1
SHORT_LINE_M = (1.0, 5.0)
OFFSET_SIGMA_M = 0.35
POINT_SIGMA_M = 0.15


def _ring(rng: np.random.Generator, window: Window) -> F64:
    cx, cy = (
        rng.uniform(-window.range_x + 5, window.range_x - 5),
        rng.uniform(-window.range_y + 4, window.range_y - 4),
    )
    w, h, a = rng.uniform(3.0, 6.0), rng.uniform(6.0, 14.0), rng.uniform(0, np.pi)
    corners = np.array([[-w, -h], [w, -h], [w, h], [-w, h], [-w, -h]]) / 2.0
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return corners @ rot.T + [cx, cy]


def _line(rng: np.random.Generator, window: Window) -> F64:
    n = int(rng.integers(2, 7))
    short = rng.random() < SHORT_LINE_RATE
    length = rng.uniform(*SHORT_LINE_M) if short else rng.uniform(8.0, 2 * window.range_x)
    x = np.linspace(0.0, length, n) - length / 2 + rng.uniform(-10, 10)
    y = rng.uniform(-window.range_y, window.range_y) + np.cumsum(rng.normal(0.0, 0.8, n))
    pts = np.stack([x, y], axis=1)
    if rng.random() < 0.3:  # some lines run across the road
        pts = pts[:, ::-1] * [0.5, 1.0]
    return pts


def synthetic_set(
    num_samples: int, seed: int = 0, window: Window = DEFAULT_WINDOW
) -> tuple[list[Sample], list[Sample]]:
    """(ground truth, predictions), tokens ``s00000``..., predictions scored in (0, 1)."""
    rng = np.random.default_rng(seed)
    classes = list(GT_PER_CLASS)
    gts: list[Sample] = []
    preds: list[Sample] = []
    for i in range(num_samples):
        token = f"s{i:05d}"
        g_lab: list[str] = []
        g_pts: list[F64] = []
        for cls, mean in GT_PER_CLASS.items():
            for _ in range(int(rng.poisson(mean))):
                g_lab.append(cls)
                g_pts.append(_ring(rng, window) if cls == PED_CROSSING else _line(rng, window))
        p_lab: list[str] = []
        p_pts: list[F64] = []
        for cls, pts in zip(g_lab, g_pts, strict=True):
            if rng.random() > DETECT_RATE:
                continue
            noisy = resample_polyline(pts, NUM_POINTS) + rng.normal(0.0, OFFSET_SIGMA_M, 2)
            p_pts.append(noisy + rng.normal(0.0, POINT_SIGMA_M, (NUM_POINTS, 2)))
            p_lab.append(str(rng.choice(classes)) if rng.random() < WRONG_CLASS_RATE else cls)
        for _ in range(int(rng.poisson(FALSE_POSITIVES))):
            cls = str(rng.choice(classes))
            base = _ring(rng, window) if cls == PED_CROSSING else _line(rng, window)
            p_pts.append(resample_polyline(base, NUM_POINTS) + rng.normal(0.0, POINT_SIGMA_M, (NUM_POINTS, 2)))
            p_lab.append(cls)
        gts.append(Sample(token, g_lab, g_pts))
        preds.append(Sample(token, p_lab, p_pts, rng.uniform(0.0, 1.0, len(p_lab)).tolist()))
    return gts, preds
