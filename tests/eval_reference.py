"""A deliberately plain per-pair evaluator (shapely buffer per pair, full distance matrix per pair, Python
greedy loop) that the fast evaluator must agree with. Written from the protocol text, not from any code."""

from __future__ import annotations

import numpy as np
import shapely
from scipy.spatial.distance import cdist

from model.conventions import HD_CLASSES, LABEL_IDS
from model.evaluation.constants import BUFFER_RADIUS_M, NUM_EVAL_POINTS
from model.evaluation.evaluator import voc_area_ap
from model.evaluation.samples import Sample
from model.geometry.resample import resample_polyline


def _resample(points, is_pred):
    p = np.asarray(points, dtype=np.float64)
    if is_pred and len(p) == NUM_EVAL_POINTS:
        return p
    return resample_polyline(p, NUM_EVAL_POINTS)


def _ids(labels):
    return [LABEL_IDS[lab] if isinstance(lab, str) else int(lab) for lab in labels]


def reference_evaluate(gt: list[Sample], pred: list[Sample], thresholds=(0.5, 1.0, 1.5)) -> dict:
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
                ap = voc_area_ap(ctp / num_gt, ctp / (ctp + cfp))
            out["AP_per_threshold"][repr(float(thr))][name] = ap
            aps.append(ap)
        out["AP"][name] = float(np.mean(aps))
    out["mAP"] = float(np.mean(list(out["AP"].values())))
    return out
