"""LiDAR sweep -> pillar grid features -> a small CNN BEV encoder.

Pillar features per cell of the ``cell_m`` grid over the window (rows along x forward, columns along y left):
log(1 + count), mean and max intensity, max, min and mean height, and (``MapperConfig.lag_feature``) the mean
time lag of the cell's returns in seconds (accumulated sweeps, as nuScenes-style LiDAR branches feed it; 0 for
a single sweep or a format-1 build). Paint is bright, curbs are height steps, so these channels carry what the
map elements look like to a LiDAR (HDMapNet's and MapTR's LiDAR branches use learned pillar encoders; fixed
statistics are enough here and cost nothing to learn).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from model.mapper.config import PILLAR_STATS, MapperConfig

PILLAR_FEATURES = PILLAR_STATS  # without the lag channel; ``cfg.pillar_features`` is the count in use


def pillarize(sweeps: list[Tensor], cfg: MapperConfig) -> Tensor:
    """``sweeps``: per sample (N_b, 4) x, y, z, intensity or (N_b, 5) with the time lag, in the ego frame
    -> (B, F, H, W) grid features, F = ``cfg.pillar_features`` (a missing lag column reads as 0)."""
    h, w = cfg.grid_hw
    b = len(sweeps)
    cells = h * w
    nf = cfg.pillar_features
    out = torch.zeros(b, nf, cells)
    for i, pts in enumerate(sweeps):
        pts = pts.float()
        x, y, z, inten = pts[:, 0], pts[:, 1], pts[:, 2], pts[:, 3]
        ix = torch.floor((x + cfg.range_x) / cfg.cell_m).long()
        iy = torch.floor((y + cfg.range_y) / cfg.cell_m).long()
        keep = (ix >= 0) & (ix < h) & (iy >= 0) & (iy < w) & (z >= cfg.z_min) & (z <= cfg.z_max)
        if not bool(keep.any()):
            continue
        idx = ix[keep] * w + iy[keep]  # (n,)
        z, inten = z[keep], inten[keep]
        lag = pts[keep, 4] if pts.shape[1] > 4 else torch.zeros_like(z)
        count = torch.zeros(cells).index_add_(0, idx, torch.ones_like(z))
        occupied = count > 0
        denom = count.clamp(min=1)
        feats = out[i]  # (F, H*W)
        feats[0] = torch.log1p(count)
        feats[1] = torch.zeros(cells).index_add_(0, idx, inten) / denom
        feats[2] = torch.zeros(cells).scatter_reduce_(0, idx, inten, "amax", include_self=False)
        feats[3] = torch.zeros(cells).scatter_reduce_(0, idx, z, "amax", include_self=False)
        feats[4] = torch.zeros(cells).scatter_reduce_(0, idx, z, "amin", include_self=False)
        feats[5] = torch.zeros(cells).index_add_(0, idx, z) / denom
        if cfg.lag_feature:
            feats[PILLAR_STATS] = torch.zeros(cells).index_add_(0, idx, lag) / denom
        feats[:, ~occupied] = 0.0
    return out.view(b, nf, h, w)


class ResBlock(nn.Module):
    def __init__(self, ch: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(ch, ch, 3, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(ch)
        self.conv2 = nn.Conv2d(ch, ch, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(ch)

    def forward(self, x: Tensor) -> Tensor:
        y = F.relu(self.bn1(self.conv1(x)))
        return F.relu(x + self.bn2(self.conv2(y)))


def _down(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU())


class BEVEncoder(nn.Module):
    """(B, F, H, W) pillars -> (B, C, H / out_stride, W / out_stride): a stem, stride-2 residual stages, and the
    deepest stage upsampled and added back at the output stride (an FPN-lite, for context at 4 m cells)."""

    def __init__(self, cfg: MapperConfig, in_channels: int | None = None) -> None:
        super().__init__()
        in_channels = cfg.pillar_features if in_channels is None else in_channels
        chs = cfg.bev_channels
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, chs[0], 3, padding=1, bias=False), nn.BatchNorm2d(chs[0]), nn.ReLU()
        )
        self.stages = nn.ModuleList(
            nn.Sequential(_down(chs[k], chs[k + 1]), ResBlock(chs[k + 1])) for k in range(len(chs) - 1)
        )
        self.out_level = {1: 0, 2: 1, 4: 2, 8: 3}[cfg.out_stride]
        if self.out_level >= len(chs):
            raise ValueError("out_stride deeper than the encoder")
        self.lateral = nn.ModuleList(nn.Conv2d(c, cfg.dim, 1) for c in chs[self.out_level :])
        self.fine: nn.Conv2d | None = None
        if cfg.fine_bev:
            fine = nn.Conv2d(chs[self.out_level - 1], cfg.dim, 1)
            nn.init.zeros_(fine.weight)  # starts as the upsampled coarse output (see MapperConfig.fine_bev)
            assert fine.bias is not None
            nn.init.zeros_(fine.bias)
            self.fine = fine
        self.out = nn.Sequential(nn.Conv2d(cfg.dim, cfg.dim, 3, padding=1), nn.ReLU())

    def forward(self, pillars: Tensor) -> Tensor:
        feats = [self.stem(pillars)]  # level 0: (B, c0, H, W)
        for stage in self.stages:
            feats.append(stage(feats[-1]))  # level k: (B, ck, H / 2^k, W / 2^k)
        top = self.lateral[-1](feats[-1])
        for k in range(len(feats) - 2, self.out_level - 1, -1):
            top = F.interpolate(top, size=feats[k].shape[-2:], mode="bilinear", align_corners=False)
            top = top + self.lateral[k - self.out_level](feats[k])
        if self.fine is not None:
            below = feats[self.out_level - 1]  # (B, c, 2H / s, 2W / s)
            top = F.interpolate(top, size=below.shape[-2:], mode="bilinear", align_corners=False) + self.fine(below)
        return self.out(top)  # (B, C, H / s, W / s), s halved with fine_bev
