"""Inference out of training: a mapper loaded once; frames (sweep + fused priors in the ego frame) in,
post-processed vectors with scores out. ``priordrive predict`` and the service's ``POST /v1/predict`` both use it.

Priors take the one packer (``model.priors.packing``): whoever fetched them hands over a ``FramePriors`` in
``PRIOR_ORDER``, so a frame gets the same model input from PriorBench's reader and from the service's store.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from model.conventions import SWEEP_COLUMNS, SWEEP_OPTIONAL, Window
from model.mapper.checkpoint import CONFIG_FILE, WEIGHTS_FILE, load_mapper, resolve
from model.mapper.config import MapperConfig
from model.mapper.model import DECODES, Mapper, postprocess, segmentation_detections
from model.priors.packing import PaddedPriors, pack_priors, to_prior_batch
from model.priors.vectors import FramePriors, ordered_layers
from model.uve.model import UVE
from model.uve.packing import PriorBatch

MODEL_CARD = "MODEL_CARD.md"


def served_name(name_or_path: str | Path) -> str:
    """The name a model is served and recorded under: a checkpoint folder's own name, else the name as given."""
    folder = Path(str(name_or_path))
    return folder.name if (folder / WEIGHTS_FILE).exists() else str(name_or_path)


def seg_class_list(text: str) -> list[str]:
    """``--seg-classes`` as typed: comma-separated class names, or ``none`` for every class from the rows."""
    return [] if text.strip() == "none" else [c.strip() for c in text.split(",") if c.strip()]


class WeightsError(ValueError):
    """Weights that are missing or cannot be loaded (the message names the path)."""


@dataclass(frozen=True)
class FrameInput:
    """One frame to map."""

    sweep: NDArray[np.float32]  # (N, C) ego frame, C = 4 (SWEEP_COLUMNS) or 5 (+ SWEEP_OPTIONAL)
    priors: FramePriors | None = None  # fused priors in the ego frame; None = none


@dataclass(frozen=True)
class Prediction:
    """Post-processed vectors of one frame: top-k over query x class (``MapperConfig.topk``)."""

    labels: NDArray[np.int64]  # (k,) LABEL_IDS
    scores: NDArray[np.float32]  # (k,) sigmoid
    points: NDArray[np.float32]  # (k, P, 2) ego frame metres


def _card_summary(path: Path) -> str:
    """The model card's first paragraph after its title (empty when there is no card)."""
    card = path / MODEL_CARD
    if not card.exists():
        return ""
    paras = [p.strip() for p in card.read_text().split("\n\n") if p.strip() and not p.lstrip().startswith("#")]
    return " ".join(paras[0].split()) if paras else ""


