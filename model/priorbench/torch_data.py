"""The PriorBench training loader: a torch Dataset over one split and a collate that pads with masks.

An item (a dict) holds the sweep (N, 5: x, y, z, intensity, lag), the GT targets (points, labels and MapTR's permutation-equivalent
target orders) and the packed priors of ``model.priorbench.loader.pack_priors``; :func:`collate` pads every
variable-size field of a batch to its largest size and adds a boolean mask (True = real). Padding values:
0 for coordinates, -1 for ids, ``PAD_VALUE`` (MapTR's -10000) for unused target orders.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset

from model.conventions import LABEL_IDS as _LABEL_IDS
from model.conventions import LAYERS, NUM_POINTS, PED_CROSSING, Window
from model.priorbench.config import HDEX_PAPER
from model.priorbench.loader import HD_MODES, BenchDataError, BenchReader, pack_priors
from model.worlds.gt import PAD_VALUE, num_orders, target_orders

Item = dict[str, Any]


class PriorBenchDataset(Dataset[Item]):
    """Frames of one split of a built dataset. ``layers`` picks the prior layers (in that order), ``hd_mode``
    the HD-EX mode (``paper`` / ``outdated``), ``max_local_maps`` caps the retrieved local maps; ``local_predictions`` (files of
    ``loader.save_predictions``) replace the stored stand-in maps as the local priors; ``search_radius_m``
    retrieves them again with another radius; ``other_trips_only`` keeps only maps of other trips."""

    def __init__(
        self,
        root: Path | str,
        split: str,
        layers: Sequence[str] = LAYERS,
        hd_mode: str = HDEX_PAPER,
        max_local_maps: int | None = None,
        window: Window | None = None,
        local_predictions: Sequence[Path | str] = (),
        search_radius_m: float | None = None,
        other_trips_only: bool = False,
    ) -> None:
        if hd_mode not in HD_MODES:
            raise BenchDataError(f"hd_mode must be one of {HD_MODES}, not {hd_mode!r}")
        bad = [layer for layer in layers if layer not in LAYERS]
        if bad:
            raise BenchDataError(f"unknown prior layers {bad} (expected some of {LAYERS})")
        self.reader = BenchReader(root, local_predictions, search_radius_m)
        self.split = split
        self.ids = self.reader.frame_ids(split)
        self.layers, self.hd_mode, self.max_local_maps = tuple(layers), hd_mode, max_local_maps
        self.window = window or self.reader.window  # the build's window unless another is asked for
        self.other_trips_only = other_trips_only

    def __len__(self) -> int:
        return len(self.ids)

    def __getitem__(self, i: int) -> Item:
        f = self.reader.frame(int(self.ids[i]))
        pri = pack_priors(self.reader, f, self.layers, self.hd_mode, self.max_local_maps, self.window,
                          self.other_trips_only)  # fmt: skip
        closed = f.gt_labels == _LABEL_IDS[PED_CROSSING]
        orders, order_mask = target_orders(f.gt_points.astype(np.float64), closed)
        return {
            "token": f.token,
            "frame_id": f.frame_id,
            "trip_id": f.trip_id,
            "t_ns": f.t_ns,
            "pose": torch.tensor([f.pose.lat, f.pose.lon, f.pose.yaw], dtype=torch.float64),
            "sweep": torch.from_numpy(f.sweep),
            "gt_points": torch.from_numpy(np.ascontiguousarray(f.gt_points, dtype=np.float32)),
            "gt_labels": torch.from_numpy(f.gt_labels),
            "gt_orders": torch.from_numpy(orders.astype(np.float32)),
            "gt_order_mask": torch.from_numpy(order_mask),
            "prior_points": torch.from_numpy(pri.points),
            "prior_cls": torch.from_numpy(pri.cls),
            "prior_layer": torch.from_numpy(pri.layer),
            "prior_local_index": torch.from_numpy(pri.local_index),
            "prior_score": torch.from_numpy(pri.score),
            "prior_age_days": torch.from_numpy(pri.age_days),
            "prior_age_valid": torch.from_numpy(pri.age_valid),
        }


def _pad(tensors: list[Tensor], value: float) -> tuple[Tensor, Tensor]:
    """Stack along a new batch axis, padding axis 0 of each to the longest; mask (B, L) True = real."""
    n = max((len(t) for t in tensors), default=0)
    shape = (len(tensors), n, *tensors[0].shape[1:])
    out = torch.full(shape, value, dtype=tensors[0].dtype)
    mask = torch.zeros((len(tensors), n), dtype=torch.bool)
    for b, t in enumerate(tensors):
        out[b, : len(t)] = t
        mask[b, : len(t)] = True
    return out, mask


_PADS = {
    "gt_labels": -1, "gt_orders": PAD_VALUE, "gt_order_mask": False, "prior_cls": -1, "prior_layer": -1,
    "prior_local_index": -1, "prior_age_valid": False,
}  # fmt: skip
_GROUPS = {"sweep": "sweep_mask", "gt_points": "gt_mask", "prior_points": "prior_mask"}


def collate(batch: list[Item]) -> Item:
    """Pad a list of items to a batch: tensors (B, L, ...) plus ``sweep_mask``, ``gt_mask``, ``prior_mask``."""
    if not batch:
        raise ValueError("collate: empty batch")
    out: Item = {k: [it[k] for it in batch] for k in ("token", "trip_id")}
    out["frame_id"] = torch.tensor([it["frame_id"] for it in batch], dtype=torch.int64)
    out["t_ns"] = torch.tensor([it["t_ns"] for it in batch], dtype=torch.int64)
    out["pose"] = torch.stack([it["pose"] for it in batch])
    for key in batch[0]:
        if key in out:
            continue
        padded, mask = _pad([it[key] for it in batch], _PADS.get(key, 0))
        out[key] = padded
        if key in _GROUPS:
            out[_GROUPS[key]] = mask
    if out["gt_orders"].shape[1] == 0:  # keep the order axis even for a batch without GT
        out["gt_orders"] = out["gt_orders"].reshape(len(batch), 0, num_orders(NUM_POINTS), NUM_POINTS, 2)
    return out
