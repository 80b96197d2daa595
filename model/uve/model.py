"""Unified Vector Encoder (UVE), the paper's version, in one file.

Tokens: every vector is a learned [VEC] token followed by its P points, so a sample is V * (P + 1) tokens.
Shapes: B batch, V vector slots, P points per vector, T = V * (P + 1) tokens of a sample, D model width.

    batch (PriorBatch) -> embed -> (B, V, P+1, D)
      -> M intra-vector blocks on (B*V, P+1, D): a token sees only its own vector ([VEC] included)
      -> N inter-vector blocks on (B, T, D): every token of every real vector of the sample (padding masked)
      -> LayerNorm -> instance features (B, V, D) = [VEC] outputs, point features (B, V, P, D), vector mask

Blocks are pre-LN transformer blocks over ``F.scaled_dot_product_attention``. Intra-vector attention is a batch
of short sequences, not a dense (T x T) block mask; ``model.uve.reference`` keeps that dense-mask version of the
same maths for tests and the benchmark.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.nn.attention import SDPBackend, sdpa_kernel

from model.uve.config import UVEConfig
from model.uve.packing import PriorBatch


@dataclass(frozen=True)
class UVEOutput:
    instance: Tensor  # (B, V, D) [VEC] token outputs; zeros for padded slots
    points: Tensor  # (B, V, P, D) point token outputs; zeros for padded slots
    mask: Tensor  # (B, V) bool, True = real vector


class FourierFeatures(nn.Module):
    """Random Fourier features [sin(2 pi x B), cos(2 pi x B)] with a fixed Gaussian B (Tancik et al. 2020)."""

    B: Tensor

    def __init__(self, in_dim: int, bands: int, sigma: float, seed: int) -> None:
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self.register_buffer("B", torch.randn(in_dim, bands, generator=g) * sigma)  # (in, bands)

    def forward(self, x: Tensor) -> Tensor:
        proj = 2.0 * math.pi * (x @ self.B)  # (..., bands)
        return torch.cat([proj.sin(), proj.cos()], dim=-1)  # (..., 2 * bands)


class FusedPriorEmbedding(nn.Module):
    """Fused prior embedding: Fourier(position) ++ Fourier(direction) -> linear, [VEC] token, then the sum of
    learned instance (slot), type, source-layer, score/age and 2-D position (slot x point index) embeddings,
    plus a learned mask flag on masked points; LayerNorm."""

    def __init__(self, cfg: UVEConfig) -> None:
        super().__init__()
        d = cfg.dim
        self.cfg = cfg
        # Seeds differ so position and direction bands are not the same random matrix.
        self.pos_ff = FourierFeatures(2, cfg.pos_bands, cfg.pos_sigma, cfg.fourier_seed)
        self.dir_ff = FourierFeatures(2, cfg.dir_bands, cfg.dir_sigma, cfg.fourier_seed + 1)
        self.point_proj = nn.Linear(2 * cfg.pos_bands + 2 * cfg.dir_bands, d)
        self.vec_token = nn.Parameter(torch.zeros(d))
        self.mask_token = nn.Parameter(torch.zeros(d))
        self.instance_emb = nn.Embedding(cfg.max_vectors, d)
        self.type_emb = nn.Embedding(cfg.num_types, d)
        self.source_emb = nn.Embedding(cfg.num_sources, d)
        # Inputs: [score, has_score, age feature, has_age]; absent values give a constant (the bias).
        self.meta = nn.Linear(4, d)
        # 2-D learned position, factorised as in DETR: slot half ++ point-index half (index 0 is [VEC]).
        self.pos_slot = nn.Embedding(cfg.max_vectors, d // 2)
        self.pos_index = nn.Embedding(cfg.num_points + 1, d - d // 2)
        self.ln = nn.LayerNorm(d, eps=cfg.ln_eps)
        self.drop = nn.Dropout(cfg.dropout)

    def forward(self, batch: PriorBatch) -> Tensor:
        cfg = self.cfg
        b, v, p = batch.shape
        if v > cfg.max_vectors or p > cfg.num_points:
            raise ValueError(f"batch has {v} vectors x {p} points; config allows {cfg.max_vectors} x {cfg.num_points}")
        pts = self.point_proj(torch.cat([self.pos_ff(batch.xy), self.dir_ff(batch.dirs)], dim=-1))  # (B, V, P, D)
        pts = pts + batch.point_flag.unsqueeze(-1).to(pts.dtype) * self.mask_token  # (B, V, P, D)
        vec = self.vec_token.expand(b, v, 1, -1)  # (B, V, 1, D)
        tok = torch.cat([vec, pts], dim=2)  # (B, V, P+1, D)

        slots = torch.arange(v, device=tok.device)
        age = torch.log1p(batch.age.clamp_min(0.0)) / math.log1p(cfg.age_scale_days)
        meta = torch.stack(
            [batch.score, batch.score_valid.to(pts.dtype), age, batch.age_valid.to(pts.dtype)], dim=-1
        )  # (B, V, 4)
        per_vec = (
            self.instance_emb(slots) + self.type_emb(batch.cls) + self.source_emb(batch.source) + self.meta(meta)
        )  # (B, V, D)
        pos2d = torch.cat(
            [
                self.pos_slot(slots)[:, None, :].expand(v, p + 1, -1),  # (V, P+1, D/2)
                self.pos_index(torch.arange(p + 1, device=tok.device))[None].expand(v, -1, -1),  # (V, P+1, D/2)
            ],
            dim=-1,
        )  # (V, P+1, D)
        return self.drop(self.ln(tok + per_vec[:, :, None, :] + pos2d))  # (B, V, P+1, D)


class SelfAttention(nn.Module):
    def __init__(self, cfg: UVEConfig) -> None:
        super().__init__()
        self.heads = cfg.heads
        self.qkv = nn.Linear(cfg.dim, 3 * cfg.dim)
        self.proj = nn.Linear(cfg.dim, cfg.dim)
        self.attn_dropout = cfg.attn_dropout
        self.resid_drop = nn.Dropout(cfg.dropout)

    def forward(self, x: Tensor, attn_mask: Tensor | None = None) -> Tensor:
        n, t, d = x.shape  # (N, L, D): N sequences of L tokens
        q, k, v = self.qkv(x).view(n, t, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)  # 3 x (N, H, L, hd)
        y = F.scaled_dot_product_attention(
            q, k, v, attn_mask=attn_mask, dropout_p=self.attn_dropout if self.training else 0.0
        )  # (N, H, L, hd)
        return self.resid_drop(self.proj(y.transpose(1, 2).reshape(n, t, d)))  # (N, L, D)


class Block(nn.Module):
    """Pre-LN transformer block: x + attn(LN(x)), then x + MLP(LN(x))."""

    def __init__(self, cfg: UVEConfig) -> None:
        super().__init__()
        self.ln1 = nn.LayerNorm(cfg.dim, eps=cfg.ln_eps)
        self.attn = SelfAttention(cfg)
        self.ln2 = nn.LayerNorm(cfg.dim, eps=cfg.ln_eps)
        self.mlp = nn.Sequential(
            nn.Linear(cfg.dim, cfg.ffn_mult * cfg.dim),
            nn.GELU(),
            nn.Linear(cfg.ffn_mult * cfg.dim, cfg.dim),
            nn.Dropout(cfg.dropout),
        )

    def forward(self, x: Tensor, attn_mask: Tensor | None = None) -> Tensor:
        x = x + self.attn(self.ln1(x), attn_mask)
        return x + self.mlp(self.ln2(x))


def inter_key_mask(vec_mask: Tensor, tokens_per_vector: int) -> Tensor | None:
    """Boolean key-padding mask (B, 1, 1, T) for the inter-vector blocks, or None when nothing is padded.

    A sample without any real vector would have an all-masked row, for which SDPA returns NaN; such a sample
    attends to its own padding instead (its outputs are zeroed afterwards), which keeps values and gradients
    finite."""
    if bool(vec_mask.all()):
        return None
    keys = vec_mask | ~vec_mask.any(dim=1, keepdim=True)  # (B, V)
    return keys.repeat_interleave(tokens_per_vector, dim=1)[:, None, None, :]  # (B, 1, 1, T)


@contextlib.contextmanager
def _short_sequence_kernels(device: torch.device) -> Iterator[None]:
    """On CPU the flash kernel pays a per-block set-up that dominates for P+1 = 21 tokens (measured ~2.5x
    slower than the math kernel for 128 vectors); elsewhere let SDPA choose."""
    if device.type == "cpu":
        with sdpa_kernel(SDPBackend.MATH):
            yield
    else:
        yield


class UVE(nn.Module):
    def __init__(self, cfg: UVEConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.embed = FusedPriorEmbedding(cfg)
        self.intra = nn.ModuleList(Block(cfg) for _ in range(cfg.intra_layers))
        self.inter = nn.ModuleList(Block(cfg) for _ in range(cfg.inter_layers))
        self.ln_f = nn.LayerNorm(cfg.dim, eps=cfg.ln_eps)
        self.apply(_init_weights)

    def encode_intra(self, x: Tensor) -> Tensor:
        """(B, V, P+1, D) -> (B, V, P+1, D); each vector is its own sequence of P+1 tokens."""
        b, v, n, d = x.shape  # n = P+1
        x = x.reshape(b * v, n, d)  # (B*V, P+1, D)
        with _short_sequence_kernels(x.device):
            for blk in self.intra:
                x = blk(x)
        return x.view(b, v, n, d)

    def encode_inter(self, x: Tensor, vec_mask: Tensor) -> Tensor:
        """(B, V, P+1, D) -> (B, V, P+1, D); all tokens of a sample attend to all its real tokens."""
        b, v, n, d = x.shape  # n = P+1
        mask = inter_key_mask(vec_mask, n)  # (B, 1, 1, T) or None
        x = x.reshape(b, v * n, d)  # (B, T, D)
        for blk in self.inter:
            x = blk(x, mask)
        return x.view(b, v, n, d)

    def forward(self, batch: PriorBatch) -> UVEOutput:
        b, v, p = batch.shape
        if v == 0:
            z = batch.xy.new_zeros(b, 0, self.cfg.dim)
            return UVEOutput(instance=z, points=z.view(b, 0, p, self.cfg.dim), mask=batch.vec_mask)
        x = self.embed(batch)  # (B, V, P+1, D)
        x = self.encode_intra(x)  # (B, V, P+1, D)
        x = self.encode_inter(x, batch.vec_mask)  # (B, V, P+1, D)
        x = self.ln_f(x) * batch.vec_mask[:, :, None, None].to(x.dtype)  # (B, V, P+1, D), padding zeroed
        return UVEOutput(instance=x[:, :, 0], points=x[:, :, 1:], mask=batch.vec_mask)


def _init_weights(m: nn.Module) -> None:
    if isinstance(m, nn.Linear):
        nn.init.normal_(m.weight, std=0.02)
        if m.bias is not None:
            nn.init.zeros_(m.bias)
    elif isinstance(m, nn.Embedding):
        nn.init.normal_(m.weight, std=0.02)
    elif isinstance(m, FusedPriorEmbedding):
        nn.init.normal_(m.vec_token, std=0.02)
        nn.init.normal_(m.mask_token, std=0.02)


def build_uve(cfg: UVEConfig | None = None) -> UVE:
    """Factory: ``build_uve(UVEConfig(...))``."""
    return UVE(cfg or UVEConfig())
