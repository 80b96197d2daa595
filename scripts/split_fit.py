"""How well a mapper fits its training places against unseen ones: mAP on a fixed subset of each split.

    python scripts/split_fit.py --data DIR --weights baseline [--splits train,val,test] [--frames 300]
                                [--seg-classes none|CLASS,... [--seg-threshold P]] [--[no-]seg-flip-mean]

The frames are spread evenly over each split (every world of it; training's ``val_spread`` rule), decoded by
the decoder's rows (``queries``, the weights' own per-class choice) and by the vectorized segmentation alone.
One line per split and decode, then one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import json
import time

import torch
from torch.utils.data import Subset

from model.evaluation.evaluator import evaluate
from model.mapper.model import DECODES
from model.mapper.predictor import Predictor, seg_class_list
from model.mapper.train import predict_with_gt, val_subset, weights_dataset


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--weights", default="baseline")
    ap.add_argument("--splits", default="train,val,test")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seg-classes", help="as priordrive predict's (default: the weights' own)")
    ap.add_argument("--seg-threshold", type=float)
    ap.add_argument("--seg-flip-mean", action=argparse.BooleanOptionalAction, help="default: the weights' own")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    predictor = Predictor.load(a.weights)
    if a.seg_classes is not None:
        predictor.set_seg_classes(seg_class_list(a.seg_classes), a.seg_threshold)
    if a.seg_flip_mean is not None:
        predictor.set_seg_flip_mean(a.seg_flip_mean)
    model, cfg = predictor.model, predictor.cfg
    if cfg.uses_priors:
        raise SystemExit("--weights: a model without priors (this script feeds none)")
    decodes = [d for d in DECODES if d == "queries" or model.seg_head is not None]
    result: dict[str, dict[str, object]] = {}
    for split in a.splits.split(","):
        ds = weights_dataset(a.data, split, (), predictor.meta, join_hd_lines=False)
        idx = val_subset(len(ds), a.frames, True)
        for decode in decodes:
            t = time.perf_counter()
            pred, gt = predict_with_gt(model, Subset(ds, idx), 8, None, decode)
            r = evaluate(gt, pred)
            ap_ = {k: round(100 * v, 2) for k, v in r.ap.items()}
            result[f"{split}/{decode}"] = {"mAP": round(100 * r.map, 2), "AP": ap_, "frames": len(idx)}
            print(f"{split:6s} {decode:13s} mAP {100 * r.map:6.2f}  " + "  ".join(f"{k} {v:6.2f}" for k, v in ap_.items())
                  + f"  ({len(idx)} frames, {time.perf_counter() - t:.0f} s)", flush=True)  # fmt: skip
    print(json.dumps({"weights": a.weights, "seg_decode_classes": list(cfg.seg_decode_classes),
                      "seg_flip_mean": cfg.seg_flip_mean, **result}))  # fmt: skip


if __name__ == "__main__":
    main()
