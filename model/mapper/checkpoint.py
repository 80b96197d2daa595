"""Mapper checkpoints: ``mapper.safetensors`` (weights, buffers included) + ``config.json`` (MapperConfig and
metadata). No pickles; loading needs no network. Shipped weights live in ``weights/<name>/``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from safetensors.torch import load_file, save_file

from model.mapper.config import MapperConfig
from model.mapper.model import Mapper
from model.weights import shipped_path, weights_dir

WEIGHTS_FILE = "mapper.safetensors"
CONFIG_FILE = "config.json"


def save_mapper(out: str | Path, model: Mapper, meta: dict[str, Any] | None = None) -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().contiguous().clone() for k, v in model.state_dict().items()}
    save_file(state, str(out / WEIGHTS_FILE))
    cfg = model.cfg.to_dict()
    cfg["uve_weights"] = None  # the UVE weights are inside the mapper's own file now
    (out / CONFIG_FILE).write_text(json.dumps({"config": cfg, "meta": meta or {}}, indent=2) + "\n")
    return out


def resolve(name_or_path: str | Path) -> Path:
    """A checkpoint folder, or the name of a shipped one under ``weights/``."""
    p = Path(name_or_path)
    if (p / WEIGHTS_FILE).exists():
        return p
    shipped = shipped_path(name_or_path)
    if (shipped / WEIGHTS_FILE).exists():
        return shipped
    root = weights_dir()
    names = sorted(d.name for d in root.iterdir() if (d / WEIGHTS_FILE).exists()) if root.exists() else []
    raise FileNotFoundError(f"no mapper checkpoint at {name_or_path!r} (shipped: {', '.join(names) or 'none'})")


def load_mapper(name_or_path: str | Path) -> tuple[Mapper, dict[str, Any]]:
    path = resolve(name_or_path)
    doc = json.loads((path / CONFIG_FILE).read_text())
    cfg = MapperConfig.from_dict(doc["config"])
    model = Mapper(cfg)
    model.load_state_dict(load_file(str(path / WEIGHTS_FILE)))
    model.eval()
    return model, doc.get("meta", {})
