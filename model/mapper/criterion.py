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


def _mean_l1(a: Tensor, b: Tensor) -> Tensor:
    """(..., P, 2) x (..., P, 2) -> (...): mean over points of the L1 distance (MapTR's point cost)."""
    return (a - b).abs().sum(-1).mean(-1)


def order_distance(pred: Tensor, tgt: Targets) -> Tensor:
    """(Q, P, 2) predictions -> (Q, G) mean L1 per point to each GT's best order.

    Only the valid orders are compared (lines have 2 of the padded 2P), then reduced per GT."""
    g, o = tgt.order_mask.shape
    valid = tgt.order_mask.reshape(-1).nonzero().squeeze(1)  # (N,) flat (g, o) indices
    d = _mean_l1(pred[:, None], tgt.orders.reshape(g * o, *tgt.orders.shape[2:])[valid][None])  # (Q, N)
    out = d.new_full((len(pred), g), float("inf"))
    return out.scatter_reduce(1, (valid // o).expand(len(pred), -1), d, reduce="amin")


def best_orders(pred: Tensor, orders: Tensor, order_mask: Tensor) -> Tensor:
    """(M, P, 2) matched predictions, their GT's (M, O, P, 2) orders and (M, O) mask -> (M,) nearest order."""
    d = _mean_l1(pred[:, None], orders)  # (M, O)
    return d.masked_fill(~order_mask, float("inf")).argmin(-1)


@torch.no_grad()
def match(logits: Tensor, points: Tensor, valid: Tensor, tgt: Targets, cfg: MapperConfig) -> tuple[Tensor, Tensor]:
    """One sample: (Q, K), (Q, P, 2), (Q,) valid -> (query index, gt index) of the assignment."""
    g = len(tgt.labels)
    vq = torch.nonzero(valid).squeeze(1)
    if g == 0 or len(vq) == 0:
        empty = torch.zeros(0, dtype=torch.long)
        return empty, empty
    cost = cfg.w_cls * _focal_cost(logits[vq].float(), tgt.labels, cfg)
    cost = cost + cfg.w_pts * order_distance(points[vq].float(), tgt)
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
    """(B, K, h, w) rasters of the GT elements: BEV cells within half the line width of a GT segment.

    Each segment is tested only against the cells of its bounding box grown by that half width (a cell
    nearer than that lies there), not against the whole grid."""
    h, w = hw
    scale = torch.tensor([2 * cfg.range_x, 2 * cfg.range_y])
    cu = (torch.arange(h, dtype=torch.float32) + 0.5) / h * scale[0]  # cell centres (m), u along H
    cv = (torch.arange(w, dtype=torch.float32) + 0.5) / w * scale[1]
    cell = scale / torch.tensor([h, w], dtype=torch.float32)
    half = cfg.seg_line_width_m / 2 + 0.5 * 2 * cfg.range_x / h  # half width plus half a cell
    top = torch.tensor([h - 1, w - 1])
    out = torch.zeros(len(tgt_list), cfg.num_classes, h * w)
    for i, t in enumerate(tgt_list):
        if len(t.labels) == 0:
            continue
        pts = t.orders[:, 0] * scale  # (G, P, 2) metres from the window corner
        a, b = pts[:, :-1].reshape(-1, 2), pts[:, 1:].reshape(-1, 2)  # (S, 2)
        seg_label = t.labels[:, None].expand(-1, pts.shape[1] - 1).reshape(-1)
        # One spare cell each side keeps centres exactly at the box edge.
        lo = (torch.floor((torch.minimum(a, b) - half) / cell - 0.5).long() - 1).clamp(min=0)
        hi = torch.minimum(torch.ceil((torch.maximum(a, b) + half) / cell - 0.5).long() + 1, top)
        span = (hi - lo + 1).clamp(min=0)
        ku, kv = (int(k) for k in span.max(0).values)
        iu = lo[:, 0, None] + torch.arange(ku)  # (S, ku)
        iv = lo[:, 1, None] + torch.arange(kv)  # (S, kv)
        inside = (iu <= hi[:, 0, None])[:, :, None] & (iv <= hi[:, 1, None])[:, None, :]  # (S, ku, kv)
        iu, iv = iu.clamp(max=h - 1), iv.clamp(max=w - 1)
        c = torch.stack(torch.broadcast_tensors(cu[iu][:, :, None], cv[iv][:, None, :]), -1)  # (S, ku, kv, 2)
        a3, ab = a[:, None, None], (b - a)[:, None, None]
        tpar = (((c - a3) * ab).sum(-1) / (ab * ab).sum(-1).clamp(min=1e-9)).clamp(0, 1)
        dist = (c - (a3 + tpar[..., None] * ab)).norm(dim=-1)  # (S, ku, kv)
        near = (dist <= half) & inside
        flat = iu[:, :, None] * w + iv[:, None, :]  # (S, ku, kv) cell index
        for k in range(cfg.num_classes):
            sel = near & (seg_label == k)[:, None, None]
            out[i, k, flat[sel]] = 1.0
    return out.view(len(tgt_list), cfg.num_classes, h, w)


def repeat_targets(t: Targets, k: int) -> Targets:
    """The GT of a sample repeated ``k`` times (MapTRv2's one-to-many targets)."""
    return Targets(t.labels.repeat(k), t.orders.repeat(k, 1, 1, 1), t.order_mask.repeat(k, 1))


def criterion(out: MapperOutput, targets: list[Targets], cfg: MapperConfig) -> dict[str, Tensor]:
    """Total loss and its parts (summed over decoder layers, normalised by the number of GT elements); with a
    one-to-many group (``out.aux``) its parts are added as ``aux_*`` and weighted by ``cfg.w_aux``."""
    parts = _set_losses(out, targets, cfg)
    total = cfg.w_cls * parts["cls"] + cfg.w_pts * parts["pts"] + cfg.w_dir * parts["dir"]
    if out.aux is not None:
        aux = _set_losses(out.aux, [repeat_targets(t, cfg.aux_repeat) for t in targets], cfg)
        total = total + cfg.w_aux * (cfg.w_cls * aux["cls"] + cfg.w_pts * aux["pts"] + cfg.w_dir * aux["dir"])
        parts.update({f"aux_{k}": v for k, v in aux.items()})
    if out.seg is not None and cfg.w_seg > 0:
        seg_t = seg_targets(targets, cfg, tuple(out.seg.shape[-2:])).to(out.seg.device)  # type: ignore[arg-type]
        parts["seg"] = F.binary_cross_entropy_with_logits(out.seg, seg_t, pos_weight=out.seg.new_tensor(4.0))
        total = total + cfg.w_seg * parts["seg"]
    parts["total"] = total
    return parts


def _set_losses(out: MapperOutput, targets: list[Targets], cfg: MapperConfig) -> dict[str, Tensor]:
    """Classification, point and direction losses of one query group, matched one-to-one to ``targets``."""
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
            best = best_orders(pred.detach(), t.orders[gi], t.order_mask[gi])  # (M,)
            tgt_pts = t.orders[gi, best]  # (M, P, 2)
            parts["pts"] = parts["pts"] + (pred - tgt_pts).abs().sum() / (num_gt * cfg.num_points)
            cos = F.cosine_similarity(_directions(pred), _directions(tgt_pts), dim=-1, eps=1e-8)  # (M, P-1)
            parts["dir"] = parts["dir"] + (1 - cos).sum() / num_gt
    return parts


def targets_from_gt(labels: np.ndarray, orders_m: np.ndarray, order_mask: np.ndarray, cfg: MapperConfig) -> Targets:
    """GT in metres (``model.worlds.gt.FrameGT``'s labels, orders (G, O, P, 2), mask) -> Targets."""
    orders = torch.as_tensor(np.asarray(orders_m, dtype=np.float32))
    mask = torch.as_tensor(np.asarray(order_mask, dtype=bool))
    if len(labels) == 0:
        orders, mask = orders.reshape(0, 1, cfg.num_points, 2), mask.reshape(0, 1)
    return Targets(torch.as_tensor(np.asarray(labels, dtype=np.int64)), to_unit(orders, cfg), mask)