class Predictor:
    """A mapper's weights, loaded once (a shipped name under ``weights/`` or a checkpoint folder)."""

    def __init__(
        self, model: Mapper, meta: dict[str, Any], name: str, path: Path | None = None, decode: str = DECODES[0]
    ) -> None:
        if decode not in DECODES:
            raise ValueError(f"decode must be one of {', '.join(DECODES)}, got {decode!r}")
        self.model = model.eval()
        self.decode = decode  # "segmentation": the vectorized raster instead of the decoder's rows
        self.meta = meta
        self.name = name
        self.path = path
        data = meta.get("data", {})
        # The data options it was trained with: what a caller feeds unless it says otherwise.
        self.hd_mode: str = data.get("hd_mode", "paper")
        self.max_local_maps: int | None = data.get("max_local_maps")
        self.other_trips_only: bool = bool(data.get("other_trips_only", False))
        self.search_radius_m: float | None = data.get("search_radius_m")

    @classmethod
    def load(cls, name_or_path: str | Path) -> Predictor:
        try:
            path = resolve(name_or_path)
            model, meta = load_mapper(path)
        except FileNotFoundError as e:
            raise WeightsError(str(e)) from None
        except Exception as e:  # truncated or foreign files fail in safetensors, json or load_state_dict alike
            raise WeightsError(f"{name_or_path}: unreadable mapper checkpoint ({type(e).__name__}: {e})") from None
        return cls(model, meta, served_name(name_or_path), path)

    # ------------------------------------------------------------------------------------------ description
    @property
    def cfg(self) -> MapperConfig:
        return self.model.cfg

    def set_seg_classes(self, classes: Sequence[str], threshold: float | None = None) -> None:
        """Decode these classes from the vectorized segmentation (cells above ``threshold``; None = the
        weights' own) instead of the weights' choice (``MapperConfig.seg_decode_classes``; empty = every class
        from the decoder's rows)."""
        thr = self.model.cfg.seg_decode_threshold if threshold is None else threshold
        self.model.cfg = dataclasses.replace(self.model.cfg, seg_decode_classes=tuple(classes),
                                             seg_decode_threshold=thr)  # fmt: skip  # validates both

    def set_seg_flip_mean(self, on: bool) -> None:
        """Segment the mean of the mirrored views (``MapperConfig.seg_flip_mean``) or the grid alone."""
        self.model.cfg = dataclasses.replace(self.model.cfg, seg_flip_mean=on)  # validates: needs the head

    @property
    def layers(self) -> tuple[str, ...]:
        """The prior layers the model takes, in ``PRIOR_ORDER``."""
        return ordered_layers(self.cfg.priors)

    @property
    def window(self) -> Window:
        return Window(self.cfg.range_x, self.cfg.range_y)

    @property
    def parameters(self) -> int:
        return sum(p.numel() for p in self.model.parameters())

    @property
    def config_hash(self) -> str:
        """sha256 of the canonical JSON config (names the architecture, not the weights)."""
        return hashlib.sha256(json.dumps(self.cfg.to_dict(), sort_keys=True).encode()).hexdigest()

    @property
    def weights_hash(self) -> str:
        if self.path is None:
            return ""
        h = hashlib.sha256()
        for f in (WEIGHTS_FILE, CONFIG_FILE):
            h.update((self.path / f).read_bytes())
        return h.hexdigest()

    @property
    def model_id(self) -> str:
        """Name and the first 12 hex digits of the weights' hash: what answers name as their producer."""
        return f"{self.name}@{self.weights_hash[:12]}" if self.path else self.name

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name, "model_id": self.model_id, "config_hash": self.config_hash,
            "prior_layers": list(self.layers), "window": {"range_x": self.cfg.range_x, "range_y": self.cfg.range_y},
            "parameters": self.parameters, "points": self.cfg.num_points, "max_prior_vectors": self.cfg.max_prior_vectors,
            "hd_mode": self.hd_mode, "model_card": _card_summary(self.path) if self.path else "",
        }  # fmt: skip

    # -------------------------------------------------------------------------------------------- inference
    def prior_batch(self, priors: Sequence[FramePriors | None]) -> PriorBatch | None:
        """The one packer's batch for the model's prior layers (None for a model without priors)."""
        if not self.cfg.uses_priors:
            return None
        frames = [p if p is not None else FramePriors.empty() for p in priors]
        if self.cfg.join_hd_prior:
            frames = [p.joined_map_lines() for p in frames]
        return pack_priors(frames, self.cfg.uve, self.cfg.max_prior_vectors)

    def _sweep(self, sweep: NDArray[np.float32] | Tensor) -> Tensor:
        """(N, 4) or (N, 5) as given: the pillar encoder reads the lag column where the model has that feature
        (a missing lag reads as 0, as for a single sweep)."""
        t = torch.as_tensor(sweep)
        widths = (len(SWEEP_COLUMNS), len(SWEEP_COLUMNS) + len(SWEEP_OPTIONAL))
        if t.ndim != 2 or t.shape[1] not in widths:
            cols = ", ".join(SWEEP_COLUMNS + SWEEP_OPTIONAL)
            raise ValueError(f"a sweep is (N, 4 or 5): {cols}; got {tuple(t.shape)}")
        return t

    @torch.no_grad()
    def run(self, sweeps: Sequence[Tensor], priors: PriorBatch | None) -> list[Prediction]:
        tensors = [self._sweep(s) for s in sweeps]
        if self.decode == "segmentation":
            out = segmentation_detections(self.model, tensors)
        else:
            out = postprocess(self.model(tensors, priors), self.cfg)
        return [
            Prediction(d.labels.numpy().astype(np.int64), d.scores.numpy().astype(np.float32),
                       d.points.numpy().astype(np.float32))
            for d in out
        ]  # fmt: skip

    def predict(self, frames: Sequence[FrameInput]) -> list[Prediction]:
        """One forward pass over the frames (a batch): their vectors, in the ego frame."""
        if not frames:
            return []
        return self.run([torch.as_tensor(f.sweep) for f in frames], self.prior_batch([f.priors for f in frames]))

    def predict_batch(self, sweeps: Sequence[Tensor], priors: PaddedPriors) -> list[Prediction]:
        """A collated PriorBench batch's sweeps and ``PaddedPriors`` (the training loader's path)."""
        pb = to_prior_batch(priors, self.cfg.uve, self.cfg.max_prior_vectors) if self.cfg.uses_priors else None
        return self.run(sweeps, pb)

    @torch.no_grad()
    def encode(self, priors: FramePriors, per_point: bool = False) -> tuple[Tensor, Tensor | None]:
        """The UVE embedding of each prior vector ([VEC] token, (V, D)) and optionally per point (V, P, D),
        in the one packer's order; up to the UVE's own ``max_vectors`` slots (not the mapper's query cap)."""
        enc = self.model.prior_encoder
        if not isinstance(enc, UVE):
            raise ValueError(f"model {self.name} has no UVE encoder (prior_encoder={self.cfg.prior_encoder!r})")
        pb = pack_priors([priors], self.cfg.uve, self.cfg.uve.max_vectors)
        out = enc(pb)
        n = int(pb.vec_mask[0].sum())
        vec = out.instance[0, :n]  # (V, D)
        return vec, (out.points[0, :n] if per_point else None)
