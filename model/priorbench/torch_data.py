"""The PriorBench training loader: a torch Dataset over one split and a collate that pads with masks.

An :class:`Item` holds the sweep (N, C: x, y, z, intensity, lag in a format-2 build), the GT targets (points,
labels and MapTR's permutation-equivalent target orders), the GT lines the evaluator scores (so validation
need not read frames again) and the frame's priors (``model.priors.vectors.FramePriors``); :func:`collate` pads
every variable-size field of a batch to its largest size with a boolean mask (True = real) and pads the priors
with the one packer's ``model.priors.packing.pad``. Padding values: 0 for coordinates, -1 for ids, ``PAD_VALUE``
(MapTR's -10000) for unused target orders.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor
from torch.utils.data import Dataset

from model.conventions import LABEL_IDS as _LABEL_IDS
from model.conventions import LAYERS, NUM_POINTS, PED_CROSSING, Window
from model.priorbench.config import HDEX_PAPER
from model.priorbench.loader import HD_MODES, BenchDataError, BenchReader, frame_priors
from model.priors.packing import PaddedPriors, pad, pad_stack
from model.priors.vectors import FramePriors
from model.worlds.gt import PAD_VALUE, num_orders, target_orders


@dataclass
class Item:
    """One frame of a split, as the mapper trains on it."""

    token: str
    frame_id: int
    trip_id: str
    t_ns: int
    pose: Tensor  # (3,) float64 lat, lon, yaw
    sweep: Tensor  # (N, C) ego frame: x, y, z, intensity (and any further columns of the build)
    gt_points: Tensor  # (G, P, 2) float32 metres
    gt_labels: Tensor  # (G,) long, LABEL_IDS
    gt_orders: Tensor  # (G, O, P, 2) float32 metres, MapTR's equivalent orders
    gt_order_mask: Tensor  # (G, O) bool
    gt_lines: list[NDArray[np.float32]]  # (n_i, 2) each: the clipped lines before resampling (the evaluator's GT)
    priors: FramePriors


@dataclass
class Batch:
    """Items padded to the largest of the batch (B frames)."""

    token: list[str]
    trip_id: list[str]
    frame_id: Tensor  # (B,) long
    t_ns: Tensor  # (B,) long
    pose: Tensor  # (B, 3) float64
    sweep: Tensor  # (B, N, C)
    sweep_mask: Tensor  # (B, N) bool
    gt_points: Tensor  # (B, G, P, 2)
    gt_labels: Tensor  # (B, G) long, -1 = padding
    gt_orders: Tensor  # (B, G, O, P, 2), PAD_VALUE = unused
    gt_order_mask: Tensor  # (B, G, O) bool
    gt_mask: Tensor  # (B, G) bool
    gt_lines: list[list[NDArray[np.float32]]]  # per frame, per element (n_i, 2)
    priors: PaddedPriors  # (B, M, ...)

    def __len__(self) -> int:
        return len(self.token)


class PriorBenchDataset(Dataset[Item]):
    """Frames of one split of a built dataset. ``layers`` picks the prior layers (packed in ``PRIOR_ORDER``),
    ``hd_mode`` the HD-EX mode (``paper`` / ``outdated``), ``max_local_maps`` caps the retrieved local maps;
    ``local_predictions`` (files of ``loader.save_predictions``) replace the stored stand-in maps as the local
    priors; ``search_radius_m`` retrieves them again with another radius; ``other_trips_only`` keeps only maps
    of other trips; ``join_hd_lines`` joins the HD layer's lines that meet end to end (the mapper's
    ``join_hd_prior``)."""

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
        join_hd_lines: bool = False,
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
        self.other_trips_only, self.join_hd_lines = other_trips_only, join_hd_lines

    def __len__(self) -> int:
        return len(self.ids)

    def __getitem__(self, i: int) -> Item:
        f = self.reader.frame(int(self.ids[i]))
        pri = frame_priors(self.reader, f, self.layers, self.hd_mode, self.max_local_maps, self.window,
                           self.other_trips_only)  # fmt: skip
        if self.join_hd_lines:
            pri = pri.joined_map_lines()
        closed = f.gt_labels == _LABEL_IDS[PED_CROSSING]
        orders, order_mask = target_orders(f.gt_points.astype(np.float64), closed)
        return Item(
            token=f.token,
            frame_id=f.frame_id,
            trip_id=f.trip_id,
            t_ns=f.t_ns,
            pose=torch.tensor([f.pose.lat, f.pose.lon, f.pose.yaw], dtype=torch.float64),
            sweep=torch.from_numpy(f.sweep),
            gt_points=torch.from_numpy(np.ascontiguousarray(f.gt_points, dtype=np.float32)),
            gt_labels=torch.from_numpy(f.gt_labels),
            gt_orders=torch.from_numpy(orders.astype(np.float32)),
            gt_order_mask=torch.from_numpy(order_mask),
            gt_lines=f.gt_lines,
            priors=pri,
        )


def collate(batch: list[Item]) -> Batch:
    """Pad a list of items to a :class:`Batch`."""
    if not batch:
        raise ValueError("collate: empty batch")
    sweep, sweep_mask = pad_stack([it.sweep for it in batch], 0)
    gt_points, gt_mask = pad_stack([it.gt_points for it in batch], 0)
    gt_orders, _ = pad_stack([it.gt_orders for it in batch], PAD_VALUE)
    if gt_orders.shape[1] == 0:  # keep the order axis even for a batch without GT
        gt_orders = gt_orders.reshape(len(batch), 0, num_orders(NUM_POINTS), NUM_POINTS, 2)
    return Batch(
        token=[it.token for it in batch],
        trip_id=[it.trip_id for it in batch],
        frame_id=torch.tensor([it.frame_id for it in batch], dtype=torch.int64),
        t_ns=torch.tensor([it.t_ns for it in batch], dtype=torch.int64),
        pose=torch.stack([it.pose for it in batch]),
        sweep=sweep,
        sweep_mask=sweep_mask,
        gt_points=gt_points,
        gt_labels=pad_stack([it.gt_labels for it in batch], -1)[0],
        gt_orders=gt_orders,
        gt_order_mask=pad_stack([it.gt_order_mask for it in batch], False)[0],
        gt_mask=gt_mask,
        gt_lines=[it.gt_lines for it in batch],
        priors=pad([it.priors for it in batch]),
    )
