"""Dense-mask reference of the UVE (how the official code runs it), for tests and the speed benchmark.

Same weights and maths as :class:`model.uve.model.UVE`, but every layer runs on the whole (B, T, D) sequence
with a dense additive (T x T) mask: block-diagonal (same vector) for the intra layers, key padding for the inter
layers. Quadratic in T for all layers, which is exactly what the efficient encoder avoids.

``explicit=True`` computes attention the classic BERT way (scores = QK^T / sqrt(d) + mask, softmax, times V)
instead of through SDPA: slower still, shown by the benchmark for context only.

``matmul_flops`` counts the work of either version, for the benchmark's lower bound.
"""

from __future__ import annotations

import math
from typing import cast

import torch
from torch import Tensor
from torch.nn.attention import SDPBackend, sdpa_kernel
from torch.utils.flop_counter import FlopCounterMode

from model.uve.model import UVE, Block, UVEOutput
from model.uve.packing import PriorBatch


def dense_masks(vec_mask: Tensor, tokens_per_vector: int) -> tuple[Tensor, Tensor]:
    """Additive float masks (B, 1, T, T): (intra block-diagonal, inter key padding)."""
    b, v = vec_mask.shape
    slot = torch.arange(v, device=vec_mask.device).repeat_interleave(tokens_per_vector)  # (T,)
    neg = torch.finfo(torch.float32).min
    zero = torch.zeros((), device=vec_mask.device)
    intra = torch.where(slot[:, None] == slot[None, :], zero, neg)  # (T, T)
    intra = intra.expand(b, 1, -1, -1)  # (B, 1, T, T)
    keys = vec_mask | ~vec_mask.any(dim=1, keepdim=True)  # empty samples see their padding (no NaN rows)
    keys = keys.repeat_interleave(tokens_per_vector, dim=1)  # (B, T)
    inter = torch.where(keys, zero, neg)[:, None, None, :].expand(-1, 1, slot.numel(), -1)  # (B, 1, T, T)
    return intra.contiguous(), inter.contiguous()


def _explicit_block(blk: Block, x: Tensor, mask: Tensor) -> Tensor:
    att = blk.attn
    h = blk.ln1(x)
    n, t, d = h.shape
    q, k, v = att.qkv(h).view(n, t, 3, att.heads, d // att.heads).permute(2, 0, 3, 1, 4)  # 3 x (B, H, T, hd)
    scores = q @ k.transpose(-1, -2) / math.sqrt(d // att.heads) + mask  # (B, H, T, T)
    y = scores.softmax(dim=-1) @ v  # (B, H, T, hd)
    x = x + att.resid_drop(att.proj(y.transpose(1, 2).reshape(n, t, d)))
    return x + blk.mlp(blk.ln2(x))


def dense_forward(model: UVE, batch: PriorBatch, explicit: bool = False) -> UVEOutput:
    b, v, p = batch.shape
    x = model.embed(batch)  # (B, V, P+1, D)
    _, _, n, d = x.shape  # n = P+1
    intra, inter = dense_masks(batch.vec_mask, n)
    x = x.reshape(b, v * n, d)  # (B, T, D)
    for blocks, mask in ((model.intra, intra), (model.inter, inter)):
        for blk in blocks:
            x = _explicit_block(cast(Block, blk), x, mask) if explicit else blk(x, mask)
    x = model.ln_f(x).view(b, v, n, d) * batch.vec_mask[:, :, None, None].to(x.dtype)
    return UVEOutput(instance=x[:, :, 0], points=x[:, :, 1:], mask=batch.vec_mask)


def matmul_flops(model: UVE, batch: PriorBatch, dense: bool = False) -> int:
    """Matmul FLOPs (2 per multiply-add) of one forward pass of the efficient (or dense-mask) encoder, counted
    by torch's FlopCounterMode. SDPA runs on its math backend while counting because the counter does not see
    inside the fused CPU kernel; the products are the same. Softmax, LayerNorm and GELU are not counted."""
    counter = FlopCounterMode(display=False)
    with torch.inference_mode(), sdpa_kernel(SDPBackend.MATH), counter:
        if dense:
            dense_forward(model, batch)
        else:
            model(batch)
    return int(counter.get_total_flops())
