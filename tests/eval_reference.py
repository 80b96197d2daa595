"""A deliberately plain per-pair evaluator (shapely buffer per pair, full distance matrix per pair, Python
greedy loop) that the fast evaluator must agree with. Written from the protocol text, not from any code, and
importing nothing of the project: its resampling, AP and constants are its own."""

from __future__ import annotations

from typing import Any

import numpy as np
import shapely
from scipy.spatial.distance import cdist

# The protocol's constants, written here rather than imported (tests/test_eval_reference_independent.py checks
# that they equal the project's): classes and ids, 100 evaluation points, a 2 m flat-capped buffer.
HD_CLASSES = ("ped_crossing", "divider", "boundary")
LABEL_IDS = {"ped_crossing": 0, "divider": 1, "boundary": 2}
NUM_EVAL_POINTS = 100
BUFFER_RADIUS_M = 2.0


def _resample_plain(p: np.ndarray, num: int) -> np.ndarray:
    """``num`` points evenly spaced by arc length, walking the segments one by one."""
    seg = [float(np.hypot(*(p[k + 1] - p[k]))) for k in range(len(p) - 1)]
    total = sum(seg)
    if len(p) == 1 or total == 0.0:
        return np.repeat(p[:1], num, axis=0)
    out, k, start = [], 0, 0.0  # segment index and the arc length at its start
    for i in range(num):
        s = total * i / (num - 1)
        while k < len(seg) - 1 and (seg[k] == 0.0 or start + seg[k] < s):
            start += seg[k]
            k += 1
        f = 0.0 if seg[k] == 0.0 else min(max((s - start) / seg[k], 0.0), 1.0)
        out.append(p[k] + f * (p[k + 1] - p[k]))
    return np.asarray(out)


def _voc_ap_plain(recall: np.ndarray, precision: np.ndarray) -> float:
    """VOC "area" AP from its definition: sum over distinct recall steps of (step width) x (the best precision
    at this or any higher recall)."""
    ap, prev = 0.0, 0.0
    for i, r in enumerate(recall):
        if r > prev:
            ap += (r - prev) * float(max(precision[i:]))
            prev = r
    return ap


def _resample(points, is_pred):
    p = np.asarray(points, dtype=np.float64)
    if is_pred and len(p) == NUM_EVAL_POINTS:
        return p
    return _resample_plain(p, NUM_EVAL_POINTS)


def _ids(labels):
    return [LABEL_IDS[lab] if isinstance(lab, str) else int(lab) for lab in labels]


def reference_evaluate(gt: list[Any], pred: list[Any], thresholds=(0.5, 1.0, 1.5)) -> dict:
    by_token = {s.token: s for s in pred}
    scores_of: dict[int, list[float]] = {c: [] for c in range(len(HD_CLASSES))}
    tp_of: dict[int, list[list[bool]]] = {c: [] for c in range(len(HD_CLASSES))}
    num_gt_of = dict.fromkeys(range(len(HD_CLASSES)), 0)
    for g in gt:
        p = by_token[g.token]
        g_ids, p_ids = _ids(g.labels), _ids(p.labels)
        for c in range(len(HD_CLASSES)):
            gl = [_resample(pts, False) for lab, pts in zip(g_ids, g.points, strict=True) if lab == c]
            pairs = enumerate(zip(p_ids, p.points, strict=True))
            rows = [(i, np.asarray(pts)) for i, (lab, pts) in pairs if lab == c and len(np.asarray(pts)) >= 2]
            given = list(p.scores if p.scores is not None else [])
            pl = [_resample(pts, True) for _, pts in rows]
            sc = np.array([given[i] for i, _ in rows], dtype=np.float64)
            num_gt_of[c] += len(gl)
            tp = np.zeros((len(pl), len(thresholds)), dtype=bool)
            if gl and pl:
                sim = np.full((len(pl), len(gl)), -100.0)
                bp = [shapely.LineString(x).buffer(BUFFER_RADIUS_M, cap_style="flat", join_style="mitre") for x in pl]
                bg = [shapely.LineString(x).buffer(BUFFER_RADIUS_M, cap_style="flat", join_style="mitre") for x in gl]
                for i in range(len(pl)):
                    for j in range(len(gl)):
                        if bp[i].intersects(bg[j]):
                            d = cdist(pl[i], gl[j])
                            sim[i, j] = -(d.min(axis=1).mean() + d.min(axis=0).mean()) / 2
                best, arg = sim.max(axis=1), sim.argmax(axis=1)
                for t, thr in enumerate(thresholds):
                    taken = np.zeros(len(gl), dtype=bool)
                    for i in np.argsort(-sc, kind="stable"):
                        if best[i] >= -thr and not taken[arg[i]]:
                            taken[arg[i]] = True
                            tp[i, t] = True
            scores_of[c].extend(sc.tolist())
            tp_of[c].extend(tp.tolist())
    out: dict = {"AP": {}, "AP_per_threshold": {repr(float(t)): {} for t in thresholds}}
    for c, name in enumerate(HD_CLASSES):
        num_gt = num_gt_of[c]
        scores = np.array(scores_of[c])
        tps = np.array(tp_of[c], dtype=bool).reshape(-1, len(thresholds))
        aps = []
        for t, thr in enumerate(thresholds):
            if num_gt == 0 or len(scores) == 0:
                ap = 0.0
            else:
                order = np.argsort(-scores, kind="stable")
                hit = tps[order, t]
                ctp, cfp = np.cumsum(hit), np.cumsum(~hit)
                ap = _voc_ap_plain(ctp / num_gt, ctp / (ctp + cfp))
            out["AP_per_threshold"][repr(float(thr))][name] = ap
            aps.append(ap)
        out["AP"][name] = float(np.mean(aps))
    out["mAP"] = float(np.mean(list(out["AP"].values())))
    return out
