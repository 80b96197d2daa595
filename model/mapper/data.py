"""PriorBench batches (``model.priorbench.torch_data.collate``) -> the mapper's inputs.

Sweeps become a list of (N_b, 4) tensors, GT becomes :class:`Targets` in window coordinates, and the flat prior
vectors become the UVE's :class:`PriorBatch` (window-normalised points, unit directions, class ids, source ids
``sd`` 0 / ``hd`` 1 / ``local`` 2 + rank, score and age for local maps), capped at ``max_prior_vectors`` in
the order the dataset gives them (HD-EX, SD, then local maps nearest first).
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from model.conventions import LAYER_HD, LAYER_IDS, LAYER_LOCAL, LAYER_SD
from model.mapper.config import MapperConfig
from model.mapper.criterion import Targets
from model.mapper.model import to_unit
from model.uve.config import LOCAL_SOURCE_BASE, SOURCE_IDS
from model.uve.packing import PriorBatch

# The official code's prior order, which decides what survives the vector cap.
PRIOR_ORDER: tuple[str, ...] = (LAYER_HD, LAYER_SD, LAYER_LOCAL)


def sweeps_of(batch: dict[str, Any]) -> list[Tensor]:
    return [s[m] for s, m in zip(batch["sweep"], batch["sweep_mask"], strict=True)]


def targets_of(batch: dict[str, Any], cfg: MapperConfig) -> list[Targets]:
    out = []
    for i in range(len(batch["token"])):
        keep = batch["gt_mask"][i]
        out.append(
            Targets(
                labels=batch["gt_labels"][i][keep],
                orders=to_unit(batch["gt_orders"][i][keep].float(), cfg),
                order_mask=batch["gt_order_mask"][i][keep],
            )
        )
    return out


def _directions(xy: Tensor) -> Tensor:
    """(..., P, 2) -> unit vectors to the next point, the last repeating the previous; zeros where degenerate."""
    d = xy[..., 1:, :] - xy[..., :-1, :]
    n = d.norm(dim=-1, keepdim=True)
    d = torch.where(n > 0, d / n.clamp_min(1e-12), torch.zeros_like(d))
    return torch.cat([d, d[..., -1:, :]], dim=-2)


def priors_of(batch: dict[str, Any], cfg: MapperConfig) -> PriorBatch:
    """The batch's prior vectors as the UVE's padded PriorBatch (at most ``cfg.max_prior_vectors`` per frame)."""
    u = cfg.uve
    pts = batch["prior_points"].float()  # (B, M, P, 2) metres
    mask = batch["prior_mask"]  # (B, M)
    b, m = mask.shape
    v = max(1, min(m, cfg.max_prior_vectors))
    if pts.shape[2] != u.num_points:  # the dataset stores NUM_POINTS; resample if the UVE uses another P
        flat = pts.reshape(b * m, -1, 2).transpose(1, 2)
        pts = F.interpolate(flat, size=u.num_points, mode="linear", align_corners=True).transpose(1, 2)
        pts = pts.reshape(b, m, u.num_points, 2)
    layer = batch["prior_layer"]
    local = layer == LAYER_IDS[LAYER_LOCAL]
    source = torch.where(layer == LAYER_IDS[LAYER_SD], SOURCE_IDS[LAYER_SD], SOURCE_IDS[LAYER_HD])
    source = torch.where(local, LOCAL_SOURCE_BASE + batch["prior_local_index"].clamp_min(0), source)
    xy = pts / pts.new_tensor([u.range_x, u.range_y])
    out = PriorBatch(
        xy=xy,
        dirs=_directions(pts),
        cls=batch["prior_cls"].clamp_min(0),
        source=source,
        score=torch.where(local, batch["prior_score"].float(), torch.zeros_like(batch["prior_score"].float())),
        score_valid=local & mask,
        age=batch["prior_age_days"].float().abs(),
        age_valid=batch["prior_age_valid"] & mask,
        vec_mask=mask,
        point_flag=torch.zeros(b, m, u.num_points, dtype=torch.bool),
    )
    if m == 0:  # keep one (masked) slot so that shapes stay valid
        return PriorBatch(**{k: torch.zeros((b, 1, *t.shape[2:]), dtype=t.dtype) for k, t in vars(out).items()})
    return out.replace(**{k: t[:, :v] for k, t in vars(out).items()}) if v < m else out


def augment(batch: dict[str, Any], flip_y: Tensor, flip_x: Tensor, prior_shift: Tensor, prior_rot: Tensor) -> None:
    """Training augmentation of a collated batch, in place.

    ``flip_y`` / ``flip_x`` (B,) bool mirror the frame's sweep, GT and priors across the x (left <-> right) or the
    y axis (front <-> back): the window is symmetric and target orders hold both directions of every element,
    so a mirrored frame is another valid frame. ``prior_shift`` (B, 2) metres and ``prior_rot`` (B,) radians
    move the priors alone rigidly about the ego origin, as a localisation error would: the mapper has to place
    them from the sweep instead of copying them."""
    sign = torch.ones(len(flip_y), 2)
    sign[:, 1] = torch.where(flip_y, -1.0, 1.0)
    sign[:, 0] = torch.where(flip_x, -1.0, 1.0)
    sw = batch["sweep"]  # (B, N, C): x, y first
    sw[..., :2] = sw[..., :2] * sign[:, None, :].to(sw.dtype)
    for key in ("gt_points", "gt_orders", "prior_points"):  # (B, G, P, 2), (B, G, O, P, 2), (B, M, P, 2)
        t = batch[key]
        shape = (len(sign),) + (1,) * (t.dim() - 2) + (2,)
        batch[key] = t * sign.view(shape).to(t.dtype)
    pts = batch["prior_points"]  # (B, M, P, 2)
    c, s = prior_rot.cos().to(pts.dtype), prior_rot.sin().to(pts.dtype)
    rot = torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)  # (B, 2, 2)
    moved = torch.einsum("bij,bmpj->bmpi", rot, pts) + prior_shift.to(pts.dtype)[:, None, None, :]
    batch["prior_points"] = torch.where(batch["prior_mask"][..., None, None], moved, pts)


def draw_augmentation(
    b: int, flip_p: float, prior_shift_m: float, prior_rot_deg: float, generator: torch.Generator
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The random draws of :func:`augment` for a batch of ``b`` frames (Gaussian prior shift / rotation sd)."""
    flip_y = torch.rand(b, generator=generator) < flip_p
    flip_x = torch.rand(b, generator=generator) < flip_p
    shift = torch.randn(b, 2, generator=generator) * prior_shift_m
    rot = torch.randn(b, generator=generator) * (prior_rot_deg * torch.pi / 180.0)
    return flip_y, flip_x, shift, rot
