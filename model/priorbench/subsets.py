"""Evaluation subsets of a PriorBench split: heavy occlusion, rain, fog and far range (docs/priorbench.md).

Frame subsets come from what a frame stores, so any prediction file can be scored on them afterwards:
- ``occluded``: frames whose GT lies at least ``occluded_min_fraction`` (by length) in the sweep's own shadow.
  A GT point is in shadow when, in its azimuth bin, some return above ``obstacle_min_z`` (a vehicle, a wall;
  not curbs or paint) lies closer to the sensor and high enough to hide the ground there: a ray from the
  sensor at height H over a return of height z at range r hides the ground from r to r / (1 - z / H).
- ``rain`` / ``fog``: frames of trips with that weather.
- ``far``: every frame, with GT and predictions clipped to the bands ``far_x_m <= |x| <= range_x`` (the
  paper's "at range"); the clipped parts are scored as elements of their own, each prediction part keeping
  its score.
- ``world:NAME``: the frames of one map world (every world of the split gets one), after the fixed subsets.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from model.conventions import DEFAULT_WINDOW, LABEL_IDS, PED_CROSSING, Window
from model.evaluation.evaluator import EvalResult, evaluate_checked
from model.evaluation.samples import Checked
from model.geometry.clip import clip_elements
from model.geometry.resample import resample_polyline
from model.priorbench.lidar_config import LidarConfig
from model.priorbench.loader import BenchFrame, BenchReader

F64 = NDArray[np.float64]
SUBSETS: tuple[str, ...] = ("all", "occluded", "rain", "fog", "far")  # then one ``world:NAME`` per world
WORLD_PREFIX = "world:"
_RING = LABEL_IDS[PED_CROSSING]


@dataclass(frozen=True)
class SubsetConfig:
    occluded_min_fraction: float = 0.5  # at least half of the frame's GT length in shadow
    obstacle_min_z: float = 0.5  # metres above ground: above curbs (0.12 m) and paint
    azimuth_bin_deg: float = 1.0
    range_bin_m: float = 0.5
    sample_step_m: float = 1.0  # GT is tested at points this far apart along each element
    sensor_height_m: float = LidarConfig().sensor_height_m
    far_x_m: float = 20.0


def _samples_along(lines: Sequence[F64], step: float) -> F64:
    """Points every ``step`` metres along each line (both ends included), stacked (N, 2)."""
    out = []
    for ln in lines:
        length = float(np.linalg.norm(np.diff(ln, axis=0), axis=1).sum())
        out.append(resample_polyline(ln, max(2, int(np.ceil(length / step)) + 1)))
    return np.concatenate(out) if out else np.zeros((0, 2))


def shadow_fraction(sweep: NDArray[np.float32], gt_lines: Sequence[F64], cfg: SubsetConfig = SubsetConfig()) -> float:
    """Fraction of the GT points (every ``sample_step_m``) hidden behind the sweep's obstacle returns."""
    pts = _samples_along(gt_lines, cfg.sample_step_m)
    if not len(pts):
        return 0.0
    n_az = int(round(360.0 / cfg.azimuth_bin_deg))
    r_gt = np.hypot(pts[:, 0], pts[:, 1])
    max_r = float(r_gt.max()) + cfg.range_bin_m
    n_r = int(np.ceil(max_r / cfg.range_bin_m)) + 1
    s = np.asarray(sweep, dtype=np.float64)
    obs = s[(s[:, 2] >= cfg.obstacle_min_z)]
    rng_o = np.hypot(obs[:, 0], obs[:, 1])
    obs, rng_o = obs[rng_o < max_r], rng_o[rng_o < max_r]
    cover = np.zeros((n_az, n_r + 1), dtype=np.int32)
    if len(obs):
        az_o = _az_bin(obs[:, 0], obs[:, 1], n_az)
        rel = obs[:, 2] / cfg.sensor_height_m
        reach = np.where(rel < 1.0, rng_o / np.maximum(1.0 - rel, 1e-9), np.inf)
        lo = np.clip(np.ceil(rng_o / cfg.range_bin_m).astype(np.int64) + 1, 0, n_r)  # strictly behind the return
        hi = np.clip(np.floor(np.minimum(reach, max_r) / cfg.range_bin_m).astype(np.int64) + 1, 0, n_r)
        ok = hi > lo
        np.add.at(cover, (az_o[ok], lo[ok]), 1)  # interval starts and ends; a cumulative sum fills them in
        np.add.at(cover, (az_o[ok], hi[ok]), -1)
    shadow = np.cumsum(cover, axis=1) > 0  # (azimuth, range) cells hidden from the sensor
    hidden = shadow[_az_bin(pts[:, 0], pts[:, 1], n_az), np.floor(r_gt / cfg.range_bin_m).astype(np.int64)]
    return float(hidden.mean())


