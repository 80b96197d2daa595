"""``priordrive pretrain``: pre-train the UVE by position modelling (torch is imported only when it runs)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from model.uve.config import CORRUPTION_MODES, PretrainConfig, UVEConfig

_D = PretrainConfig()
_U = UVEConfig()


def pretrain(
    data: str = typer.Option(..., help="patch source: synthetic:N[:SEED] or a .json / .npz patch file"),
    out: Path = typer.Option(..., help="checkpoint folder (uve.safetensors, optimizer.safetensors, config.json)"),
    mode: str = typer.Option(_D.mode, help=f"corruption: {' | '.join(CORRUPTION_MODES)}"),
    epochs: int = typer.Option(_D.epochs, min=1),
    seed: int = typer.Option(_D.seed),
    batch_size: int = typer.Option(_D.batch_size, min=1),
    lr: float = typer.Option(_D.lr),
    warmup_steps: int = typer.Option(_D.warmup_steps, min=0),
    val_fraction: float = typer.Option(_D.val_fraction, min=0.0, max=0.9, help="held-out tail of the source"),
    dim: int = typer.Option(_U.dim, help="UVE width D"),
    intra_layers: int = typer.Option(_U.intra_layers, help="M intra-vector layers"),
    inter_layers: int = typer.Option(_U.inter_layers, help="N inter-vector layers"),
    threads: int = typer.Option(0, help="torch CPU threads (0 = torch's default)"),
    resume: bool = typer.Option(False, help="continue the checkpoint in --out up to --epochs"),
    eval_only: bool = typer.Option(False, help="only evaluate the checkpoint in --out (held-out tail, --mode)"),
    progress: bool = typer.Option(True, help="show a progress bar"),
) -> None:
    """Pre-train the UVE (noise / mask position modelling) and report held-out RMSE against identity."""
    import torch

    from model.uve.data import open_source
    from model.uve.pretrain import evaluate_checkpoint, pretrain_uve

    if mode not in CORRUPTION_MODES:
        raise typer.BadParameter(f"--mode must be one of {CORRUPTION_MODES}")
    if threads > 0:
        torch.set_num_threads(threads)
    ucfg = UVEConfig(dim=dim, intra_layers=intra_layers, inter_layers=inter_layers)
    pcfg = PretrainConfig(
        mode=mode,
        epochs=epochs,
        seed=seed,
        batch_size=batch_size,
        lr=lr,
        warmup_steps=warmup_steps,
        val_fraction=val_fraction,
    )
    console = Console()
    try:
        source = open_source(data)
        if eval_only:
            last = evaluate_checkpoint(out, source, mode)
            title = f"held-out reconstruction RMSE (m), {last['num_val']} patches, mode {mode}, epoch {last['epoch']}"
        else:
            msg = f"pre-training UVE on {len(source)} patches from {data!r}, mode {mode}, {epochs} epochs"
            console.print(msg, soft_wrap=True)
            meta = pretrain_uve(source, out, ucfg, pcfg, resume=resume, progress=progress, log=_soft(console))
            last = meta["history"][-1] if meta["history"] else {}
            title = f"held-out reconstruction RMSE (m), {meta['num_val']} patches, epoch {last.get('epoch')}"
    except (ValueError, FileNotFoundError) as e:
        raise typer.BadParameter(str(e)) from e
    if "rmse_model_all" in last:
        table = Table(title=title)
        table.add_column("points")
        table.add_column("UVE", justify="right")
        table.add_column("identity", justify="right")
        for sub in ("corrupted", "noised", "masked", "clean", "all"):
            if f"rmse_model_{sub}" in last:
                table.add_row(sub, f"{last[f'rmse_model_{sub}']:.3f}", f"{last[f'rmse_identity_{sub}']:.3f}")
        console.print(table)
    console.print(f"checkpoint: {out}")


def _soft(console: Console) -> Callable[[str], None]:
    return lambda s: console.print(s, soft_wrap=True)
