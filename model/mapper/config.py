"""Configuration of the prior-aware online mapper (MapTR-style decoder over a LiDAR BEV).

Every default of the mapper lives here (or in ``model.conventions`` / ``model.uve.config``). Sizes are chosen
for CPU training on 2 cores (see docs/mapper.md): a 0.5 m pillar grid, a small CNN to a 1 m BEV, 64-wide
queries (E = 128), 3 decoder layers, 60 instance queries x 20 points.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from model.config_io import DictConfig
from model.conventions import DEFAULT_WINDOW, HD_CLASSES, LAYERS, NUM_POINTS
from model.uve.config import HPQUERY_MODES, UVEConfig

PRIOR_ENCODERS: tuple[str, ...] = ("uve", "mlp")
PILLAR_STATS = 6  # log count, mean / max intensity, max / min / mean height (model.mapper.bev.pillarize)  # mlp = the "without UVE" ablation: one MLP per prior layer


@dataclass(frozen=True)
class MapperConfig(DictConfig):
    name: str = "baseline"
    # Window (half-ranges, metres) and the pillar grid over it. Grid rows run along x (forward), columns along y.
    range_x: float = DEFAULT_WINDOW.range_x
    range_y: float = DEFAULT_WINDOW.range_y
    cell_m: float = 0.5
    z_min: float = -2.5  # sensor frame is the ego frame at ground level; returns outside [z_min, z_max] dropped
    z_max: float = 1.5
    # Pillar features: the six statistics, plus the mean time lag of a pillar's returns (seconds; 0 for a
    # single sweep) when True. Configs saved before this field existed (the shipped weights of format-1 data)
    # load with False: their stem has six input channels.
    lag_feature: bool = True
    # BEV encoder: a stem at the pillar resolution, then stride-2 stages; features leave at 1 / out_stride.
    bev_channels: tuple[int, ...] = (16, 32, 64)
    out_stride: int = 2
    # One more FPN step: the output upsampled 2x with a 1x1 of the level below added, zero-initialized so that a
    # checkpoint of the same model without it (``train --init``) starts as itself. Features (and the
    # segmentation, so the proposal rows) leave at 1 / (out_stride / 2): 0.5 m paint localized on 0.5 m cells.
    fine_bev: bool = False
    # Decoder.
    dim: int = 64  # C; the hierarchical query embedding is E = 2C ([positional | content], as MapTR)
    heads: int = 4
    decoder_layers: int = 3
    ffn_dim: int = 128
    # No dropout: these small models underfit their CPU schedule, and Bernoulli masks cost ~16 % of a step here.
    dropout: float = 0.0
    num_queries: int = 60  # learnable instance queries (PriorBench frames hold up to ~55 GT elements)
    num_points: int = NUM_POINTS
    sample_points: int = 4  # deformable attention: sampling points per head and query point
    num_classes: int = len(HD_CLASSES)
    topk: int = 50  # post-processing: top-k over query x class, as MapTR
    # MapTRv2's one-to-many auxiliary group (training only): ``aux_queries`` extra learnable queries decoded
    # apart from the main group (no attention between the groups) and matched to the GT repeated
    # ``aux_repeat`` times, loss weight ``w_aux``; denser supervision per step. 0 = off (MapTRv2: 300, k = 6).
    aux_queries: int = 0
    aux_repeat: int = 0
    w_aux: float = 1.0
    # Priors. An empty tuple is the baseline (no priors).
    priors: tuple[str, ...] = ()
    hpquery: str = "concat"
    prior_encoder: str = "uve"
    uve: UVEConfig = field(default_factory=lambda: UVEConfig(dropout=0.0))  # as ``dropout`` above
    uve_weights: str | None = None  # pre-trained UVE checkpoint folder; None = random init
    # Prior vectors per frame fed to the UVE, in the order HD-EX, SD, local maps nearest first; the official
    # code's 2048-token limit is 97 vectors of 21 tokens. Concat appends this many queries at most.
    max_prior_vectors: int = 96
    # The HD prior's dividers and boundaries joined where one line's map records meet end to end (the GT's rule,
    # ``model.geometry.join``) before encoding, so that a prior line and its GT line are one vector each.
    join_hd_prior: bool = False
    # Rows that carry a prior (concat's appended rows, add / replace's matched rows) start their reference points
    # at that prior's points instead of the linear head's guess from the query (as StreamMapNet's propagated
    # queries start at last frame's outputs); the learnable rows keep MapTR's head. False = the paper as written.
    prior_reference: bool = True
    # Losses (MapTRv2's weights) and matching costs.
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    w_cls: float = 2.0
    w_pts: float = 5.0
    w_dir: float = 0.005
    w_seg: float = 1.0  # auxiliary BEV segmentation of the GT lines; 0 = off
    seg_line_width_m: float = 1.0
    # Width of a 3x3 conv layer before the segmentation head's 1x1 classifier; 0 = the 1x1 alone (a linear read
    # of the decoder's BEV). The vectorized segmentation (model/mapper/vectorize.py) needs the stronger head.
    seg_hidden: int = 0
    # Two-stage queries (as Deformable DETR's two-stage variant, from the segmentation instead of encoder
    # proposals): up to ``proposals`` more rows, each starting its reference points at one element of the
    # vectorized segmentation (highest scores first, probability threshold ``proposal_threshold``), with a
    # learned query of its class and its points' positions. Learnable rows stay. 0 = off; needs w_seg > 0.
    proposals: int = 0
    proposal_threshold: float = 0.5
    # Post-processing only: these classes come from the vectorized segmentation instead of the decoder's rows
    # (``Predictor`` decode "queries"; training is unchanged). Picked per class on the val split, where the
    # raster's lines of a class score above the rows' (docs/mapper.md); () = every class from the rows.
    seg_decode_classes: tuple[str, ...] = ()
    seg_decode_threshold: float | None = None  # their raster's probability threshold; None = proposal_threshold
    # Post-processing only: at eval the segmentation (proposal rows, raster-decoded classes) is the mean
    # probability over the pillar grid as is and mirrored along x, y and both, each mirrored back: the flips
    # training draws (``TrainConfig.flip_p``), so four in-distribution views; four BEV passes per frame.
    seg_flip_mean: bool = False

    def __post_init__(self) -> None:
        if self.dim % self.heads:
            raise ValueError("dim must be divisible by heads")
        if self.hpquery not in HPQUERY_MODES:
            raise ValueError(f"hpquery must be one of {HPQUERY_MODES}, got {self.hpquery!r}")
        if self.prior_encoder not in PRIOR_ENCODERS:
            raise ValueError(f"prior_encoder must be one of {PRIOR_ENCODERS}, got {self.prior_encoder!r}")
        if (self.aux_queries > 0) != (self.aux_repeat > 0) or min(self.aux_queries, self.aux_repeat) < 0:
            raise ValueError("aux_queries and aux_repeat must both be positive (one-to-many on) or both 0 (off)")
        if not 0 < self.max_prior_vectors <= self.uve.max_vectors:
            raise ValueError(f"max_prior_vectors must be in [1, {self.uve.max_vectors}] (the UVE's vector slots)")
        if self.proposals < 0 or (self.proposals and self.w_seg <= 0):
            raise ValueError("proposals must be >= 0 and need the segmentation head (w_seg > 0)")
        if set(self.seg_decode_classes) - set(HD_CLASSES) or (self.seg_decode_classes and self.w_seg <= 0):
            raise ValueError(f"seg_decode_classes must be a subset of {HD_CLASSES} and need w_seg > 0")
        if self.seg_flip_mean and self.w_seg <= 0:
            raise ValueError("seg_flip_mean needs the segmentation head (w_seg > 0)")
        if self.seg_decode_threshold is not None and not 0.0 < self.seg_decode_threshold < 1.0:
            raise ValueError("seg_decode_threshold must be in (0, 1)")
        bad = set(self.priors) - set(LAYERS)
        if bad:
            raise ValueError(f"unknown prior layers {sorted(bad)}; expected a subset of {LAYERS}")
        if self.fine_bev and self.out_stride < 2:
            raise ValueError("fine_bev needs out_stride >= 2 (it adds the level below the output)")
        for r in (self.range_x, self.range_y):
            if abs(r / (self.cell_m * self.out_stride) - round(r / (self.cell_m * self.out_stride))) > 1e-9:
                raise ValueError("window half-ranges must be multiples of cell_m * out_stride")

    @property
    def grid_hw(self) -> tuple[int, int]:
        """Pillar grid (H along x, W along y)."""
        return round(2 * self.range_x / self.cell_m), round(2 * self.range_y / self.cell_m)

    @property
    def pillar_features(self) -> int:
        """Input channels of the BEV encoder (``pillarize``'s features)."""
        return PILLAR_STATS + int(self.lag_feature)

    @property
    def bev_hw(self) -> tuple[int, int]:
        h, w = self.grid_hw
        s = self.out_stride // 2 if self.fine_bev else self.out_stride
        return h // s, w // s

    @property
    def uses_priors(self) -> bool:
        return bool(self.priors)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MapperConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        kw = {k: v for k, v in d.items() if k in names}
        kw.setdefault("lag_feature", False)  # written before the lag channel: six pillar features
        if isinstance(kw.get("uve"), dict):
            kw["uve"] = UVEConfig.from_dict(kw["uve"])
        for k in ("bev_channels", "priors", "seg_decode_classes"):
            if k in kw:
                kw[k] = tuple(kw[k])
        return cls(**kw)
