"""HPQuery: prior features into the hierarchical queries of a DETR-style mapper (MapTR family).

A mapper's hierarchical query is ``q_ij = q_ins[i] + q_pt[j]`` with ``q_ins`` (N_ins, E) and ``q_pt`` (N_pt, E);
MapTR's E = 2C holds [positional | content] halves. Prior features: UVE instance (B, V, D) and point
(B, V, P, D) features with the vector mask (B, V); point features are resampled along P to N_pt when P != N_pt.
Projections D -> E give ``f_ins`` (B, V, E) and ``f_pt`` (B, V, N_pt, E).

Modes (each at the instance level, the point level, or both):
- ``add``: ``q*_ij = (q_ins[i] + f_ins[i]) + (q_pt[j] + f_pt[i, j])`` for the first min(N_ins, V) queries,
  prior i matched to query i; padded priors add nothing. Output (B, N_ins, N_pt, E).
- ``replace``: those queries' parts are replaced by the prior's: ``q*_ij = f_ins[i] + f_pt[i, j]``. The whole
  E vector, positional half included, comes from the prior, so a replaced query's position (from which the
  mapper predicts its reference points) describes the same prior as its content. Output (B, N_ins, N_pt, E).
- ``concat`` (the paper's best): every learnable query is kept unchanged and V prior queries
  ``f_ins[i] + f_pt[i, j]`` are appended. Output (B, N_ins + V, N_pt, E).

A level that is off keeps the learnable part (for concat's prior rows: zero instance part / the learnable
point queries). ``query_mask`` (B, Q) marks valid rows (a concat row of a padded prior is False): use it as the
decoder's self-attention key padding mask and to drop those rows from matching and outputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from model.uve.config import HPQueryConfig
from model.uve.model import UVEOutput


@dataclass(frozen=True)
class HPQueryOutput:
    queries: Tensor  # (B, Q, N_pt, E); Q = N_ins (add, replace) or N_ins + V (concat)
    query_mask: Tensor  # (B, Q) bool, True = valid query
    num_learnable: int  # rows [0, num_learnable) descend from the learnable queries
    prior_index: Tensor  # (B, Q) long: the prior vector a row carries, -1 for none


class HPQuery(nn.Module):
    def __init__(self, cfg: HPQueryConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or HPQueryConfig()
        self.ins_proj = nn.Linear(cfg.prior_dim, cfg.query_dim) if cfg.instance_level else None
        self.pt_proj = nn.Linear(cfg.prior_dim, cfg.query_dim) if cfg.point_level else None

    def prior_parts(self, prior: UVEOutput) -> tuple[Tensor | None, Tensor | None]:
        """Projected prior features, zero for padded vectors: (B, V, E) and (B, V, N_pt, E)."""
        keep = prior.mask.to(prior.instance.dtype)  # (B, V)
        f_ins = f_pt = None
        if self.ins_proj is not None:
            f_ins = self.ins_proj(prior.instance) * keep[..., None]  # (B, V, E)
        if self.pt_proj is not None:
            pts = prior.points  # (B, V, P, D)
            b, v, p, d = pts.shape
            n_pt = self.cfg.num_points
            if p != n_pt and v > 0:
                pts = (
                    F.interpolate(
                        pts.reshape(b * v, p, d).transpose(1, 2), size=n_pt, mode="linear", align_corners=True
                    )
                    .transpose(1, 2)
                    .reshape(b, v, n_pt, d)
                )
            f_pt = self.pt_proj(pts) * keep[..., None, None]  # (B, V, N_pt, E)
        return f_ins, f_pt

    def forward(self, q_ins: Tensor, q_pt: Tensor, prior: UVEOutput) -> HPQueryOutput:
        """``q_ins`` (N_ins, E), ``q_pt`` (N_pt, E) learnable queries; ``prior`` from the UVE."""
        cfg = self.cfg
        n_ins, e = q_ins.shape
        if q_pt.shape != (cfg.num_points, e) or e != cfg.query_dim:
            raise ValueError(f"expected q_pt ({cfg.num_points}, {cfg.query_dim}) and q_ins (N, {cfg.query_dim})")
        b, v = prior.mask.shape
        f_ins, f_pt = self.prior_parts(prior)
        base = (q_ins[:, None, :] + q_pt[None, :, :]).expand(b, -1, -1, -1)  # (B, N_ins, N_pt, E)
        idx = prior.mask.new_zeros(b, n_ins).long() - 1  # (B, N_ins)

        if cfg.mode == "concat":
            ins = f_ins[:, :, None, :] if f_ins is not None else q_pt.new_zeros(1, 1, 1, e)  # (B, V, 1, E)
            pt = f_pt if f_pt is not None else q_pt[None, None]  # (B, V, N_pt, E)
            prior_rows = (ins + pt).expand(b, v, cfg.num_points, e)  # (B, V, N_pt, E)
            queries = base.new_empty(b, n_ins + v, cfg.num_points, e)
            queries[:, :n_ins] = base  # the learnable queries, values untouched
            queries[:, n_ins:] = prior_rows
            mask = prior.mask.new_ones(b, n_ins + v)
            mask[:, n_ins:] = prior.mask
            prior_idx = idx.new_full((b, n_ins + v), -1)
            prior_idx[:, n_ins:] = _arange(b, v, prior_idx.device).where(prior.mask, -1)
            return HPQueryOutput(queries, mask, n_ins, prior_idx)

        k = min(n_ins, v)  # priors beyond the query count are not used by add / replace
        hit = prior.mask[:, :k]  # (B, k)
        ins_part = q_ins[None, :k, None, :].expand(b, k, 1, e)  # (B, k, 1, E)
        pt_part = q_pt[None, None].expand(b, k, -1, -1)  # (B, k, N_pt, E)
        if cfg.mode == "add":
            if f_ins is not None:
                ins_part = ins_part + f_ins[:, :k, None, :]
            if f_pt is not None:
                pt_part = pt_part + f_pt[:, :k]
        else:  # replace, only where the prior is real
            if f_ins is not None:
                ins_part = ins_part.where(~hit[..., None, None], f_ins[:, :k, None, :])
            if f_pt is not None:
                pt_part = pt_part.where(~hit[..., None, None], f_pt[:, :k])
        queries = base.clone()
        queries[:, :k] = ins_part + pt_part
        idx[:, :k] = _arange(b, k, idx.device).where(hit, -1)
        return HPQueryOutput(queries, prior.mask.new_ones(b, n_ins), n_ins, idx)


def _arange(b: int, n: int, device: torch.device) -> Tensor:
    return torch.arange(n, device=device).expand(b, n)  # (B, n)
