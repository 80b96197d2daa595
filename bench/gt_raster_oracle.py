"""How much of a build's GT a perfect BEV segmentation could recover once vectorized (docs/results.md).

    PYTHONPATH=. python bench/gt_raster_oracle.py --data DIR [--split test] [--frames 300] [--cell 0.5]

Each of ``--frames`` frames spread over the split gets its own GT rasterized exactly as the mapper's
segmentation targets are (``seg_targets``: cells within half ``--width`` of a GT line, ``--cell`` metres), that
raster is vectorized by the mapper's post-processing (``model.mapper.vectorize``) and scored against the same
frames' GT with the evaluator. No model is involved: the score is a ceiling for any mapper whose instances come
from a class raster, and it shows what the GT's instance rules cost when they split lines where the raster
shows no seam. Also counted: line ends inside the window (0.5 m in from its edge) that lie within 0.3 m of
another line's end of the same class. A table, then one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from model.conventions import HD_CLASSES, LABEL_IDS, PED_CROSSING
from model.evaluation.evaluator import evaluate
from model.evaluation.samples import Sample
from model.mapper.config import MapperConfig
from model.mapper.criterion import seg_targets, targets_from_gt
from model.mapper.vectorize import VectorizeConfig, vectorize
from model.priorbench.loader import BenchDataError, BenchReader

EDGE_IN_M, TOUCH_M = 0.5, 0.3


def _touching_ends(lines: list[np.ndarray], labels: np.ndarray, rx: float, ry: float) -> tuple[int, int]:
    """(inside ends, of them touching another line's end of the class) over the open-line classes."""
    inside = touching = 0
    for k in set(labels.tolist()) - {LABEL_IDS[PED_CROSSING]}:
        own = [ln for ln, lab in zip(lines, labels, strict=True) if lab == k]
        ends = np.array([(ln[0], ln[-1]) for ln in own]).reshape(-1, 2)
        for i, e in enumerate(ends):
            if abs(e[0]) > rx - EDGE_IN_M or abs(e[1]) > ry - EDGE_IN_M:
                continue
            inside += 1
            d = np.linalg.norm(ends - e, axis=1)
            d[2 * (i // 2) : 2 * (i // 2) + 2] = np.inf  # the line's own two ends
            touching += int((d <= TOUCH_M).any())
    return inside, touching


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--cell", type=float, default=0.5, help="raster cell, metres")
    ap.add_argument("--width", type=float, default=0.5, help="rasterized line width, metres")
    args = ap.parse_args()
    try:
        reader = BenchReader(args.data)
        ids = reader.frame_ids(args.split)
    except (BenchDataError, KeyError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.frames < 1 or args.cell <= 0 or args.width <= 0 or not len(ids):
        print("error: --frames, --cell and --width must be positive and the split non-empty", file=sys.stderr)
        return 2
    ids = ids[np.unique(np.linspace(0, len(ids) - 1, args.frames).astype(int))]
    win = reader.window
    cfg = MapperConfig(range_x=win.range_x, range_y=win.range_y, seg_line_width_m=args.width)
    hw = (round(2 * win.range_x / args.cell), round(2 * win.range_y / args.cell))
    gts, preds, inside, touching = [], [], 0, 0
    for fid in ids:
        f = reader.frame(int(fid))
        gts.append(Sample(f.token, f.gt_labels, f.gt_lines))
        a, b = _touching_ends(f.gt_lines, f.gt_labels, win.range_x, win.range_y)
        inside, touching = inside + a, touching + b
        one_order = np.ones((len(f.gt_labels), 1), dtype=bool)  # the raster reads each GT's first order only
        tgt = targets_from_gt(f.gt_labels, f.gt_points[:, None], one_order, cfg)
        raster = seg_targets([tgt], cfg, hw)[0].numpy()  # (K, h, w) in {0, 1}
        # 0.05 / 0.95 instead of 0 / 1 keeps the vectorizer's threshold test and scores as for a model's map
        found = vectorize(raster * 0.9 + 0.05, win.range_x, win.range_y, cfg.num_points, VectorizeConfig(upsample=1))
        preds.append(Sample(f.token, [e.label for e in found], [e.points for e in found], [e.score for e in found]))
    res = evaluate(gts, preds, workers=None)
    print(f"{args.data} {args.split}: {len(ids)} frames, raster {args.cell} m cells, lines {args.width} m wide")
    print(f"{'class':<14}{'GT':>8}{'found':>8}{'AP':>8}")
    for c in HD_CLASSES:
        print(f"{c:<14}{res.num_gt[c]:>8}{res.num_pred[c]:>8}{100 * res.ap[c]:>8.2f}")
    print(f"mAP {100 * res.map:.2f}; line ends inside the window touching another's: {touching} of {inside}")
    out = {"data": args.data, "split": args.split, "frames": len(ids), "cell_m": args.cell, "width_m": args.width,
           "mAP": round(100 * res.map, 2), "AP": {c: round(100 * res.ap[c], 2) for c in HD_CLASSES},
           "num_gt": res.num_gt, "num_found": res.num_pred, "inside_ends": inside, "touching_ends": touching}  # fmt: skip
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
