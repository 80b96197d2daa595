"""Configuration of the Unified Vector Encoder, its pre-training and its integration modules.

Every default of the UVE wing lives here (or in ``model.conventions``); modules read them from these dataclasses.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from model.config_io import DictConfig
from model.conventions import ALL_CLASSES, DEFAULT_WINDOW, LAYER_HD, LAYER_LOCAL, LAYER_SD, LOCAL_MAX_MAPS, NUM_POINTS

# Source-layer ids of the source embedding: sd, hd, then one id per retrieved local map (nearest first).
SOURCE_IDS: dict[str, int] = {LAYER_SD: 0, LAYER_HD: 1}
LOCAL_SOURCE_BASE = 2


def source_id(layer: str, local_index: int = 0) -> int:
    """Source-embedding id of a vector: ``sd`` 0, ``hd`` 1, ``local`` map k -> 2 + k."""
    if layer == LAYER_LOCAL:
        if not 0 <= local_index < LOCAL_MAX_MAPS:
            raise ValueError(f"local_index must be in [0, {LOCAL_MAX_MAPS}), got {local_index}")
        return LOCAL_SOURCE_BASE + local_index
    if layer not in SOURCE_IDS:
        raise ValueError(f"unknown layer {layer!r}")
    return SOURCE_IDS[layer]


@dataclass(frozen=True)
class UVEConfig(DictConfig):
    """Encoder hyper-parameters. Defaults are the paper's best (M = 2 intra, N = 2 inter, D = 64)."""

    dim: int = 64  # D
    heads: int = 4
    intra_layers: int = 2  # M
    inter_layers: int = 2  # N
    ffn_mult: int = 4  # FFN hidden = ffn_mult * D
    dropout: float = 0.1  # residual and FFN dropout
    # Dropout on attention probabilities makes SDPA fall back to its math kernel, which materialises the
    # (T x T) probabilities and a Bernoulli mask over them (most of a CPU training step); off by default.
    attn_dropout: float = 0.0
    max_vectors: int = 128  # vector slots of the instance / position tables; packing truncates beyond
    num_points: int = NUM_POINTS  # P, points per vector after arc-length resampling
    num_types: int = len(ALL_CLASSES)
    num_sources: int = LOCAL_SOURCE_BASE + LOCAL_MAX_MAPS
    # Random Fourier features (Tancik et al. 2020): B ~ N(0, sigma^2), fixed, drawn from fourier_seed.
    pos_bands: int = 32
    pos_sigma: float = 4.0  # position in window-normalised units ([-1, 1] across the window)
    dir_bands: int = 8
    dir_sigma: float = 1.0  # unit direction vectors
    fourier_seed: int = 0
    # Window used to normalise coordinates (half-ranges in metres).
    range_x: float = DEFAULT_WINDOW.range_x
    range_y: float = DEFAULT_WINDOW.range_y
    # Per-vector age (days) enters as log1p(age) / log1p(age_scale_days).
    age_scale_days: float = 365.0
    ln_eps: float = 1e-5

    def __post_init__(self) -> None:
        if self.dim % self.heads:
            raise ValueError("dim must be divisible by heads")
        if self.dim % 2:
            raise ValueError("dim must be even (2-D position embedding is split in two halves)")


CorruptionMode = Literal["noise", "mask", "noise+mask"]
CORRUPTION_MODES: tuple[str, ...] = ("noise", "mask", "noise+mask")


@dataclass(frozen=True)
class PretrainConfig(DictConfig):
    """Position-modelling pre-training (the paper's best: noise 1 m, 10 % segments, 5 % points, + mask)."""

    mode: str = "noise+mask"
    segment_ratio: float = 0.10  # fraction of the vectors of a map that get a corrupted sub-segment
    segment_min_points: int = 2  # sub-segment length is uniform in [min, P]
    point_ratio: float = 0.05  # fraction of all points corrupted individually
    noise_std_m: float = 1.0  # Gaussian noise on x and y, metres
    mask_value: float = -1.0  # masked coordinates (window-normalised) take this value
    mask_prob: float = 0.5  # in noise+mask: a corrupted segment / point is masked with this probability
    epochs: int = 10
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 0.01
    warmup_steps: int = 100
    lr_min_ratio: float = 0.05  # cosine decay from lr to lr * lr_min_ratio over all steps
    grad_clip: float = 1.0
    # Batches are drawn from groups of bucket_batches * batch_size shuffled patches sorted by vector count, so
    # that a batch pads little (same maths, about half the tokens on the synthetic source); 0 or 1 = off.
    bucket_batches: int = 16
    val_fraction: float = 0.1  # the last fraction of the patches is held out for evaluation
    eval_seed: int = 12345  # corruption seed of the held-out evaluation (same corruptions every time)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.mode not in CORRUPTION_MODES:
            raise ValueError(f"mode must be one of {CORRUPTION_MODES}, got {self.mode!r}")


HPQueryMode = Literal["add", "replace", "concat"]
HPQUERY_MODES: tuple[str, ...] = ("add", "replace", "concat")


@dataclass(frozen=True)
class HPQueryConfig:
    """Hierarchical prior queries for DETR-style mappers (MapTR layout: query = [positional | content])."""

    mode: str = "concat"  # the paper's best
    prior_dim: int = 64  # D of the UVE
    query_dim: int = 512  # E: MapTRv2 splits its 2 x 256 query embedding into positional and content halves
    num_points: int = NUM_POINTS  # point queries per instance; prior point features are resampled to it
    instance_level: bool = True
    point_level: bool = True

    def __post_init__(self) -> None:
        if self.mode not in HPQUERY_MODES:
            raise ValueError(f"mode must be one of {HPQUERY_MODES}, got {self.mode!r}")
        if not (self.instance_level or self.point_level):
            raise ValueError("at least one of instance_level / point_level must be on")


@dataclass(frozen=True)
class BEVFusionConfig:
    """Raster integration: prior instance features on a coarse grid, deconvolved to the BEV size, fused."""

    prior_dim: int = 64
    bev_channels: int = 256
    bev_size: tuple[int, int] = (200, 100)  # (H, W) of MapTRv2's BEV
    grid: tuple[int, int] = field(default=(16, 8))  # coarse grid; gh * gw vector slots (128 = max_vectors)
    up_channels: int = 64
