"""BEV integration for raster mappers (HDMapNet style): ``f*_bev = Conv(cat[f_bev, Deconv(reshape(f_prior))])``.

The UVE instance features (B, V, D) are zero-padded (or truncated) to the gh x gw slots of a coarse grid and
reshaped to (B, D, gh, gw) in slot order (row-major), upsampled by stride-2 transposed convolutions until the
grid covers the BEV size, resized to exactly (H, W) (bilinear; only needed when the BEV size is not gh / gw
times a power of two), concatenated with the BEV features (B, C, H, W) and brought back to C channels by a
3 x 3 convolution.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from model.uve.config import BEVFusionConfig
from model.uve.model import UVEOutput

DECONV_KERNEL, DECONV_STRIDE, DECONV_PAD = 4, 2, 1  # exact x2 upsampling per stage


class BEVPriorFusion(nn.Module):
    def __init__(self, cfg: BEVFusionConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or BEVFusionConfig()
        (h, w), (gh, gw) = cfg.bev_size, cfg.grid
        stages = max(0, math.ceil(math.log2(max(h / gh, w / gw))))
        layers: list[nn.Module] = []
        ch = cfg.prior_dim
        for _ in range(stages):
            layers += [
                nn.ConvTranspose2d(ch, cfg.up_channels, DECONV_KERNEL, DECONV_STRIDE, DECONV_PAD),
                nn.BatchNorm2d(cfg.up_channels),
                nn.ReLU(inplace=True),
            ]
            ch = cfg.up_channels
        self.up = nn.Sequential(*layers)
        self.up_out = ch
        self.fuse = nn.Conv2d(cfg.bev_channels + ch, cfg.bev_channels, kernel_size=3, padding=1)

    def prior_grid(self, prior: UVEOutput) -> Tensor:
        """(B, V, D) instance features -> (B, D, gh, gw); padded / missing slots are zero."""
        gh, gw = self.cfg.grid
        feats = prior.instance * prior.mask[..., None].to(prior.instance.dtype)  # (B, V, D)
        b, v, d = feats.shape
        slots = gh * gw
        feats = F.pad(feats[:, :slots], (0, 0, 0, max(0, slots - v)))  # (B, gh*gw, D)
        return feats.transpose(1, 2).reshape(b, d, gh, gw)  # (B, D, gh, gw)

    def forward(self, bev: Tensor, prior: UVEOutput) -> Tensor:
        """``bev`` (B, C, H, W) -> (B, C, H, W) with the prior fused in."""
        h, w = bev.shape[-2:]
        if (h, w) != tuple(self.cfg.bev_size):
            raise ValueError(f"BEV size {(h, w)} differs from the configured {self.cfg.bev_size}")
        up = self.up(self.prior_grid(prior))  # (B, up, gh * 2^k, gw * 2^k)
        if up.shape[-2:] != (h, w):
            up = F.interpolate(up, size=(h, w), mode="bilinear", align_corners=False)  # (B, up, H, W)
        return self.fuse(torch.cat([bev, up], dim=1))  # (B, C, H, W)
