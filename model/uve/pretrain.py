"""UVE pre-training by position modelling: noise & mask generator, reconstruction MLP, RMSE, evaluation.

Training: AdamW, warm-up + cosine, gradient clipping, one checkpoint per epoch (``uve.safetensors`` weights,
``optimizer.safetensors`` AdamW moments, ``config.json`` configurations + history; no pickles), reseeded per
epoch so that runs are deterministic and a resumed run equals an uninterrupted one.

Corruption (all randomness from one ``torch.Generator``):
- segment level: each real vector is picked with probability ``segment_ratio``; a contiguous sub-segment of
  ``U[segment_min_points, P]`` of its points is corrupted;
- point level: each real point is picked with probability ``point_ratio``;
- ``noise``: N(0, noise_std_m) metres on x and y only; ``mask``: coordinates set to ``mask_value`` (window
  units) and the point's mask flag raised (a learned embedding); ``noise+mask``: each corrupted segment / point
  is masked with probability ``mask_prob``, noised otherwise. Directions, classes and sources stay as given.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from rich.progress import (
    Progress,
    TextColumn,
)
from safetensors.torch import load_file, save_file
from torch import Tensor, nn

from model.cli_common import progress_bar
from model.training import (
    UVE_EPOCH_STRIDE,
    atomic_write,
    epoch_seed,
    load_optimizer,
    save_optimizer,
    warmup_cosine_lr,
)
from model.uve.config import PretrainConfig, UVEConfig
from model.uve.data import PatchSource
from model.uve.model import UVE, build_uve
from model.uve.packing import PackedMap, PriorBatch, collate_maps, pack_map

RMSE_EPS = 1e-8  # keeps the sqrt differentiable at a perfect fit


@dataclass(frozen=True)
class Corruption:
    batch: PriorBatch  # corrupted input (xy changed, point_flag = masked)
    noised: Tensor  # (B, V, P) bool
    masked: Tensor  # (B, V, P) bool

    @property
    def corrupted(self) -> Tensor:
        return self.noised | self.masked


def _uniform_int(low: Tensor | int, high: Tensor | int, shape: Sequence[int], g: torch.Generator) -> Tensor:
    """Integers uniform in [low, high] (inclusive), broadcasting tensor bounds."""
    u = torch.rand(*shape, generator=g)
    return (torch.as_tensor(low) + (u * (torch.as_tensor(high) - low + 1)).floor()).long()


def corrupt(batch: PriorBatch, ucfg: UVEConfig, pcfg: PretrainConfig, g: torch.Generator) -> Corruption:
    b, v, p = batch.shape
    real = batch.vec_mask[:, :, None].expand(b, v, p)  # (B, V, P)
    # Segment level: one contiguous run of points in a fraction of the vectors.
    seg_vec = (torch.rand(b, v, generator=g) < pcfg.segment_ratio) & batch.vec_mask  # (B, V)
    length = _uniform_int(min(pcfg.segment_min_points, p), p, (b, v), g)  # (B, V)
    start = _uniform_int(0, p - length, (b, v), g)  # (B, V)
    idx = torch.arange(p)
    seg = seg_vec[..., None] & (idx >= start[..., None]) & (idx < (start + length)[..., None])  # (B, V, P)
    # Point level.
    pt = (torch.rand(b, v, p, generator=g) < pcfg.point_ratio) & real  # (B, V, P)
    seg_is_mask = torch.rand(b, v, generator=g) < pcfg.mask_prob  # (B, V)
    pt_is_mask = torch.rand(b, v, p, generator=g) < pcfg.mask_prob  # (B, V, P)
    eps = torch.randn(b, v, p, 2, generator=g) * pcfg.noise_std_m  # (B, V, P, 2) metres
    if pcfg.mode == "noise":
        masked = torch.zeros_like(seg)
    elif pcfg.mode == "mask":
        masked = seg | pt
    else:
        masked = (seg & seg_is_mask[..., None]) | (pt & pt_is_mask)
    noised = (seg | pt) & ~masked
    scale = batch.xy.new_tensor([ucfg.range_x, ucfg.range_y])
    xy = batch.xy + eps / scale * noised[..., None]  # window units
    xy = torch.where(masked[..., None], torch.full_like(xy, pcfg.mask_value), xy)
    return Corruption(batch=batch.replace(xy=xy, point_flag=batch.point_flag | masked), noised=noised, masked=masked)


class UVEPretrainer(nn.Module):
    """UVE + reconstruction MLP: point features (B, V, P, D) -> coordinates (B, V, P, 2) in window units."""

    def __init__(self, cfg: UVEConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = build_uve(cfg)
        self.head = nn.Sequential(nn.Linear(cfg.dim, cfg.dim), nn.GELU(), nn.Linear(cfg.dim, 2))

    def forward(self, batch: PriorBatch) -> Tensor:
        return self.head(self.encoder(batch).points)  # (B, V, P, 2)


def squared_error_m(pred: Tensor, target: Tensor, cfg: UVEConfig) -> Tensor:
    """Squared Euclidean distance in metres per point: (B, V, P, 2) x2 -> (B, V, P)."""
    scale = pred.new_tensor([cfg.range_x, cfg.range_y])
    return (((pred - target) * scale) ** 2).sum(-1)


def rmse_loss(pred: Tensor, target: Tensor, vec_mask: Tensor, cfg: UVEConfig) -> Tensor:
    """RMSE in metres over all points of all real vectors (the paper's loss)."""
    w = vec_mask[:, :, None].expand(pred.shape[:3]).to(pred.dtype)  # (B, V, P)
    mse = (squared_error_m(pred, target, cfg) * w).sum() / w.sum().clamp_min(1.0)
    return torch.sqrt(mse + RMSE_EPS)


@torch.no_grad()
def evaluate_rmse(
    model: UVEPretrainer, maps: Sequence[PackedMap], pcfg: PretrainConfig, batch_size: int | None = None
) -> dict[str, float]:
    """Reconstruction RMSE (metres) on ``maps`` under a fixed corruption (``pcfg.eval_seed``), for the model and
    for the identity baseline (the corrupted input returned as is): over all points, corrupted points, and the
    noised / masked / clean (uncorrupted) subsets."""
    cfg = model.cfg
    was_training = model.training
    model.eval()
    g = torch.Generator().manual_seed(pcfg.eval_seed)
    sums: dict[str, float] = {}
    counts: dict[str, float] = {}
    bs = batch_size or pcfg.batch_size
    for i in range(0, len(maps), bs):
        batch = collate_maps(maps[i : i + bs])
        c = corrupt(batch, cfg, pcfg, g)
        real = batch.vec_mask[:, :, None].expand(c.noised.shape)
        subsets = {
            "all": real,
            "corrupted": c.corrupted,
            "noised": c.noised,
            "masked": c.masked,
            "clean": real & ~c.corrupted,
        }
        for name, pred in (("model", model(c.batch)), ("identity", c.batch.xy)):
            err = squared_error_m(pred, batch.xy, cfg)
            for sub, sel in subsets.items():
                key = f"{name}_{sub}"
                sums[key] = sums.get(key, 0.0) + float(err[sel].sum())
                counts[key] = counts.get(key, 0.0) + float(sel.sum())
    model.train(was_training)
    out = {f"rmse_{k}": (sums[k] / counts[k]) ** 0.5 for k in sums if counts[k] > 0}
    out["num_points"] = counts.get("model_all", 0.0)
    out["num_corrupted"] = counts.get("model_corrupted", 0.0)
    return out


# ----------------------------------------------------------------------------------------------------------------
# Training loop and checkpoints

WEIGHTS_FILE = "uve.safetensors"
OPTIM_FILE = "optimizer.safetensors"
CONFIG_FILE = "config.json"


def _lr_at(step: int, total: int, pcfg: PretrainConfig) -> float:
    return warmup_cosine_lr(step, total, pcfg.lr, pcfg.warmup_steps, pcfg.lr_min_ratio)


def _epoch_seed(seed: int, epoch: int) -> int:
    return epoch_seed(seed, epoch, UVE_EPOCH_STRIDE)  # data order, corruption and dropout of the epoch


def epoch_batches(sizes: Sequence[int], pcfg: PretrainConfig, g: torch.Generator) -> list[list[int]]:
    """Shuffled batches of indices; within buckets of ``bucket_batches`` batches, patches of similar vector
    count go together (less padding)."""
    order = torch.randperm(len(sizes), generator=g).tolist()
    bs, span = pcfg.batch_size, pcfg.batch_size * max(1, pcfg.bucket_batches)
    batches: list[list[int]] = []
    for i in range(0, len(order), span):
        chunk = sorted(order[i : i + span], key=lambda j: sizes[j])  # stable: ties keep the shuffled order
        batches += [chunk[k : k + bs] for k in range(0, len(chunk), bs)]
    return [batches[i] for i in torch.randperm(len(batches), generator=g).tolist()]


def split_holdout(n: int, val_fraction: float) -> tuple[range, range]:
    """The last ``val_fraction`` of the patches (at least one when n >= 2) are held out."""
    n_val = 0 if n < 2 or val_fraction <= 0 else max(1, round(n * val_fraction))
    return range(0, n - n_val), range(n - n_val, n)


def save_checkpoint(out: Path, model: UVEPretrainer, opt: torch.optim.Optimizer, meta: dict[str, Any]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    atomic_write(out / WEIGHTS_FILE, lambda p: save_file(state, str(p)))
    save_optimizer(opt, out / OPTIM_FILE)
    # Written last: its epoch count marks the checkpoint as complete.
    atomic_write(out / CONFIG_FILE, lambda p: p.write_text(json.dumps(meta, indent=2)))


def load_pretrainer(out: str | Path) -> tuple[UVEPretrainer, dict[str, Any]]:
    """The UVE + reconstruction head of a checkpoint folder, and its JSON metadata."""
    out = Path(out)
    meta = json.loads((out / CONFIG_FILE).read_text())
    model = UVEPretrainer(UVEConfig.from_dict(meta["uve"]))
    model.load_state_dict(load_file(str(out / WEIGHTS_FILE)))
    return model, meta


def load_encoder(out: str | Path) -> UVE:
    """The pre-trained encoder of a checkpoint folder (for a mapper)."""
    return load_pretrainer(out)[0].encoder


def evaluate_checkpoint(out: str | Path, source: PatchSource, mode: str | None = None) -> dict[str, Any]:
    """Held-out metrics of a checkpoint on ``source`` (its held-out tail, as in training), optionally under
    another corruption ``mode`` than it was trained with."""
    model, meta = load_pretrainer(out)
    pcfg = PretrainConfig.from_dict(meta["pretrain"])
    if mode is not None:
        pcfg = PretrainConfig.from_dict({**pcfg.to_dict(), "mode": mode})
    _, val_idx = split_holdout(len(source), pcfg.val_fraction)
    if not len(val_idx):
        raise ValueError("no held-out patches (val_fraction is 0 or the source has one patch)")
    metrics = evaluate_rmse(model, [pack_map(source[i], model.cfg) for i in val_idx], pcfg)
    return {"epoch": meta["epoch"], "mode": pcfg.mode, "num_val": len(val_idx), **metrics}


def _progress(enabled: bool) -> Progress:
    return progress_bar(TextColumn("[bold]epoch {task.fields[epoch]}"), TextColumn("loss {task.fields[loss]:.3f} m"),
                        enabled=enabled)  # fmt: skip


def pretrain_uve(
    source: PatchSource,
    out: str | Path,
    ucfg: UVEConfig,
    pcfg: PretrainConfig,
    resume: bool = False,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Pre-train on ``source`` (held-out tail for evaluation); checkpoint every epoch into ``out``.

    With ``resume`` and a checkpoint in ``out``, continue from its last completed epoch up to ``pcfg.epochs``;
    the checkpoint's configurations must equal the given ones (``epochs`` aside). Returns the metadata."""
    out = Path(out)
    tr_idx, val_idx = split_holdout(len(source), pcfg.val_fraction)
    if not len(tr_idx):
        raise ValueError("no training patches")
    train_maps = [pack_map(source[i], ucfg) for i in tr_idx]
    val_maps = [pack_map(source[i], ucfg) for i in val_idx]
    torch.manual_seed(pcfg.seed)
    model = UVEPretrainer(ucfg)
    opt = torch.optim.AdamW(model.parameters(), lr=pcfg.lr, weight_decay=pcfg.weight_decay)
    meta: dict[str, Any] = {
        "uve": ucfg.to_dict(),
        "pretrain": pcfg.to_dict(),
        "epoch": 0,
        "step": 0,
        "num_train": len(tr_idx),
        "num_val": len(val_idx),
        "history": [],
    }
    if resume and (out / CONFIG_FILE).exists():
        model, saved = load_pretrainer(out)
        ignore = {"epochs"}
        diff = {k for k, v in pcfg.to_dict().items() if k not in ignore and saved["pretrain"].get(k) != v}
        if saved["uve"] != ucfg.to_dict() or diff:
            raise ValueError(f"checkpoint in {out} was trained with other settings ({sorted(diff) or 'uve'})")
        opt = torch.optim.AdamW(model.parameters(), lr=pcfg.lr, weight_decay=pcfg.weight_decay)
        load_optimizer(opt, out / OPTIM_FILE)
        meta.update(epoch=saved["epoch"], step=saved["step"], history=saved["history"])
        log(f"resuming from epoch {saved['epoch']} (step {saved['step']}) in {out}")
    sizes = [m.num_vectors for m in train_maps]
    steps_per_epoch = len(epoch_batches(sizes, pcfg, torch.Generator().manual_seed(0)))
    total = pcfg.epochs * steps_per_epoch
    step = int(meta["step"])
    model.train()
    with _progress(progress) as bar:
        for epoch in range(int(meta["epoch"]), pcfg.epochs):
            es = _epoch_seed(pcfg.seed, epoch)
            torch.manual_seed(es)  # dropout
            g = torch.Generator().manual_seed(es)  # order + corruption
            batches = epoch_batches(sizes, pcfg, g)
            task = bar.add_task("train", total=steps_per_epoch, epoch=epoch + 1, loss=float("nan"))
            run_loss = 0.0
            for k, idx in enumerate(batches):
                batch = collate_maps([train_maps[i] for i in idx])
                c = corrupt(batch, ucfg, pcfg, g)
                loss = rmse_loss(model(c.batch), batch.xy, batch.vec_mask, ucfg)
                for group in opt.param_groups:
                    group["lr"] = _lr_at(step, total, pcfg)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(model.parameters(), pcfg.grad_clip)
                opt.step()
                step += 1
                run_loss += float(loss.detach())
                bar.update(task, advance=1, loss=run_loss / (k + 1))
            metrics = evaluate_rmse(model, val_maps, pcfg) if val_maps else {}
            metrics = {"epoch": epoch + 1, "train_rmse": run_loss / steps_per_epoch, **metrics}
            meta.update(epoch=epoch + 1, step=step)
            meta["history"].append(metrics)
            save_checkpoint(out, model, opt, meta)
            log(_epoch_line(metrics))
    return meta


def _epoch_line(m: dict[str, Any]) -> str:
    s = f"epoch {m['epoch']}: train RMSE {m['train_rmse']:.3f} m"
    if "rmse_model_corrupted" in m:
        s += (
            f" | held-out corrupted: UVE {m['rmse_model_corrupted']:.3f} m vs identity "
            f"{m['rmse_identity_corrupted']:.3f} m | all: UVE {m['rmse_model_all']:.3f} m vs identity "
            f"{m['rmse_identity_all']:.3f} m"
        )
    return s