def _az_bin(x: F64, y: F64, n: int) -> NDArray[np.int64]:
    return (np.floor((np.arctan2(y, x) + np.pi) / (2 * np.pi) * n).astype(np.int64)) % n


def frame_subsets(
    reader: BenchReader, split: str, cfg: SubsetConfig = SubsetConfig()
) -> tuple[dict[str, list[int]], dict[int, Checked]]:
    """Frame ids of ``split`` in each frame subset (``far`` is every frame: it clips instead; ``world:NAME``
    per world, in order of first appearance), and every frame's GT (read in the same pass: a frame read
    decodes its sweep)."""
    ids = [int(i) for i in reader.frame_ids(split)]
    trips = reader.manifest["trips"]
    out: dict[str, list[int]] = {"all": ids, "occluded": [], "rain": [], "fog": [], "far": ids}
    gt: dict[int, Checked] = {}
    for fid in ids:
        f = reader.frame(fid)
        gt[fid] = gt_checked(f)
        trip = trips[reader.meta(fid)[2]]
        if trip["weather"] in ("rain", "fog"):
            out[trip["weather"]].append(fid)
        out.setdefault(WORLD_PREFIX + trip["world"], []).append(fid)
        if shadow_fraction(f.sweep, gt[fid].points, cfg) >= cfg.occluded_min_fraction:
            out["occluded"].append(fid)
    return out, gt


def _far_parts(points: Sequence[F64], rings: Sequence[bool], cfg: SubsetConfig, window: Window) -> list[list[F64]]:
    """Each element's parts inside the two bands far_x <= |x| <= range_x (clip_elements on shifted windows)."""
    half = (window.range_x - cfg.far_x_m) / 2.0
    band = replace(window, range_x=half)
    parts: list[list[F64]] = [[] for _ in points]
    for centre in (cfg.far_x_m + half, -(cfg.far_x_m + half)):
        shifted = [p - np.array([centre, 0.0]) for p in points]
        for i, ps in enumerate(clip_elements(shifted, rings, band)):
            parts[i].extend(p + np.array([centre, 0.0]) for p in ps if len(p) >= 2)
    return parts


def clip_far(sample: Checked, cfg: SubsetConfig = SubsetConfig(), window: Window = DEFAULT_WINDOW) -> Checked:
    """The sample with every element replaced by its parts at range (scores carried to every part)."""
    rings = [bool(lab == _RING) for lab in sample.labels]
    parts = _far_parts(sample.points, rings, cfg, window)
    labels = [lab for lab, ps in zip(sample.labels, parts, strict=True) for _ in ps]
    scores = [] if not len(sample.scores) else [s for s, ps in zip(sample.scores, parts, strict=True) for _ in ps]
    pts = [p for ps in parts for p in ps]
    return Checked(sample.token, np.asarray(labels, dtype=np.int64), pts, np.asarray(scores, dtype=np.float64))


def gt_checked(frame: BenchFrame) -> Checked:
    return Checked(frame.token, frame.gt_labels.astype(np.int64), [ln.astype(np.float64) for ln in frame.gt_lines],
                   np.zeros(0))  # fmt: skip


def evaluate_subsets(
    reader: BenchReader, split: str, pred: Sequence[Checked], cfg: SubsetConfig = SubsetConfig()
) -> dict[str, tuple[int, EvalResult | None]]:
    """Subset name -> (frames, result; None for an empty subset). ``pred`` must cover the split's frames."""
    subsets, gt = frame_subsets(reader, split, cfg)
    by_token = {p.token: p for p in pred}
    out: dict[str, tuple[int, EvalResult | None]] = {}
    for name, fids in subsets.items():
        g = [gt[f] for f in fids]
        p = [by_token[s.token] for s in g if s.token in by_token]
        if name == "far":
            g, p = [clip_far(s, cfg) for s in g], [clip_far(s, cfg) for s in p]
        out[name] = (len(fids), evaluate_checked(g, p) if fids else None)
    return out
