"""PriorBench batches (``model.priorbench.torch_data.Batch``) -> the mapper's inputs.

Sweeps become a list of (N_b, C) tensors, GT becomes :class:`Targets` in window coordinates, and the padded
priors become the UVE's :class:`PriorBatch` through the one packer (``model.priors.packing.to_prior_batch``:
capped at ``max_prior_vectors`` in ``PRIOR_ORDER``, HD-EX, SD, then local maps nearest first).
"""

from __future__ import annotations

import dataclasses

import torch
from torch import Tensor

from model.mapper.config import MapperConfig
from model.mapper.criterion import Targets
from model.mapper.model import to_unit
from model.priorbench.torch_data import Batch
from model.priors.packing import to_prior_batch
from model.uve.packing import PriorBatch


def sweeps_of(batch: Batch) -> list[Tensor]:
    return [s[m] for s, m in zip(batch.sweep, batch.sweep_mask, strict=True)]


def targets_of(batch: Batch, cfg: MapperConfig) -> list[Targets]:
    out = []
    for i in range(len(batch)):
        keep = batch.gt_mask[i]
        out.append(
            Targets(
                labels=batch.gt_labels[i][keep],
                orders=to_unit(batch.gt_orders[i][keep].float(), cfg),
                order_mask=batch.gt_order_mask[i][keep],
            )
        )
    return out


def priors_of(batch: Batch, cfg: MapperConfig) -> PriorBatch:
    """The batch's priors as the UVE's padded PriorBatch (at most ``cfg.max_prior_vectors`` per frame)."""
    return to_prior_batch(batch.priors, cfg.uve, cfg.max_prior_vectors)


def withhold_layer(batch: Batch, layer: int, drop: Tensor) -> None:
    """The frames where ``drop`` (B,) bool lose every prior vector of ``layer`` (a ``LAYER_IDS`` id), in place.
    The vectors left move up in their order, so that the packer's cap (``max_prior_vectors``, the first ones)
    now takes in those that came after the withheld layer: a frame without its HD map gets more local maps."""
    pri = batch.priors
    keep = pri.mask & ~((pri.layer == layer) & drop[:, None])  # (B, M)
    order = torch.argsort((~keep).to(torch.int8), dim=1, stable=True)  # kept first, in their order

    def gathered(t: Tensor) -> Tensor:  # (B, M, ...) along M
        return t.gather(1, order.view(*order.shape, *(1,) * (t.dim() - 2)).expand_as(t))

    fields = {f.name: gathered(getattr(pri, f.name)) for f in dataclasses.fields(pri) if f.name != "mask"}
    batch.priors = dataclasses.replace(pri, **fields, mask=keep.gather(1, order))


def _rotation(theta: Tensor, dtype: torch.dtype) -> Tensor:
    c, s = theta.cos().to(dtype), theta.sin().to(dtype)
    return torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)  # (B, 2, 2)


def augment(
    batch: Batch,
    flip_y: Tensor,
    flip_x: Tensor,
    prior_shift: Tensor,
    prior_rot: Tensor,
    frame_rot: Tensor | None = None,
) -> None:
    """Training augmentation of a collated batch, in place.

    ``flip_y`` / ``flip_x`` (B,) bool mirror the frame's sweep, GT and priors across the x (left <-> right) or the
    y axis (front <-> back): the window is symmetric and target orders hold both directions of every element,
    so a mirrored frame is another valid frame. ``prior_shift`` (B, 2) metres and ``prior_rot`` (B,) radians
    move the priors alone rigidly about the ego origin, as a localisation error would: the mapper has to place
    them from the sweep instead of copying them. ``frame_rot`` (B,) radians turns the whole frame (sweep, GT and
    priors) about the ego origin first, so that a place's layout is not always seen at one heading: the sweep
    reaches beyond the window and fills the turned corners, the GT is clipped to the window, so a few corner
    cells lose their GT (small angles keep that a sliver)."""
    if frame_rot is not None and bool((frame_rot != 0).any()):
        _rotate_frame(batch, frame_rot)
    sign = torch.ones(len(flip_y), 2)
    sign[:, 1] = torch.where(flip_y, -1.0, 1.0)
    sign[:, 0] = torch.where(flip_x, -1.0, 1.0)
    sw = batch.sweep  # (B, N, C): x, y first
    sw[..., :2] = sw[..., :2] * sign[:, None, :].to(sw.dtype)

    def mirrored(t: Tensor) -> Tensor:  # (B, G, P, 2), (B, G, O, P, 2), (B, M, P, 2)
        shape = (len(sign),) + (1,) * (t.dim() - 2) + (2,)
        return t * sign.view(shape).to(t.dtype)

    batch.gt_points, batch.gt_orders = mirrored(batch.gt_points), mirrored(batch.gt_orders)
    pts = mirrored(batch.priors.points)  # (B, M, P, 2)
    _move_priors(batch, pts, prior_rot, prior_shift)


def _move_priors(batch: Batch, pts: Tensor, theta: Tensor, shift: Tensor | None = None) -> None:
    """``pts`` (B, M, P, 2) turned by ``theta`` (B,) about the ego origin and moved by ``shift`` (B, 2) become the
    priors' points; padded rows keep theirs."""
    moved = torch.einsum("bij,bmpj->bmpi", _rotation(theta, pts.dtype), pts)
    if shift is not None:
        moved = moved + shift.to(pts.dtype)[:, None, None, :]
    batch.priors = dataclasses.replace(batch.priors, points=torch.where(batch.priors.mask[..., None, None], moved, pts))


def _rotate_frame(batch: Batch, theta: Tensor) -> None:
    sw = batch.sweep  # (B, N, C)
    sw[..., :2] = torch.einsum("bij,bnj->bni", _rotation(theta, sw.dtype), sw[..., :2])
    rot = _rotation(theta, batch.gt_points.dtype)
    batch.gt_points = torch.einsum("bij,bgpj->bgpi", rot, batch.gt_points)
    turned = torch.einsum("bij,bgopj->bgopi", rot, batch.gt_orders)
    batch.gt_orders = torch.where(batch.gt_order_mask[..., None, None], turned, batch.gt_orders)  # padding stays
    _move_priors(batch, batch.priors.points, theta)


def draw_augmentation(
    b: int,
    flip_p: float,
    prior_shift_m: float,
    prior_rot_deg: float,
    generator: torch.Generator,
    frame_rot_deg: float = 0.0,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """The random draws of :func:`augment` for a batch of ``b`` frames (Gaussian prior shift / rotation sd,
    Gaussian frame rotation sd). Without a frame rotation nothing more is drawn, so runs without it keep their
    stream."""
    flip_y = torch.rand(b, generator=generator) < flip_p
    flip_x = torch.rand(b, generator=generator) < flip_p
    shift = torch.randn(b, 2, generator=generator) * prior_shift_m
    rot = torch.randn(b, generator=generator) * (prior_rot_deg * torch.pi / 180.0)
    frame = (
        torch.randn(b, generator=generator) * (frame_rot_deg * torch.pi / 180.0)
        if frame_rot_deg > 0
        else torch.zeros(b)
    )
    return flip_y, flip_x, shift, rot, frame
