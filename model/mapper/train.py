"""Training and inference over a built PriorBench dataset.

``train``: AdamW, linear warm-up then cosine decay, gradient clipping, a rich progress bar (loss, frames/s),
validation mAP with the project's evaluator every ``val_every`` epochs on a fixed subset of the val split, a
checkpoint after every epoch (``mapper.safetensors``, ``optimizer.safetensors``, ``state.json`` written last),
resumable at epoch boundaries, deterministic by seed (data order, dropout and initialisation derive from
(seed, epoch)). ``predict``: a model over a split -> evaluator samples (tokens as ``bench export-gt``).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rich.console import Console
from rich.progress import Progress, TextColumn
from torch.utils.data import DataLoader, Subset

from model.cli_common import progress_bar
from model.conventions import LAYER_HD, LAYER_IDS
from model.evaluation.evaluator import EvalResult, evaluate
from model.evaluation.samples import Sample
from model.mapper.checkpoint import CONFIG_FILE, WEIGHTS_FILE, load_mapper, resolve, save_mapper
from model.mapper.config import MapperConfig
from model.mapper.criterion import criterion
from model.mapper.data import augment, draw_augmentation, priors_of, sweeps_of, targets_of, withhold_layer
from model.mapper.experiments import Experiment
from model.mapper.model import Mapper, build_mapper
from model.mapper.predictor import Predictor
from model.priorbench.config import HDEX_PAPER
from model.priorbench.loader import BenchReader
from model.priorbench.torch_data import Batch, PriorBenchDataset, collate
from model.priors.vectors import ordered_layers
from model.training import atomic_write, epoch_seed, load_optimizer, save_optimizer, warmup_cosine_lr

OPTIM_FILE = "optimizer.safetensors"
STATE_FILE = "state.json"
LOG_FILE = "log.jsonl"


AUTO_THREADS_EVERY = 25  # steps
AUGMENT_SEED_OFFSET = 7919  # the augmentation's generator: epoch seed + this (apart from the data order's)


def pick_threads(current: int, cores: int | None = None, load: float | None = None) -> int:
    """All cores when the rest of the machine is idle, else one: intra-op threads that wait on each other at
    every barrier slow a step down many times when other processes take their cores (measured: 14-28 s per
    step with 2 threads beside other jobs, 1.4-3.7 s with 1). ``load`` (1-minute load average, default the
    machine's) counts this process's own ``current`` threads, which are subtracted."""
    cores = cores or os.cpu_count() or 1
    load = os.getloadavg()[0] if load is None else load
    others = load - current
    return cores if others < 0.5 else 1


def dataset_for(
    exp: Experiment, data: str | Path, split: str, local_predictions: Sequence[str | Path] = ()
) -> PriorBenchDataset:
    layers = ordered_layers(exp.model.priors)
    return PriorBenchDataset(data, split, layers=layers, hd_mode=exp.data.hd_mode,
                             max_local_maps=exp.data.max_local_maps, local_predictions=local_predictions,
                             search_radius_m=exp.data.search_radius_m,
                             other_trips_only=exp.data.other_trips_only,
                             join_hd_lines=exp.model.join_hd_prior)  # fmt: skip


def weights_dataset(
    data: str | Path,
    split: str,
    layers: Sequence[str],
    meta: dict[str, Any],
    local_predictions: Sequence[str | Path] = (),
    hd_mode: str | None = None,
    other_trips_only: bool | None = None,
    *,
    join_hd_lines: bool,
) -> PriorBenchDataset:
    """A split as saved weights take it: their ``meta["data"]`` (HD-EX mode, local-map count, radius, other
    trips only), each overridable, as ``priordrive predict`` builds it; ``join_hd_lines`` is the weights'
    ``MapperConfig.join_hd_prior``, required: the callers hold the config, and a model fed its HD prior otherwise
    than it was trained scores less without any error."""
    dcfg = meta.get("data", {})
    others = dcfg.get("other_trips_only", False) if other_trips_only is None else other_trips_only
    return PriorBenchDataset(data, split, layers=ordered_layers(layers), hd_mode=hd_mode or dcfg.get("hd_mode", HDEX_PAPER),
                             max_local_maps=dcfg.get("max_local_maps"), local_predictions=local_predictions,
                             search_radius_m=dcfg.get("search_radius_m"), other_trips_only=others,
                             join_hd_lines=join_hd_lines)  # fmt: skip


def check_window(reader: BenchReader, cfg: MapperConfig) -> None:
    """A model maps the window its dataset was built for (GT and priors are clipped to it)."""
    win = reader.window
    if (win.range_x, win.range_y) != (cfg.range_x, cfg.range_y):
        raise ValueError(f"{reader.root} was built for a {2 * win.range_x:g} x {2 * win.range_y:g} m window, the model "
                         f"{cfg.name} maps {2 * cfg.range_x:g} x {2 * cfg.range_y:g} m (bench build --window)")  # fmt: skip


def epoch_order(ds: PriorBenchDataset, n_frames: int, generator: torch.Generator, balance: bool) -> list[int]:
    """The dataset indices of one epoch: a permutation's first ``n_frames``, or with ``balance`` a draw with
    replacement weighted 1 / (frames of the frame's world)."""
    if not balance:
        return torch.randperm(len(ds), generator=generator)[:n_frames].tolist()
    trips = ds.reader.manifest["trips"]
    worlds = np.array([trips[ds.reader.meta(int(fid))[2]]["world"] for fid in ds.ids])
    _, inverse, counts = np.unique(worlds, return_inverse=True, return_counts=True)
    weights = torch.as_tensor(1.0 / counts[inverse], dtype=torch.float64)
    return torch.multinomial(weights, n_frames, replacement=True, generator=generator).tolist()


def _loader(ds: Any, batch_size: int, shuffle_seed: int | None) -> DataLoader[Any]:
    g = None
    if shuffle_seed is not None:
        g = torch.Generator().manual_seed(shuffle_seed)
    return DataLoader(ds, batch_size=batch_size, shuffle=g is not None, generator=g, collate_fn=collate, num_workers=0)


def forward_batch(model: Mapper, batch: Batch) -> Any:
    priors = priors_of(batch, model.cfg) if model.cfg.uses_priors else None
    return model(sweeps_of(batch), priors)


@torch.no_grad()
def predict_with_gt(
    model: Mapper, ds: Any, batch_size: int = 8, on_batch: Callable[[int], None] | None = None, decode: str = "queries"
) -> tuple[list[Sample], list[Sample]]:
    """Predictions for every frame of ``ds`` in the evaluator's form (metres, ego frame, sigmoid scores) and
    the frames' GT samples (the clipped lines the items carry); ``decode`` as :class:`Predictor`'s."""
    predictor = Predictor(model, {}, model.cfg.name, decode=decode)
    out: list[Sample] = []
    gt: list[Sample] = []
    for batch in _loader(ds, batch_size, None):
        preds = predictor.predict_batch(sweeps_of(batch), batch.priors)
        for i, (token, pr) in enumerate(zip(batch.token, preds, strict=True)):
            out.append(Sample(token, pr.labels, list(pr.points.astype(np.float64)), pr.scores.astype(np.float64)))
            labels = batch.gt_labels[i][batch.gt_mask[i]].numpy()
            gt.append(Sample(token, labels, [ln.astype(np.float64) for ln in batch.gt_lines[i]]))
        if on_batch:
            on_batch(len(batch))
    return out, gt


def predict(
    model: Mapper, ds: Any, batch_size: int = 8, on_batch: Callable[[int], None] | None = None, decode: str = "queries"
) -> list[Sample]:
    """Predictions for every frame of ``ds`` in the evaluator's form (metres, ego frame, sigmoid scores)."""
    return predict_with_gt(model, ds, batch_size, on_batch, decode)[0]


def validate(
    model: Mapper, exp: Experiment, data: str | Path, frames: int, local_predictions: Sequence[str | Path] = ()
) -> EvalResult:
    ds = dataset_for(exp, data, "val", local_predictions)
    idx = val_subset(len(ds), frames, exp.train.val_spread)
    pred, gt = predict_with_gt(model, Subset(ds, idx), exp.train.batch_size)  # GT from the items: no second read
    return evaluate(gt, pred)


def val_subset(n: int, frames: int, spread: bool) -> list[int]:
    """The fixed validation frames: ``frames`` evenly spaced over the split (every world of it), or its first
    ``frames`` (the order of the first rounds' val numbers, which all came from the first worlds)."""
    if frames >= n:
        return list(range(n))
    return np.linspace(0, n - 1, frames).round().astype(int).tolist() if spread else list(range(frames))


def _progress(console: Console, enabled: bool) -> Progress:
    return progress_bar(TextColumn("[bold]{task.description}"), TextColumn("{task.fields[info]}"), console=console,
                        enabled=enabled)  # fmt: skip


def _save(out: Path, model: Mapper, opt: torch.optim.Optimizer, state: dict[str, Any]) -> None:
    meta = {"experiment": state["experiment"]["name"], "epoch": state["epoch"], "seed": state["seed"],
            "data": state["experiment"]["data"], "local_predictions": state.get("local_predictions", [])}  # fmt: skip
    save_mapper(out, model, meta)
    save_optimizer(opt, out / OPTIM_FILE)
    # last: marks a complete checkpoint
    atomic_write(out / STATE_FILE, lambda p: p.write_text(json.dumps(state, indent=2) + "\n"))


def _batches(loader: DataLoader[Any], limit: int | None) -> Iterator[Batch]:
    for i, batch in enumerate(loader):
        if limit is not None and i >= limit:
            return
        yield batch


def train(
    exp: Experiment,
    data: str | Path,
    out: str | Path,
    seed: int = 0,
    resume: bool = False,
    progress: bool = True,
    console: Console | None = None,
    stop_after: int | None = None,
    local_predictions: Sequence[str | Path] = (),
    auto_threads: bool = False,
    init: str | Path | None = None,
) -> dict[str, Any]:
    """Train ``exp`` on the train split of ``data``; returns the final state (history of losses and val mAP).

    ``auto_threads``: re-pick the torch thread count every ``AUTO_THREADS_EVERY`` steps with
    :func:`pick_threads` (threads change speed, not results: the same seed gives the same schedule).

    ``stop_after``: end this call after that many epochs (the schedule stays the full one; ``resume`` goes on).
    ``local_predictions``: prediction files (``priordrive predict --npz``) used as the online local priors
    instead of the dataset's stand-in maps.
    ``init``: a mapper checkpoint (folder or shipped name) whose tensors of the same name and shape start this
    run (fine-tuning, as MapTR's ``load_from``); the others keep their initialisation. Recorded in the state."""
    console = console or Console(stderr=True)
    out = Path(out)
    tc = exp.train
    if tc.hd_drop_p > 0 and LAYER_HD not in exp.model.priors:
        raise ValueError(f"{exp.name}: hd_drop_p withholds the HD prior of a model that takes none")
    torch.manual_seed(seed)
    model = build_mapper(exp.model)
    opt = model.configure_optimizer(tc.lr, tc.weight_decay)
    local = [str(p) for p in local_predictions]
    train_ds = dataset_for(exp, data, "train", local)
    check_window(train_ds.reader, exp.model)
    n_frames = len(train_ds) if tc.max_frames is None else min(tc.max_frames, len(train_ds))
    if n_frames == 0:
        raise ValueError(f"{data}: the train split has no frames")
    steps_per_epoch = math.ceil(n_frames / tc.batch_size)
    total = steps_per_epoch * tc.epochs
    state: dict[str, Any] = {"experiment": exp.to_dict(), "seed": seed, "epoch": 0, "step": 0, "history": [],
                             "data": str(data), "local_predictions": local}  # fmt: skip
    if init is not None:
        state["init"] = init_from(model, init)
        console.print(f"init from {init}: {state['init']['loaded']} tensors loaded, {state['init']['kept']} kept")
    if resume:
        if not (out / STATE_FILE).exists():
            raise FileNotFoundError(f"--resume: no checkpoint in {out}")
        prev = json.loads((out / STATE_FILE).read_text())
        if (prev["experiment"] != json.loads(json.dumps(exp.to_dict())) or prev["seed"] != seed
                or prev.get("local_predictions", []) != local
                or prev.get("init", {}).get("weights_sha256") != state.get("init", {}).get("weights_sha256")):  # fmt: skip
            raise ValueError(f"--resume: the checkpoint in {out} was trained with another configuration or seed")
        loaded, _ = load_mapper(out)
        model.load_state_dict(loaded.state_dict())
        load_optimizer(opt, out / OPTIM_FILE)
        state = {**prev, "experiment": exp.to_dict()}
    out.mkdir(parents=True, exist_ok=True)
    (out / "experiment.json").write_text(json.dumps(exp.to_dict(), indent=2) + "\n")
    log = (out / LOG_FILE).open("a")
    console.print(f"training {exp.name}: {n_frames} frames x {tc.epochs} epochs, batch {tc.batch_size}, "
                  f"{total} steps, {sum(p.numel() for p in model.parameters()) / 1e6:.2f} M parameters")  # fmt: skip
    with _progress(console, progress) as bar:
        task = bar.add_task(exp.name, total=total, completed=state["step"], info="")
        last = tc.epochs if stop_after is None else min(tc.epochs, state["epoch"] + stop_after)
        for epoch in range(state["epoch"], last):
            es = epoch_seed(seed, epoch)
            torch.manual_seed(es)  # dropout of this epoch
            model.train()
            order = epoch_order(train_ds, n_frames, torch.Generator().manual_seed(es), tc.balance_worlds)
            loader = _loader(Subset(train_ds, order), tc.batch_size, None)
            t0, seen = time.perf_counter(), 0
            sums: dict[str, float] = {}
            aug = torch.Generator().manual_seed(es + AUGMENT_SEED_OFFSET)  # its own stream: the order stays
            augmenting = tc.flip_p > 0 or tc.prior_shift_m > 0 or tc.prior_rot_deg > 0 or tc.frame_rot_deg > 0
            for batch in _batches(loader, None):
                step = state["step"]
                if auto_threads and step % AUTO_THREADS_EVERY == 0:
                    torch.set_num_threads(pick_threads(torch.get_num_threads()))
                if augmenting:
                    augment(batch, *draw_augmentation(len(batch), tc.flip_p, tc.prior_shift_m,
                                                      tc.prior_rot_deg, aug, tc.frame_rot_deg))  # fmt: skip
                if tc.hd_drop_p > 0:  # drawn after the augmentation, so runs without it keep their stream
                    drop = torch.rand(len(batch), generator=aug) < tc.hd_drop_p
                    withhold_layer(batch, LAYER_IDS[LAYER_HD], drop)
                for group in opt.param_groups:
                    group["lr"] = warmup_cosine_lr(step, total, tc.lr, tc.warmup_steps, tc.lr_min_ratio)
                losses = criterion(forward_batch(model, batch), targets_of(batch, model.cfg), model.cfg)
                opt.zero_grad(set_to_none=True)
                losses["total"].backward()
                torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
                opt.step()
                state["step"] = step + 1
                seen += len(batch)
                for k, v in losses.items():
                    sums[k] = sums.get(k, 0.0) + float(v.detach())
                n_b = state["step"] - epoch * steps_per_epoch
                rate = seen / (time.perf_counter() - t0)
                bar.update(task, advance=1, info=f"ep {epoch + 1} loss {sums['total'] / n_b:.3f} {rate:.1f} fr/s")
            n_b = max(1, state["step"] - epoch * steps_per_epoch)
            rec: dict[str, Any] = {"epoch": epoch + 1, "step": state["step"], "seconds": round(time.perf_counter() - t0, 1),
                                   **{f"loss_{k}": round(v / n_b, 4) for k, v in sums.items()}}  # fmt: skip
            if (epoch + 1) % tc.val_every == 0 or epoch + 1 == tc.epochs:
                res = validate(model, exp, data, tc.val_frames, local)
                rec["val_mAP"] = round(100 * res.map, 2)
                rec["val_AP"] = {k: round(100 * v, 2) for k, v in res.ap.items()}
            state["epoch"] = epoch + 1
            state["history"].append(rec)
            log.write(json.dumps(rec) + "\n")
            log.flush()
            _save(out, model, opt, state)
            console.print(_epoch_line(rec))
    log.close()
    return state


def init_from(model: Mapper, init: str | Path) -> dict[str, Any]:
    """Copy ``init``'s tensors into ``model`` where name and shape agree; what was loaded, kept and from where."""
    try:
        path = resolve(init)
        src, _ = load_mapper(path)
    except FileNotFoundError as e:
        raise FileNotFoundError(f"--init: {e}") from None
    own = model.state_dict()
    same = {k: v for k, v in src.state_dict().items() if k in own and own[k].shape == v.shape}
    if not same:
        raise ValueError(f"--init: {init} shares no tensor with {model.cfg.name}")
    model.load_state_dict(same, strict=False)
    digest = hashlib.sha256((path / WEIGHTS_FILE).read_bytes()).hexdigest()
    return {"path": str(init), "weights_sha256": digest, "loaded": len(same), "kept": len(own) - len(same)}


def _epoch_line(rec: dict[str, Any]) -> str:
    line = f"epoch {rec['epoch']}: loss {rec['loss_total']:.3f} ({rec['seconds']:.0f} s)"
    if "val_mAP" in rec:
        aps = " ".join(f"{k} {v:.1f}" for k, v in rec["val_AP"].items())
        line += f" | val mAP {rec['val_mAP']:.2f} ({aps})"
    return line


__all__ = ["CONFIG_FILE", "WEIGHTS_FILE", "predict", "train", "validate"]
