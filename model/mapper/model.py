"""The prior-aware online mapper: LiDAR BEV + MapTR-style hierarchical-query decoder + PriorDrive priors.

    sweeps -> pillarize (B, F, H, W) -> BEVEncoder (B, C, h, w)          (or precomputed BEV features)
    priors -> UVE (or per-layer MLPs) -> HPQuery with q_ins (N, 2C), q_pt (P, 2C) -> queries (B, Q, P, 2C)
    queries = [positional | content]; reference points = sigmoid(Linear(positional))       # (B, Q, P, 2)
    (cfg.proposals) + rows started at the vectorized BEV segmentation's elements            # (B, M, P, 2)
    L x decoder layer:
        inter-instance self-attention (B*P, Q, C), intra-instance self-attention (B*Q, P, C),
        deformable cross-attention to the BEV (grid_sample at reference points + learned offsets),
        FFN, point refinement ref = sigmoid(logit(ref) + delta), class logits from the mean over points.
    outputs per layer: logits (B, Q, K), points (B, Q, P, 2) in [0, 1] window coordinates.

Normalised coordinates: u = (x + range_x) / (2 range_x) along the grid rows, v = (y + range_y) / (2 range_y).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from model.conventions import LABEL_IDS
from model.mapper.bev import BEVEncoder, pillarize
from model.mapper.config import MapperConfig
from model.mapper.vectorize import Element, VectorizeConfig, vectorize
from model.uve.config import HPQueryConfig, source_id
from model.uve.hpquery import HPQuery
from model.uve.model import UVE, UVEOutput, build_uve
from model.uve.packing import PriorBatch
from model.weights import shipped_path

EPS = 1e-5


def inverse_sigmoid(x: Tensor) -> Tensor:
    x = x.clamp(EPS, 1 - EPS)
    return torch.log(x / (1 - x))


def to_unit(points_m: Tensor, cfg: MapperConfig) -> Tensor:
    """Ego metres (..., 2) -> window coordinates in [0, 1]."""
    scale = points_m.new_tensor([2 * cfg.range_x, 2 * cfg.range_y])
    offset = points_m.new_tensor([cfg.range_x, cfg.range_y])
    return (points_m + offset) / scale


def to_metres(points_unit: Tensor, cfg: MapperConfig) -> Tensor:
    scale = points_unit.new_tensor([2 * cfg.range_x, 2 * cfg.range_y])
    offset = points_unit.new_tensor([cfg.range_x, cfg.range_y])
    return points_unit * scale - offset


@dataclass
class MapperOutput:
    logits: list[Tensor]  # per decoder layer (B, Q, K)
    points: list[Tensor]  # per decoder layer (B, Q, P, 2) in [0, 1]
    query_mask: Tensor  # (B, Q) bool
    seg: Tensor | None  # (B, K, h, w) auxiliary BEV segmentation logits
    aux: MapperOutput | None = None  # the one-to-many group's outputs (training only; cfg.aux_queries)


class PriorMLP(nn.Module):
    """The "without UVE" ablation: one MLP per prior layer (sd / hd / local) over each vector's flattened
    points, giving instance features, and a shared point MLP giving point features; no attention at all."""

    def __init__(self, cfg: MapperConfig) -> None:
        super().__init__()
        u = cfg.uve
        d, p = u.dim, u.num_points
        self.per_layer = nn.ModuleList(
            nn.Sequential(nn.Linear(p * 4 + u.num_types, 2 * d), nn.ReLU(), nn.Linear(2 * d, d)) for _ in range(3)
        )
        self.point = nn.Sequential(nn.Linear(4 + d, d), nn.ReLU(), nn.Linear(d, d))
        self.num_types, self.dim = u.num_types, d
        self.local_base = source_id("local", 0)

    def forward(self, batch: PriorBatch) -> UVEOutput:
        b, v, p = batch.shape
        pts = torch.cat([batch.xy, batch.dirs], dim=-1)  # (B, V, P, 4)
        flat = torch.cat([pts.flatten(2), F.one_hot(batch.cls, self.num_types).float()], dim=-1)
        layer = batch.source.clamp(max=self.local_base)  # sd 0, hd 1, every local map 2
        inst = flat.new_zeros(b, v, self.dim)
        for k, mlp in enumerate(self.per_layer):
            inst = torch.where((layer == k)[..., None], mlp(flat), inst)  # (B, V, D)
        point = self.point(torch.cat([pts, inst[:, :, None].expand(b, v, p, -1)], dim=-1))  # (B, V, P, D)
        keep = batch.vec_mask[..., None].to(inst.dtype)
        return UVEOutput(instance=inst * keep, points=point * keep[..., None], mask=batch.vec_mask)


class DeformableCrossAttention(nn.Module):
    """Each query point samples the BEV at its reference point plus ``sample_points`` learned offsets per head
    (bilinear, grid_sample) and sums them with learned softmax weights (Deformable DETR, single level)."""

    def __init__(self, cfg: MapperConfig) -> None:
        super().__init__()
        self.heads, self.k = cfg.heads, cfg.sample_points
        c = cfg.dim
        self.value = nn.Linear(c, c)
        self.offsets = nn.Linear(c, self.heads * self.k * 2)
        self.weights = nn.Linear(c, self.heads * self.k)
        self.out = nn.Linear(c, c)
        h, w = cfg.grid_hw
        # offsets are learned in cells of the out_stride grid, roughly (with fine_bev too: an --init checkpoint
        # without it then samples where it did)
        self.offset_scale = cfg.out_stride / max(h, w)
        nn.init.zeros_(self.offsets.weight)
        with torch.no_grad():  # initial offsets on a small ring around the reference point, as Deformable DETR
            ang = torch.arange(self.heads * self.k, dtype=torch.float32) * (2 * math.pi / (self.heads * self.k))
            self.offsets.bias.copy_(torch.stack([ang.cos(), ang.sin()], -1).flatten() * 2.0)
        nn.init.zeros_(self.weights.weight)
        nn.init.zeros_(self.weights.bias)

    def forward(self, query: Tensor, ref: Tensor, bev: Tensor) -> Tensor:
        """query (B, N, C), ref (B, N, 2) in [0, 1] (u along H, v along W), bev (B, C, H, W) -> (B, N, C)."""
        b, n, c = query.shape
        hh, k = self.heads, self.k
        _, _, h, w = bev.shape
        value = self.value(bev.flatten(2).transpose(1, 2))  # (B, H*W, C)
        value = value.transpose(1, 2).reshape(b * hh, c // hh, h, w)  # (B*heads, C/heads, H, W)
        off = self.offsets(query).view(b, n, hh, k, 2) * self.offset_scale  # (B, N, heads, K, 2)
        attn = self.weights(query).view(b, n, hh, k).softmax(-1)  # (B, N, heads, K)
        loc = ref[:, :, None, None, :] + off  # (B, N, heads, K, 2) as (u, v)
        grid = torch.stack([loc[..., 1], loc[..., 0]], dim=-1) * 2 - 1  # grid_sample wants (x=W, y=H) in [-1, 1]
        grid = grid.permute(0, 2, 1, 3, 4).reshape(b * hh, n, k, 2)  # (B*heads, N, K, 2)
        sampled = F.grid_sample(value, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
        # sampled: (B*heads, C/heads, N, K)
        attn = attn.permute(0, 2, 1, 3).reshape(b * hh, 1, n, k)
        out = (sampled * attn).sum(-1)  # (B*heads, C/heads, N)
        out = out.view(b, hh, c // hh, n).permute(0, 3, 1, 2).reshape(b, n, c)
        return self.out(out)


class DecoderLayer(nn.Module):
    def __init__(self, cfg: MapperConfig) -> None:
        super().__init__()
        c = cfg.dim
        self.inter = nn.MultiheadAttention(c, cfg.heads, dropout=cfg.dropout, batch_first=True)
        self.intra = nn.MultiheadAttention(c, cfg.heads, dropout=cfg.dropout, batch_first=True)
        self.cross = DeformableCrossAttention(cfg)
        self.ffn = nn.Sequential(
            nn.Linear(c, cfg.ffn_dim), nn.ReLU(), nn.Dropout(cfg.dropout), nn.Linear(cfg.ffn_dim, c)
        )
        self.norms = nn.ModuleList(nn.LayerNorm(c) for _ in range(4))
        self.drop = nn.Dropout(cfg.dropout)

    def forward(self, x: Tensor, pos: Tensor, ref: Tensor, bev: Tensor, key_pad: Tensor | None) -> Tensor:
        """x, pos (B, Q, P, C); ref (B, Q, P, 2); key_pad (B, Q) True = ignore (post-LN, as DETR)."""
        b, q, p, c = x.shape
        # across instances, for every point index j
        t = (x + pos).transpose(1, 2).reshape(b * p, q, c)  # (B*P, Q, C)
        v = x.transpose(1, 2).reshape(b * p, q, c)
        mask = None if key_pad is None else key_pad[:, None].expand(b, p, q).reshape(b * p, q)
        y, _ = self.inter(t, t, v, key_padding_mask=mask, need_weights=False)
        x = self.norms[0](x + self.drop(y.view(b, p, q, c).transpose(1, 2)))
        # within an instance
        t = (x + pos).reshape(b * q, p, c)  # (B*Q, P, C)
        y, _ = self.intra(t, t, x.reshape(b * q, p, c), need_weights=False)
        x = self.norms[1](x + self.drop(y.view(b, q, p, c)))
        # to the BEV
        y = self.cross((x + pos).reshape(b, q * p, c), ref.reshape(b, q * p, 2), bev)
        x = self.norms[2](x + self.drop(y.view(b, q, p, c)))
        return self.norms[3](x + self.drop(self.ffn(x)))


class Mapper(nn.Module):
    def __init__(self, cfg: MapperConfig) -> None:
        super().__init__()
        self.cfg = cfg
        c = cfg.dim
        self.bev = BEVEncoder(cfg)
        self.q_ins = nn.Parameter(torch.randn(cfg.num_queries, 2 * c) * 0.02)  # (N_ins, 2C)
        self.q_pt = nn.Parameter(torch.randn(cfg.num_points, 2 * c) * 0.02)  # (P, 2C)
        self.q_aux = nn.Parameter(torch.randn(cfg.aux_queries, 2 * c) * 0.02) if cfg.aux_queries else None
        self.prior_encoder: nn.Module | None = None
        self.hpquery: HPQuery | None = None
        if cfg.uses_priors:
            self.prior_encoder = build_uve(cfg.uve) if cfg.prior_encoder == "uve" else PriorMLP(cfg)
            self.hpquery = HPQuery(
                HPQueryConfig(mode=cfg.hpquery, prior_dim=cfg.uve.dim, query_dim=2 * c, num_points=cfg.num_points)
            )
        self.ref_point = nn.Linear(c, 2)
        if cfg.proposals:
            self.q_prop = nn.Parameter(torch.randn(cfg.num_classes, 2 * c) * 0.02)  # (K, 2C) per proposal class
            self.prop_pos = nn.Sequential(nn.Linear(2, c), nn.ReLU(), nn.Linear(c, c))  # point position -> (C,)
        self.layers = nn.ModuleList(DecoderLayer(cfg) for _ in range(cfg.decoder_layers))
        cls_heads = [nn.Linear(c, cfg.num_classes) for _ in range(cfg.decoder_layers)]
        reg_last = [nn.Linear(c, 2) for _ in range(cfg.decoder_layers)]
        self.cls_heads = nn.ModuleList(cls_heads)
        self.reg_heads = nn.ModuleList(nn.Sequential(nn.Linear(c, c), nn.ReLU(), last) for last in reg_last)
        self.seg_head: nn.Module | None = None
        if cfg.w_seg > 0:
            k = cfg.num_classes
            self.seg_head = (
                nn.Sequential(nn.Conv2d(c, cfg.seg_hidden, 3, padding=1), nn.ReLU(), nn.Conv2d(cfg.seg_hidden, k, 1))
                if cfg.seg_hidden
                else nn.Conv2d(c, k, 1)
            )
        prior_prob = 0.01  # focal-loss bias init (RetinaNet): every query starts as background
        for head in cls_heads:
            nn.init.constant_(head.bias, -math.log((1 - prior_prob) / prior_prob))
        for last in reg_last:  # refinement starts as the identity
            nn.init.zeros_(last.weight)
            nn.init.zeros_(last.bias)

    # Learned query embeddings: no weight decay (as DETR's and nanoGPT's embeddings), whatever their rank.
    NO_DECAY = ("q_ins", "q_pt", "q_aux", "q_prop")

    def configure_optimizer(self, lr: float, weight_decay: float) -> torch.optim.AdamW:
        """AdamW with weight decay on weight matrices only: biases, norms and query embeddings take none."""
        skip = {id(p) for name in self.NO_DECAY if (p := getattr(self, name, None)) is not None}
        params = list(self.parameters())
        decay = [p for p in params if p.ndim > 1 and id(p) not in skip]
        rest = [p for p in params if not (p.ndim > 1 and id(p) not in skip)]
        groups = [{"params": decay, "weight_decay": weight_decay}, {"params": rest, "weight_decay": 0.0}]
        return torch.optim.AdamW(groups, lr=lr)

    def encode_priors(self, priors: PriorBatch | None) -> UVEOutput | None:
        if self.prior_encoder is None:
            return None
        if priors is None:
            raise ValueError(f"this mapper uses priors {self.cfg.priors}: give a PriorBatch (it may hold zero vectors)")
        out: UVEOutput = self.prior_encoder(priors)
        return out

    def queries(self, prior: UVEOutput | None, b: int) -> tuple[Tensor, Tensor, Tensor | None]:
        """(B, Q, P, 2C) hierarchical queries, (B, Q) validity and (B, Q) prior index per row (-1: none)."""
        if self.hpquery is None or prior is None:
            q = (self.q_ins[:, None, :] + self.q_pt[None, :, :]).expand(b, -1, -1, -1)
            return q, torch.ones(b, q.shape[1], dtype=torch.bool, device=q.device), None
        out = self.hpquery(self.q_ins, self.q_pt, prior)
        return out.queries, out.query_mask, out.prior_index

    def prior_references(self, ref: Tensor, prior_xy: Tensor, prior_index: Tensor) -> Tensor:
        """``ref`` (B, Q, P, 2) with every prior-carrying row replaced by its prior's points in [0, 1];
        ``prior_xy`` (B, V, P_uve, 2) is the PriorBatch's window-normalised input, ``prior_index`` (B, Q)."""
        cfg, u = self.cfg, self.cfg.uve
        b, v, p_in, _ = prior_xy.shape
        pts = prior_xy * prior_xy.new_tensor([u.range_x, u.range_y])  # metres
        if p_in != cfg.num_points and v > 0:
            flat = pts.reshape(b * v, p_in, 2).transpose(1, 2)
            pts = F.interpolate(flat, size=cfg.num_points, mode="linear", align_corners=True).transpose(1, 2)
            pts = pts.reshape(b, v, cfg.num_points, 2)
        unit = to_unit(pts, cfg).clamp(0.0, 1.0)  # (B, V, P, 2)
        idx = prior_index.clamp_min(0)[..., None, None].expand(-1, -1, cfg.num_points, 2)  # (B, Q, P, 2)
        carried = unit.gather(1, idx) if v > 0 else torch.zeros_like(ref)
        return torch.where((prior_index >= 0)[..., None, None], carried, ref)

    def forward(
        self, sweeps: list[Tensor] | None = None, priors: PriorBatch | None = None, bev: Tensor | None = None
    ) -> MapperOutput:
        """Either ``sweeps`` (per sample (N, 4) or (N, 5) with the time lag) or precomputed ``bev`` (B, C, h, w) features."""
        if bev is None:
            if sweeps is None:
                raise ValueError("give sweeps or bev features")
            pillars = pillarize(sweeps, self.cfg).to(self.q_ins.device)  # (B, F, H, W)
            bev = self.bev(pillars)  # (B, C, h, w)
            seg = self.flip_mean_seg(pillars, bev) if self.uses_flip_mean else None
        else:
            seg = None
        return self.decode(bev, self.encode_priors(priors), None if priors is None else priors.xy, seg)

    @property
    def uses_flip_mean(self) -> bool:
        return self.cfg.seg_flip_mean and not self.training and self.seg_head is not None

    def flip_mean_seg(self, pillars: Tensor, bev: Tensor) -> Tensor:
        """Segmentation logits (B, K, h, w) of the mean probability over ``pillars`` (B, F, H, W) as is (its BEV
        features ``bev``) and mirrored along x, y and both, each mirrored back (``cfg.seg_flip_mean``)."""
        assert self.seg_head is not None
        b = pillars.shape[0]
        flips = ((2,), (3,), (2, 3))  # grid rows run along x, columns along y; the output grid mirrors exactly
        views = torch.cat([pillars.flip(d) for d in flips])  # (3B, F, H, W)
        logits = torch.cat([self.seg_head(bev), self.seg_head(self.bev(views))])  # (4B, K, h, w)
        prob = logits[:b].sigmoid()
        for k, d in enumerate(flips, start=1):
            prob = prob + logits[k * b : (k + 1) * b].flip(d).sigmoid()
        return torch.logit(prob / (len(flips) + 1), eps=1e-6)

    def decode(
        self, bev: Tensor, prior: UVEOutput | None, prior_xy: Tensor | None = None, seg: Tensor | None = None
    ) -> MapperOutput:
        """``prior_xy``: the PriorBatch's ``xy`` (B, V, P, 2), where prior rows' reference points start
        (``cfg.prior_reference``); without it every row uses the linear reference head. ``seg``: segmentation
        logits to use instead of the head's on ``bev`` (the flip mean)."""
        cfg = self.cfg
        q, qmask, prior_index = self.queries(prior, bev.shape[0])  # (B, Q, P, 2C), (B, Q), (B, Q)
        ref = self.ref_point(q[..., : cfg.dim]).sigmoid()  # (B, Q, P, 2)
        if cfg.prior_reference and prior_xy is not None and prior_index is not None:
            ref = self.prior_references(ref, prior_xy, prior_index)
        wants_seg = self.training or cfg.proposals or cfg.seg_decode_classes
        if seg is None and self.seg_head is not None and wants_seg:
            seg = self.seg_head(bev)  # (B, K, h, w)
        if cfg.proposals:
            assert seg is not None
            pq, pmask, pref = self.proposal_queries(seg)  # (B, M, P, 2C), (B, M), (B, M, P, 2)
            q, qmask, ref = torch.cat([q, pq], 1), torch.cat([qmask, pmask], 1), torch.cat([ref, pref], 1)
        out = self._decode_group(bev, q, qmask, ref)
        out.seg = seg if self.training or cfg.seg_decode_classes else None
        if self.q_aux is not None and self.training:
            qa = (self.q_aux[:, None, :] + self.q_pt[None, :, :]).expand(bev.shape[0], -1, -1, -1)  # (B, Qa, P, 2C)
            amask = torch.ones(qa.shape[:2], dtype=torch.bool, device=qa.device)
            out.aux = self._decode_group(bev, qa, amask, self.ref_point(qa[..., : cfg.dim]).sigmoid())
        return out

    def proposal_queries(self, seg: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Rows for the top ``cfg.proposals`` vectorized elements of ``seg`` (B, K, h, w) logits: queries
        (B, M, P, 2C), validity (B, M) and reference points (B, M, P, 2) in [0, 1]. The vectorizer is not
        differentiable: the segmentation learns from its own loss, the rows from the set loss."""
        cfg, c = self.cfg, self.cfg.dim
        b, m, p = seg.shape[0], cfg.proposals, cfg.num_points
        pts = torch.zeros(b, m, p, 2)
        labels = torch.zeros(b, m, dtype=torch.long)
        mask = torch.zeros(b, m, dtype=torch.bool)
        for i, found in enumerate(vectorized(seg, cfg, m)):
            for j, el in enumerate(found):
                pts[i, j], labels[i, j], mask[i, j] = torch.from_numpy(el.points), el.label, True
        ref = to_unit(pts, cfg).clamp(0.0, 1.0).to(seg.device)  # (B, M, P, 2)
        base = self.q_prop[labels.to(seg.device)][:, :, None, :] + self.q_pt[None, None]  # (B, M, P, 2C)
        q = torch.cat([base[..., :c] + self.prop_pos(ref), base[..., c:]], dim=-1)
        return q, mask.to(seg.device), ref

    def _decode_group(self, bev: Tensor, q: Tensor, qmask: Tensor, ref: Tensor) -> MapperOutput:
        """Decoder layers over one query group: q (B, Q, P, 2C), qmask (B, Q), ref (B, Q, P, 2) in [0, 1]."""
        cfg = self.cfg
        pos, x = q[..., : cfg.dim], q[..., cfg.dim :]  # (B, Q, P, C) each
        key_pad = None if bool(qmask.all()) else ~qmask
        logits, points = [], []
        for layer, cls_head, reg_head in zip(self.layers, self.cls_heads, self.reg_heads, strict=True):
            x = layer(x, pos, ref, bev, key_pad)  # (B, Q, P, C)
            new_ref = (inverse_sigmoid(ref) + reg_head(x)).sigmoid()  # (B, Q, P, 2)
            logits.append(cls_head(x.mean(dim=2)))  # (B, Q, K)
            points.append(new_ref)
            ref = new_ref.detach()  # as Deformable DETR / MapTR: no gradient through the next layer's sampling
        return MapperOutput(logits, points, qmask, None)


@dataclass
class Detections:
    """Post-processed output of one sample: top-k over query x class."""

    labels: Tensor  # (k,) long
    scores: Tensor  # (k,)
    points: Tensor  # (k, P, 2) metres, ego frame


def postprocess(out: MapperOutput, cfg: MapperConfig) -> list[Detections]:
    """Top-k over query x class of the decoder's last layer; the classes of ``cfg.seg_decode_classes`` are
    taken from the vectorized segmentation instead, and the two together are cut to the top-k by score."""
    dets = _rows(out, cfg)
    if not cfg.seg_decode_classes or out.seg is None:
        return dets
    labels = [LABEL_IDS[c] for c in cfg.seg_decode_classes]
    ids = torch.tensor(labels)
    result = []
    found = vectorized(out.seg, cfg, cfg.topk, labels, cfg.seg_decode_threshold)
    for d, els in zip(dets, found, strict=True):
        keep = ~torch.isin(d.labels, ids)
        seg = _elements(els, cfg.num_points)
        scores = torch.cat([d.scores[keep], seg.scores])
        top = scores.argsort(descending=True)[: cfg.topk]  # still top-k in all: answers stay within upload limits
        result.append(Detections(torch.cat([d.labels[keep], seg.labels])[top], scores[top],
                                 torch.cat([d.points[keep], seg.points.to(d.points.dtype)])[top]))  # fmt: skip
    return result


def _rows(out: MapperOutput, cfg: MapperConfig) -> list[Detections]:
    logits = out.logits[-1].float()  # (B, Q, K)
    scores = logits.sigmoid().masked_fill(~out.query_mask[..., None], 0.0)
    b, q, k = scores.shape
    top = min(cfg.topk, q * k)
    result = []
    for i in range(b):
        s, idx = scores[i].flatten().topk(top)
        qi, ci = idx // k, idx % k
        keep = s > 0
        result.append(Detections(ci[keep], s[keep], to_metres(out.points[-1][i, qi[keep]].float(), cfg)))
    return result


def vectorized(
    seg: Tensor, cfg: MapperConfig, limit: int, labels: list[int] | None = None, threshold: float | None = None
) -> list[list[Element]]:
    """Per sample of ``seg`` (B, K, h, w) logits, its vectorized elements (of ``labels`` only, when given),
    highest score first, at most ``limit``; cells above ``threshold`` (default: the proposals')."""
    prob = seg.detach().float().sigmoid().cpu().numpy()
    vc = VectorizeConfig(threshold=cfg.proposal_threshold if threshold is None else threshold)
    out = []
    for pr in prob:
        found = vectorize(pr, cfg.range_x, cfg.range_y, cfg.num_points, vc, labels)
        out.append(sorted(found, key=lambda e: -e.score)[:limit])
    return out


def _elements(found: list[Element], num_points: int) -> Detections:
    pts = torch.tensor(np.array([e.points for e in found]), dtype=torch.float32).reshape(-1, num_points, 2)
    return Detections(torch.tensor([e.label for e in found], dtype=torch.long),
                      torch.tensor([e.score for e in found], dtype=torch.float32), pts)  # fmt: skip


DECODES: tuple[str, ...] = ("queries", "segmentation")  # what a prediction reads: the decoder or the raster


def segmentation_detections(model: Mapper, sweeps: list[Tensor]) -> list[Detections]:
    """The vectorized segmentation alone as the output (what proposal rows start from), top-k by score: how much
    the decoder adds over its raster is the difference between the two decodes."""
    cfg = model.cfg
    if model.seg_head is None:
        raise ValueError(f"model {cfg.name} has no segmentation head (w_seg = 0): decode it with its queries")
    pillars = pillarize(sweeps, cfg).to(model.q_ins.device)  # (B, F, H, W)
    bev = model.bev(pillars)
    seg = model.flip_mean_seg(pillars, bev) if model.uses_flip_mean else model.seg_head(bev)  # (B, K, h, w)
    return [_elements(found, cfg.num_points) for found in vectorized(seg, cfg, cfg.topk)]


def build_mapper(cfg: MapperConfig | None = None) -> Mapper:
    """The mapper for ``cfg``; a pre-trained UVE is loaded when ``cfg.uve_weights`` names a checkpoint."""
    cfg = cfg or MapperConfig()
    model = Mapper(cfg)
    if cfg.uses_priors and cfg.prior_encoder == "uve" and cfg.uve_weights:
        from model.uve.pretrain import load_encoder

        path = shipped_path(cfg.uve_weights)  # shipped weights are named weights/<name>/...
        encoder = load_encoder(path)
        # Dropout is a training choice of each stage, and the window only scales the inputs (positions are
        # normalised by it): neither is part of the pre-trained weights' architecture.
        u = cfg.uve
        own = dataclasses.replace(encoder.cfg, dropout=u.dropout, attn_dropout=u.attn_dropout, range_x=u.range_x,
                                  range_y=u.range_y)  # fmt: skip
        if own != u:
            raise ValueError(f"pre-trained UVE in {cfg.uve_weights} has another configuration than the mapper's")
        assert isinstance(model.prior_encoder, UVE)
        model.prior_encoder.load_state_dict(encoder.state_dict())
    return model
