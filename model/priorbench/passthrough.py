"""Each prior layer copied as the prediction: what a mapper gains must be read beside what its priors score
on their own (docs/priorbench.md, "Passthrough").

Rows (``PASSTHROUGH_ROWS``):
- ``hd-paper`` / ``hd-outdated``: the frame's HD-EX prior in that mode, every element with score 1;
- ``hd-paper-joined`` / ``hd-outdated-joined``: the same with the lines that meet end to end joined, as a mapper
  with ``join_hd_prior`` receives its HD prior (``FramePriors.joined_map_lines``);
- ``local``: the nearest retrieved local map (rank 0), with its own scores; with ``other_trips_only`` the
  nearest map of another trip (a vehicle never has this trip's future maps);
- ``sd``: the SD road centerlines scored as dividers (SD has no HD classes; this row says how far a road
  axis is from the painted lines).
Constant scores make every element of a row tie; the evaluator ranks ties in a fixed order.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from model.conventions import DIVIDER, LABEL_IDS, LAYER_HD
from model.evaluation.evaluator import EvalResult, evaluate_checked
from model.evaluation.samples import Checked
from model.priorbench.config import HDEX_OUTDATED, HDEX_PAPER
from model.priorbench.loader import BenchDataError, BenchFrame, BenchReader
from model.priorbench.subsets import gt_checked
from model.priors.vectors import FramePriors

PASSTHROUGH_ROWS: tuple[str, ...] = ("hd-paper", "hd-outdated", "hd-paper-joined", "hd-outdated-joined", "local", "sd")
_HD_ROWS = {"hd-paper": HDEX_PAPER, "hd-outdated": HDEX_OUTDATED}
_JOINED = "-joined"


def _checked(token: str, points: np.ndarray, labels: np.ndarray, scores: np.ndarray) -> Checked:
    return Checked(token, np.asarray(labels, np.int64), [np.asarray(p, np.float64) for p in points],
                   np.asarray(scores, np.float64))  # fmt: skip


def passthrough_prediction(reader: BenchReader, frame: BenchFrame, row: str, other_trips_only: bool = False) -> Checked:
    """The prediction of one passthrough row for one frame."""
    if row.removesuffix(_JOINED) in _HD_ROWS:
        pts, lab = frame.hd[_HD_ROWS[row.removesuffix(_JOINED)]]
        if row.endswith(_JOINED):
            joined = FramePriors.layer_of(LAYER_HD, pts, lab).joined_map_lines()
            pts, lab = joined.points, joined.cls
        return _checked(frame.token, pts, lab, np.ones(len(lab)))
    if row == "sd":
        n = len(frame.sd_points)
        return _checked(frame.token, frame.sd_points, np.full(n, LABEL_IDS[DIVIDER]), np.ones(n))
    if row == "local":
        maps = reader.local_maps(frame, 1, other_trips_only=other_trips_only)
        if not maps:
            return _checked(frame.token, np.zeros((0, 2, 2)), np.zeros(0), np.zeros(0))
        m = maps[0]
        return _checked(frame.token, m.points, m.labels, m.scores)
    raise BenchDataError(f"--rows: unknown row {row!r} (expected some of {', '.join(PASSTHROUGH_ROWS)})")


def evaluate_passthrough(
    reader: BenchReader, split: str, rows: Sequence[str] = PASSTHROUGH_ROWS, other_trips_only: bool = True
) -> dict[str, EvalResult]:
    """Row name -> the evaluator's result of that prior copied as the prediction over every frame of ``split``."""
    bad = [r for r in rows if r not in PASSTHROUGH_ROWS]
    if bad:
        raise BenchDataError(f"--rows: unknown rows {bad} (expected some of {', '.join(PASSTHROUGH_ROWS)})")
    gt: list[Checked] = []
    pred: dict[str, list[Checked]] = {r: [] for r in rows}
    for fid in reader.frame_ids(split):
        f = reader.frame(int(fid))
        gt.append(gt_checked(f))
        for r in rows:
            pred[r].append(passthrough_prediction(reader, f, r, other_trips_only))
    return {r: evaluate_checked(gt, pred[r]) for r in rows}
