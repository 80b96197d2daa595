"""What every training loop of the model wing shares (the mapper's and the UVE pre-training's): the learning-rate
schedule, optimizer state in safetensors and per-epoch seeds (their progress bar: ``model.cli_common.progress_bar``)."""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file
from torch import Tensor

# Epoch e of a run with seed s draws from seed s * stride + e: data order, augmentation and dropout are
# reseeded per epoch, so a run resumed at an epoch boundary is bit-identical to an uninterrupted one.
MAPPER_EPOCH_STRIDE = 1000
UVE_EPOCH_STRIDE = 1_000_003  # the pre-training's own stride (weights/uve was trained with it)


def warmup_cosine_lr(step: int, total: int, lr: float, warmup: int, min_ratio: float) -> float:
    """Linear warm-up over ``warmup`` steps, then cosine to ``lr * min_ratio`` at ``total``; a pure function of
    the step (resumable)."""
    if step < warmup:
        return lr * (step + 1) / warmup
    t = min(1.0, (step - warmup) / max(1, total - warmup))
    return lr * (min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * t)))


def epoch_seed(seed: int, epoch: int, stride: int = MAPPER_EPOCH_STRIDE) -> int:
    return seed * stride + epoch


def atomic_write(path: Path, write: Callable[[Path], object]) -> None:
    """``write`` to a temporary name beside ``path``, then rename: a reader never sees half a file."""
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def save_optimizer(opt: torch.optim.Optimizer, path: Path) -> None:
    """The optimizer's per-parameter state (AdamW moments, step) as safetensors ``"<index>.<name>"``."""
    out: dict[str, Tensor] = {}
    for i, st in opt.state_dict()["state"].items():
        for k, v in st.items():
            out[f"{i}.{k}"] = torch.as_tensor(v).detach().clone().contiguous()
    atomic_write(path, lambda p: save_file(out, str(p)))


def load_optimizer(opt: torch.optim.Optimizer, path: Path) -> None:
    """The inverse of :func:`save_optimizer` (hyper-parameters stay those of ``opt``)."""
    flat = load_file(str(path))
    sd = opt.state_dict()
    state: dict[int, dict[str, Tensor]] = {}
    for key, v in flat.items():
        i, name = key.split(".", 1)
        state.setdefault(int(i), {})[name] = v
    sd["state"] = state
    opt.load_state_dict(sd)
