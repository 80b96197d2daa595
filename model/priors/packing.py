"""The one path from a frame's prior vectors to the encoder's batch.

Whoever fetches the priors (PriorBench's reader, the service's store for ``POST /v1/predict``) hands them over
as :class:`~model.priors.vectors.FramePriors` in ``PRIOR_ORDER`` (HD-EX, SD, local maps nearest first). :func:`pad` stacks frames to :class:`PaddedPriors` (B, M, ...) with a mask (training augments these metre
coordinates); :func:`to_prior_batch` turns them into the UVE's :class:`~model.uve.packing.PriorBatch`
(window-normalised points, unit directions, source ids ``sd`` 0 / ``hd`` 1 / ``local`` 2 + rank, score and
age of local maps), capped at ``max_vectors`` per frame. :func:`pack_priors` is both in one call.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from model.conventions import LAYER_HD, LAYER_IDS, LAYER_LOCAL, LAYER_SD
from model.priors.vectors import FramePriors
from model.uve.config import LOCAL_SOURCE_BASE, SOURCE_IDS, UVEConfig
from model.uve.packing import PriorBatch


@dataclass
class PaddedPriors:
    """Frames' priors padded to the batch's largest: ids pad with -1, coordinates and values with 0."""

    points: Tensor  # (B, M, P, 2) ego frame metres
    cls: Tensor  # (B, M) long
    layer: Tensor  # (B, M) long
    local_index: Tensor  # (B, M) long
    score: Tensor  # (B, M) float
    age_days: Tensor  # (B, M) float
    age_valid: Tensor  # (B, M) bool
    mask: Tensor  # (B, M) bool, True = real vector


_PAD = {"cls": -1, "layer": -1, "local_index": -1, "age_valid": False}


def pad_stack(tensors: Sequence[Tensor], value: float) -> tuple[Tensor, Tensor]:
    """Stack along a new batch axis, padding axis 0 of each to the longest; mask (B, L) True = real."""
    n = max((len(t) for t in tensors), default=0)
    shape = (len(tensors), n, *tensors[0].shape[1:])
    out = torch.full(shape, value, dtype=tensors[0].dtype)
    mask = torch.zeros((len(tensors), n), dtype=torch.bool)
    for b, t in enumerate(tensors):
        out[b, : len(t)] = t
        mask[b, : len(t)] = True
    return out, mask


def pad(frames: Sequence[FramePriors]) -> PaddedPriors:
    if not frames:
        raise ValueError("pad: no frames")
    fields: dict[str, Tensor] = {}
    mask = torch.zeros(0)
    for f in dataclasses.fields(FramePriors):
        fields[f.name], mask = pad_stack([torch.from_numpy(getattr(fr, f.name)) for fr in frames], _PAD.get(f.name, 0))
    return PaddedPriors(**fields, mask=mask)


def _directions(xy: Tensor) -> Tensor:
    """(..., P, 2) -> unit vectors to the next point, the last repeating the previous; zeros where degenerate."""
    d = xy[..., 1:, :] - xy[..., :-1, :]
    n = d.norm(dim=-1, keepdim=True)
    d = torch.where(n > 0, d / n.clamp_min(1e-12), torch.zeros_like(d))
    return torch.cat([d, d[..., -1:, :]], dim=-2)


def to_prior_batch(pri: PaddedPriors, u: UVEConfig, max_vectors: int) -> PriorBatch:
    """The UVE's PriorBatch of padded priors: at most ``max_vectors`` per frame, the first ones (``PRIOR_ORDER``)."""
    pts = pri.points.float()  # (B, M, P, 2) metres
    mask = pri.mask  # (B, M)
    b, m = mask.shape
    v = max(1, min(m, max_vectors))
    if pts.shape[2] != u.num_points:  # priors come with NUM_POINTS; resample if the UVE uses another P
        flat = pts.reshape(b * m, -1, 2).transpose(1, 2)
        pts = F.interpolate(flat, size=u.num_points, mode="linear", align_corners=True).transpose(1, 2)
        pts = pts.reshape(b, m, u.num_points, 2)
    layer = pri.layer
    local = layer == LAYER_IDS[LAYER_LOCAL]
    source = torch.where(layer == LAYER_IDS[LAYER_SD], SOURCE_IDS[LAYER_SD], SOURCE_IDS[LAYER_HD])
    source = torch.where(local, LOCAL_SOURCE_BASE + pri.local_index.clamp_min(0), source)
    xy = pts / pts.new_tensor([u.range_x, u.range_y])
    out = PriorBatch(
        xy=xy,  # (B, M, P, 2) window-normalised
        dirs=_directions(pts),  # (B, M, P, 2)
        cls=pri.cls.clamp_min(0),
        source=source,
        score=torch.where(local, pri.score.float(), torch.zeros_like(pri.score.float())),
        score_valid=local & mask,
        age=pri.age_days.float().abs(),
        age_valid=pri.age_valid & mask,
        vec_mask=mask,
        point_flag=torch.zeros(b, m, u.num_points, dtype=torch.bool),
    )
    if m == 0:  # keep one (masked) slot so that shapes stay valid
        return PriorBatch(**{k: torch.zeros((b, 1, *t.shape[2:]), dtype=t.dtype) for k, t in vars(out).items()})
    return out.replace(**{k: t[:, :v] for k, t in vars(out).items()}) if v < m else out


def pack_priors(frames: Sequence[FramePriors], u: UVEConfig, max_vectors: int) -> PriorBatch:
    """Frames' priors -> the UVE's batch: :func:`to_prior_batch` of :func:`pad`."""
    return to_prior_batch(pad(frames), u, max_vectors)
