"""One-to-one Hungarian matching and the MapTR losses.

Targets per sample (``Targets``): labels (G,), and every permutation-equivalent order of each GT element,
``orders`` (G, O, P, 2) in [0, 1] window coordinates with ``order_mask`` (G, O) (open lines: 2 orders, closed
rings: 2P; padded to a fixed O). Matching cost = w_cls * focal cost + w_pts * L1 to the GT's best order
(MapTR's OrderedPtsL1Cost); scipy's linear_sum_assignment. Losses on every decoder layer: sigmoid focal loss
over all valid queries, L1 of matched points to that best order, and the direction loss (cosine between
consecutive-point directions of prediction and target); plus an optional BEV segmentation loss.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from scipy.optimize import linear_sum_assignment
from torch import Tensor

from model.mapper.config import MapperConfig
from model.mapper.model import MapperOutput, to_unit


@dataclass
class Targets:
    labels: Tensor  # (G,) long
    orders: Tensor  # (G, O, P, 2) in [0, 1]
    order_mask: Tensor  # (G, O) bool


def _focal_cost(logits: Tensor, labels: Tensor, cfg: MapperConfig) -> Tensor:
    """(Q, K) logits, (G,) labels -> (Q, G): focal cost of calling query q class labels[g] (DETR-style)."""
    p = logits.sigmoid()
    a, g = cfg.focal_alpha, cfg.focal_gamma
    neg = (1 - a) * p.pow(g) * -(1 - p + 1e-8).log()
    pos = a * (1 - p).pow(g) * -(p + 1e-8).log()
    return (pos - neg)[:, labels]


def order_distance(pred: Tensor, tgt: Targets) -> Tensor:
    """(Q, P, 2) predictions -> (Q, G, O) mean L1 per point to every order (masked orders: +inf)."""
    d = (pred[:, None, None] - tgt.orders[None]).abs().sum(-1).mean(-1)  # (Q, G, O)
    return d.masked_fill(~tgt.order_mask[None], float("inf"))


@torch.no_grad()
def match(logits: Tensor, points: Tensor, valid: Tensor, tgt: Targets, cfg: MapperConfig) -> tuple[Tensor, Tensor]:
    """One sample: (Q, K), (Q, P, 2), (Q,) valid -> (query index, gt index) of the assignment."""
    g = len(tgt.labels)
    vq = torch.nonzero(valid).squeeze(1)
    if g == 0 or len(vq) == 0:
        empty = torch.zeros(0, dtype=torch.long)
        return empty, empty
    cost = cfg.w_cls * _focal_cost(logits[vq].float(), tgt.labels, cfg)
    cost = cost + cfg.w_pts * order_distance(points[vq].float(), tgt).min(-1).values
    rows, cols = linear_sum_assignment(cost.cpu().numpy())  # min(Q, G) pairs; extra GT stay unmatched
    return vq[torch.as_tensor(rows, dtype=torch.long)], torch.as_tensor(cols, dtype=torch.long)


def _focal_loss(logits: Tensor, target: Tensor, cfg: MapperConfig) -> Tensor:
    p = logits.sigmoid()
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    pt = p * target + (1 - p) * (1 - target)
    a = cfg.focal_alpha * target + (1 - cfg.focal_alpha) * (1 - target)
    return (a * (1 - pt).pow(cfg.focal_gamma) * ce).sum()


def _directions(points: Tensor) -> Tensor:
    return points[..., 1:, :] - points[..., :-1, :]  # (..., P-1, 2)


def seg_targets(tgt_list: list[Targets], cfg: MapperConfig, hw: tuple[int, int]) -> Tensor:
    """(B, K, h, w) rasters of the GT elements: BEV cells within half the line width of a GT segment."""
    h, w = hw
    cu = (torch.arange(h, dtype=torch.float32) + 0.5) / h  # cell centres, u along H
    cv = (torch.arange(w, dtype=torch.float32) + 0.5) / w
    centres = torch.stack(torch.meshgrid(cu, cv, indexing="ij"), -1).view(-1, 2)  # (h*w, 2)
    scale = torch.tensor([2 * cfg.range_x, 2 * cfg.range_y])
    out = torch.zeros(len(tgt_list), cfg.num_classes, h * w)
    half = cfg.seg_line_width_m / 2 + 0.5 * 2 * cfg.range_x / h  # half width plus half a cell
    for i, t in enumerate(tgt_list):
        if len(t.labels) == 0:
            continue
        pts = t.orders[:, 0] * scale  # (G, P, 2) metres from the window corner
        a, b = pts[:, :-1].reshape(-1, 2), pts[:, 1:].reshape(-1, 2)  # (S, 2)
        seg_label = t.labels[:, None].expand(-1, pts.shape[1] - 1).reshape(-1)
        c = centres * scale  # (h*w, 2)
        ab = b - a
        tpar = (((c[:, None] - a[None]) * ab[None]).sum(-1) / (ab * ab).sum(-1).clamp(min=1e-9)).clamp(0, 1)
        dist = (c[:, None] - (a[None] + tpar[..., None] * ab[None])).norm(dim=-1)  # (h*w, S)
        near = dist <= half
        for k in range(cfg.num_classes):
            sel = seg_label == k
            if bool(sel.any()):
                out[i, k] = near[:, sel].any(-1).float()
    return out.view(len(tgt_list), cfg.num_classes, h, w)


def criterion(out: MapperOutput, targets: list[Targets], cfg: MapperConfig) -> dict[str, Tensor]:
    """Total loss and its parts (summed over decoder layers, normalised by the number of GT elements)."""
    b = len(targets)
    num_gt = max(1, sum(len(t.labels) for t in targets))
    parts = {"cls": out.logits[0].new_zeros(()), "pts": out.logits[0].new_zeros(()), "dir": out.logits[0].new_zeros(())}
    for logits, points in zip(out.logits, out.points, strict=True):
        for i in range(b):
            t = targets[i]
            qi, gi = match(logits[i], points[i], out.query_mask[i], t, cfg)
            valid = out.query_mask[i]
            cls_t = torch.zeros_like(logits[i])
            cls_t[qi, t.labels[gi]] = 1.0
            parts["cls"] = parts["cls"] + _focal_loss(logits[i][valid], cls_t[valid], cfg) / num_gt
            if len(qi) == 0:
                continue
            pred = points[i, qi]  # (M, P, 2)
            d = order_distance(pred.detach(), Targets(t.labels[gi], t.orders[gi], t.order_mask[gi]))  # (M, M, O)
            best = d[torch.arange(len(qi)), torch.arange(len(qi))].argmin(-1)  # (M,) best order per match
            tgt_pts = t.orders[gi, best]  # (M, P, 2)
            parts["pts"] = parts["pts"] + (pred - tgt_pts).abs().sum() / (num_gt * cfg.num_points)
            cos = F.cosine_similarity(_directions(pred), _directions(tgt_pts), dim=-1, eps=1e-8)  # (M, P-1)
            parts["dir"] = parts["dir"] + (1 - cos).sum() / num_gt
    total = cfg.w_cls * parts["cls"] + cfg.w_pts * parts["pts"] + cfg.w_dir * parts["dir"]
    if out.seg is not None and cfg.w_seg > 0:
        seg_t = seg_targets(targets, cfg, tuple(out.seg.shape[-2:])).to(out.seg.device)  # type: ignore[arg-type]
        parts["seg"] = F.binary_cross_entropy_with_logits(out.seg, seg_t, pos_weight=out.seg.new_tensor(4.0))
        total = total + cfg.w_seg * parts["seg"]
    parts["total"] = total
    return parts


def targets_from_gt(labels: np.ndarray, orders_m: np.ndarray, order_mask: np.ndarray, cfg: MapperConfig) -> Targets:
    """GT in metres (``model.worlds.gt.FrameGT``'s labels, orders (G, O, P, 2), mask) -> Targets."""
    orders = torch.as_tensor(np.asarray(orders_m, dtype=np.float32))
    mask = torch.as_tensor(np.asarray(order_mask, dtype=bool))
    if len(labels) == 0:
        orders, mask = orders.reshape(0, 1, cfg.num_points, 2), mask.reshape(0, 1)
    return Targets(torch.as_tensor(np.asarray(labels, dtype=np.int64)), to_unit(orders, cfg), mask)
