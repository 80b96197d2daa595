"""Named experiments: one mapper configuration, one training schedule and the dataset options each.

``priordrive train --config NAME``. The full schedule is the headline comparison's; ``short`` variants share
one shorter schedule so that every row of an ablation table is trained the same way (docs/results.md).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from model.config_io import DictConfig
from model.conventions import LARGE_WINDOW, LOCAL_MAX_MAPS, LOCAL_SEARCH_RADIUS_M
from model.mapper.config import MapperConfig
from model.priorbench.config import HDEX_OUTDATED, HDEX_PAPER
from model.uve.config import UVEConfig

PRETRAINED_UVE = "weights/uve"  # shipped pre-trained UVE (model card beside it)


@dataclass(frozen=True)
class TrainConfig(DictConfig):
    epochs: int = 4  # ~3,500 steps of 8 frames: the baseline's full run fits 45 minutes on 2 cores
    batch_size: int = 8
    lr: float = 6e-4  # MapTRv2's AdamW settings
    weight_decay: float = 0.01
    warmup_steps: int = 200
    lr_min_ratio: float = 0.01
    grad_clip: float = 35.0
    val_every: int = 2  # epochs
    val_frames: int = 300  # a fixed subset of the val split: the first frames, or evenly spaced ones
    val_spread: bool = False  # True: evenly spaced over the split (every world); False: its first frames
    max_frames: int | None = None  # cap on training frames per epoch (None = all)
    # Draw each epoch's frames with weight 1 / (train frames of their world), with replacement, so that every
    # training map counts the same: Liechtenstein's sparse synthesized roads are otherwise over half the split.
    balance_worlds: bool = True
    # Augmentation (model/mapper/data.py ``augment``): mirror probability per axis, and a rigid error of the
    # priors alone (Gaussian sd of the shift per axis in metres, of the rotation in degrees). 0 = off.
    flip_p: float = 0.0
    prior_shift_m: float = 0.0
    prior_rot_deg: float = 0.0
    frame_rot_deg: float = 0.0  # sd (degrees) of one turn of the whole frame (sweep, GT, priors) about the ego origin
    # Probability per training frame that its HD prior is withheld (``data.withhold_layer``): a model that always
    # has the vendor map learns to copy it and leaves its local maps nearly unused (docs/results.md). 0 = off.
    hd_drop_p: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.hd_drop_p < 1.0:
            raise ValueError(f"hd_drop_p must be in [0, 1), got {self.hd_drop_p}")


@dataclass(frozen=True)
class DataConfig(DictConfig):
    hd_mode: str = HDEX_PAPER
    max_local_maps: int = LOCAL_MAX_MAPS
    search_radius_m: float = LOCAL_SEARCH_RADIUS_M  # another radius than the build's retrieves the maps again
    other_trips_only: bool = False  # local priors only from other trips (the realistic setting)


@dataclass(frozen=True)
class Experiment:
    name: str
    model: MapperConfig
    train: TrainConfig = field(default_factory=TrainConfig)
    data: DataConfig = field(default_factory=DataConfig)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "model": self.model.to_dict(), "train": self.train.to_dict(),
                "data": self.data.to_dict()}  # fmt: skip


ALL_PRIORS = ("sd", "hd", "local")
SHORT = TrainConfig(epochs=2, max_frames=2000, warmup_steps=100)  # ~500 steps, the same for every ablation row


# The large window (``bench build --window 60,30``): the same 0.5 m pillars over 4x the area, and queries for
# the ~2.5x more GT elements such a frame holds (up to ~130 on PriorBench; top-k as many).
LARGE: dict[str, Any] = dict(
    range_x=LARGE_WINDOW.range_x, range_y=LARGE_WINDOW.range_y, num_queries=150, topk=150,
    uve=UVEConfig(dropout=0.0, range_x=LARGE_WINDOW.range_x, range_y=LARGE_WINDOW.range_y),
)  # fmt: skip


# Issue 16 (docs/mapper.md): the full preset of real geometry with the accumulated 64-beam sensor. 80 queries:
# dense real places hold up to ~80 GT elements per frame (Aachen p90, bench/synth_calibration.py); mirrored
# frames; one schedule sized for about an hour on this CPU beside other work.
V2 = TrainConfig(epochs=3, max_frames=3000, warmup_steps=150, flip_p=0.5, val_spread=True)
V2_MODEL: dict[str, Any] = dict(num_queries=80, topk=80)
V2_SHORT = dataclasses.replace(V2, epochs=2, max_frames=2000, warmup_steps=100)  # 500 steps
# Fine-tuning a V2 checkpoint (``train --init``) with the segmentation head weighted up and widened: the
# vectorized segmentation decodes the baseline's maps (model/mapper/vectorize.py). Short warm-up: not from scratch.
V2_FINETUNE = dataclasses.replace(V2, epochs=6, warmup_steps=50)
# The shipped baseline's decoder fits its training places far better than unseen ones (scripts/split_fit.py,
# docs/results.md): each frame turned as a whole (sd 5 deg), so a place's layout is not always seen at the
# heading its trips drive; 4 epochs (1,500 steps) fine-tuned from the shipped baseline.
V2_FINETUNE_ROT = dataclasses.replace(V2_FINETUNE, epochs=4, frame_rot_deg=5.0)
V2_SEG: dict[str, Any] = dict(w_seg=4.0, seg_hidden=64)
# Then the decoder's two-stage rows: 60 proposals from that segmentation beside the 80 learnable queries.
V2_PROP: dict[str, Any] = dict(**V2_SEG, proposals=60)
# The realistic prior setting: HD-EX outdated, local maps of other trips only; priors get a rigid error.
V2_PRIORS = DataConfig(hd_mode=HDEX_OUTDATED, other_trips_only=True)
V2_REAL = dataclasses.replace(V2_SHORT, prior_shift_m=0.5, prior_rot_deg=1.0)
V2_REAL_FINETUNE = dataclasses.replace(V2_REAL, warmup_steps=50)  # the realistic schedule from a checkpoint (--init)
# The same with the HD prior withheld from 30% of the frames, so that the local layer has to carry them.
V2_REAL_HDDROP = dataclasses.replace(V2_REAL_FINETUNE, hd_drop_p=0.3)
V2_ABLATIONS: dict[str, dict[str, Any]] = {
    "nouve": {"prior_encoder": "mlp", "uve_weights": None},
    "nopretrain": {"uve_weights": None},
    "nosd": {"priors": ("hd", "local")},
    "nohd": {"priors": ("sd", "local")},
    "replace": {"hpquery": "replace"},
    "add": {"hpquery": "add"},
}  # no-local is priordrive-v2-nolocal-short


def _exp(name: str, train: TrainConfig, data: DataConfig | None = None, /, **model: Any) -> Experiment:
    return Experiment(name, MapperConfig(name=name, **model), train, data or DataConfig())


def _registry() -> dict[str, Experiment]:
    full = TrainConfig()
    pd: dict[str, Any] = dict(priors=ALL_PRIORS, hpquery="concat", uve_weights=PRETRAINED_UVE)
    pdv2: dict[str, Any] = {**pd, **V2_MODEL}
    exps = [
        _exp("baseline-v2", V2, **V2_MODEL),
        _exp("baseline-v2-seg", V2_FINETUNE, **V2_MODEL, **V2_SEG),
        _exp("baseline-v2-prop", V2_FINETUNE, **V2_MODEL, **V2_PROP),
        # the same with 0.5 m output features (MapperConfig.fine_bev), fine-tuned (--init) from baseline-v2-prop
        _exp("baseline-v2-prop-fine", V2_FINETUNE, **V2_MODEL, **V2_PROP, fine_bev=True),
        _exp("baseline-v2-prop-fine-rot", V2_FINETUNE_ROT, **V2_MODEL, **V2_PROP, fine_bev=True),
        _exp(
            "priordrive-v2",
            dataclasses.replace(V2, prior_shift_m=0.5, prior_rot_deg=1.0),
            V2_PRIORS,
            **{**pd, **V2_MODEL},
        ),  # fmt: skip
        _exp("priordrive-v2-short", V2_REAL, V2_PRIORS, **pdv2),
        _exp(
            "priordrive-v2-prop-short", V2_REAL_FINETUNE, V2_PRIORS, **{**pdv2, **V2_PROP}
        ),  # the realistic row plus the baseline's proposal rows, fine-tuned (--init) from priordrive-v2-short
        _exp(
            "priordrive-v2-prop-fine-short",
            V2_REAL_FINETUNE,
            V2_PRIORS,
            **{**pdv2, **V2_PROP, "fine_bev": True},
        ),  # the same with 0.5 m output features, fine-tuned from it
        _exp("priordrive-v2-nolocal-short", V2_REAL, V2_PRIORS, **{**pdv2, "priors": ("sd", "hd")}),
        # the HD prior's lines joined where their map records meet (MapperConfig.join_hd_prior; PriorBench format 5,
        # whose HD-EX offsets are per line), fine-tuned (--init) from the two above
        _exp(
            "priordrive-v2-nolocal-join-short",
            V2_REAL,
            V2_PRIORS,
            **{**pdv2, "priors": ("sd", "hd"), "join_hd_prior": True},
        ),  # fmt: skip
        _exp(
            "priordrive-v2-prop-join-short", V2_REAL_FINETUNE, V2_PRIORS, **{**pdv2, **V2_PROP, "join_hd_prior": True}
        ),
        _exp(
            "priordrive-v2-prop-join-hddrop-short",
            V2_REAL_HDDROP,
            V2_PRIORS,
            **{**pdv2, **V2_PROP, "join_hd_prior": True},
        ),  # fmt: skip
        # ablations (b) and HPQuery (c) in the realistic setting: each a one-change variant of priordrive-v2-short
        *(
            _exp(f"priordrive-v2-{suffix}-short", V2_REAL, V2_PRIORS, **{**pdv2, **change})
            for suffix, change in V2_ABLATIONS.items()
        ),
        _exp("baseline", full),
        _exp("priordrive", full, **pd),
        # ablations (short schedule, every row the same)
        _exp("baseline-short", SHORT),
        _exp("priordrive-short", SHORT, **pd),
        _exp("no-uve-short", SHORT, **{**pd, "prior_encoder": "mlp", "uve_weights": None}),
        _exp("no-pretrain-short", SHORT, **{**pd, "uve_weights": None}),
        _exp("no-sd-short", SHORT, **{**pd, "priors": ("hd", "local")}),
        _exp("no-local-short", SHORT, **{**pd, "priors": ("sd", "hd")}),
        _exp("no-hd-short", SHORT, **{**pd, "priors": ("sd", "local")}),
        _exp("replace-short", SHORT, **{**pd, "hpquery": "replace"}),
        _exp("add-short", SHORT, **{**pd, "hpquery": "add"}),
        _exp("local1-short", SHORT, DataConfig(max_local_maps=1), **pd),
        _exp("local2-short", SHORT, DataConfig(max_local_maps=2), **pd),
        _exp("radius10-short", SHORT, DataConfig(search_radius_m=10.0), **pd),
        _exp("radius15-short", SHORT, DataConfig(search_radius_m=15.0), **pd),
        _exp("outdated-short", SHORT, DataConfig(hd_mode=HDEX_OUTDATED), **pd),
        # table (f), on a large-window build
        _exp("baseline-large-short", SHORT, **LARGE),
        _exp("priordrive-large-short", SHORT, **{**pd, **LARGE}),
    ]
    return {e.name: e for e in exps}


EXPERIMENTS: dict[str, Experiment] = _registry()


def get(name: str) -> Experiment:
    if name not in EXPERIMENTS:
        raise KeyError(f"unknown experiment {name!r}; known: {', '.join(EXPERIMENTS)}")
    return EXPERIMENTS[name]
