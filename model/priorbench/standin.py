"""StandInPredictor: a STAND-IN for the online mapper that degrades a frame's ground truth like a weak mapper.

It is not a model and learns nothing; it only makes online local priors with plausible errors until the
PriorDrive mapper can predict them (it implements :class:`model.priorbench.predictor.Predictor`). Per GT
element, seeded by (``seed``, frame key):

- missed with a probability that grows linearly with the distance of its nearest point from the ego
  (``miss_near`` at 0 m to ``miss_far`` at ``far_range_m`` and beyond), and more behind occluders: with the
  hidden fraction h of its points (the sight line from the sensor crosses a box), the probability becomes
  ``1 - (1 - p_range) (1 - occluded_miss * h)``; an element wholly behind a box is missed ``occluded_miss``
  of the time even next to the ego;
- otherwise kept with a smooth error: a translation (``shift_std_m``) and a rotation about its centre
  (``rotation_std_deg``), plus per-point noise (``point_std_m``), all scaled by
  ``1 + jitter_range_gain * d / far_range_m``; rings stay closed;
- scored ``score_near`` at the ego falling to ``score_far`` at ``far_range_m``, plus N(0, ``score_std``);
- Poisson(``fp_rate``) false positives per frame: a copy of a GT element moved ``fp_offset_m`` (a double
  detection) with probability ``fp_copy_fraction``, else a random short line or crossing in the window,
  scored U(``fp_score``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely

from model.conventions import BOUNDARY, DEFAULT_WINDOW, DIVIDER, LABEL_IDS, NUM_POINTS, PED_CROSSING, Window
from model.geometry.resample import resample_polyline
from model.priorbench.common import F64, Vectors, rng_for
from model.priorbench.predictor import FrameInput


@dataclass(frozen=True)
class StandInConfig:
    """Every parameter of the stand-in predictor (defaults: a weak mapper, mAP well below the GT's 1.0)."""

    seed: int = 0
    miss_near: float = 0.05  # miss probability of an element touching the ego
    miss_far: float = 0.45  # ... of an element whose nearest point is at far_range_m or beyond
    far_range_m: float = 30.0
    occluded_miss: float = 0.9  # extra miss probability of an element wholly hidden behind boxes
    shift_std_m: float = 0.3  # per-element translation, x and y each
    rotation_std_deg: float = 1.0  # per-element rotation about its centre
    point_std_m: float = 0.08  # per-point noise
    jitter_range_gain: float = 1.0  # noise grows by this factor at far_range_m
    score_near: float = 0.9
    score_far: float = 0.5
    score_std: float = 0.1
    fp_rate: float = 1.0  # mean false positives per frame
    fp_copy_fraction: float = 0.5  # share of false positives that are offset copies of GT elements
    fp_offset_m: tuple[float, float] = (2.0, 6.0)
    fp_length_m: tuple[float, float] = (5.0, 20.0)  # random false lines
    fp_score: tuple[float, float] = (0.05, 0.5)
    crossing_width_m: float = 3.0  # random false crossings: a band this wide ...
    crossing_length_m: tuple[float, float] = (6.0, 14.0)  # ... and this long


def box_polygons(boxes: F64) -> list[shapely.Polygon]:
    """Boxes (x, y, yaw, length, width) -> polygons."""
    out = []
    for x, y, yaw, length, width in np.asarray(boxes, dtype=np.float64).reshape(-1, 5):
        c, s = math.cos(yaw), math.sin(yaw)
        hl, hw = length / 2.0, width / 2.0
        corners = [(x + c * a - s * b, y + s * a + c * b) for a, b in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))]
        out.append(shapely.Polygon(corners))
    return out


def hidden_fraction(points: F64, boxes: F64 | None) -> F64:
    """(K,) share of each element's points (K, P, 2) whose sight line from the sensor at the origin meets a box
    (a top view: the ground behind a vehicle is in its shadow)."""
    k, p = points.shape[0], points.shape[1]
    if boxes is None or len(np.asarray(boxes).reshape(-1, 5)) == 0 or k == 0:
        return np.zeros(k)
    blockers = shapely.union_all(box_polygons(boxes))
    flat = points.reshape(-1, 2)
    rays = shapely.linestrings(np.stack([np.zeros_like(flat), flat], axis=1))
    shapely.prepare(blockers)
    hit = shapely.intersects(blockers, rays)
    return hit.reshape(k, p).mean(axis=1)


def _random_element(rng: np.random.Generator, cfg: StandInConfig, window: Window, num_points: int) -> tuple[int, F64]:
    cls = [PED_CROSSING, DIVIDER, BOUNDARY][int(rng.integers(3))]
    c = rng.uniform([-window.range_x, -window.range_y], [window.range_x, window.range_y])
    a = rng.uniform(0.0, 2.0 * math.pi)
    u, v = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
    if cls == PED_CROSSING:
        w, length = cfg.crossing_width_m / 2.0, rng.uniform(*cfg.crossing_length_m) / 2.0
        ring = np.array([c + u * w + v * length, c - u * w + v * length, c - u * w - v * length,
                         c + u * w - v * length])  # fmt: skip
        pts = resample_polyline(np.concatenate([ring, ring[:1]]), num_points)
    else:
        half = rng.uniform(*cfg.fp_length_m) / 2.0
        bend = rng.normal(0.0, 0.02)  # slight curvature
        t = np.linspace(-half, half, num_points)
        pts = c + t[:, None] * u + (bend * t**2)[:, None] * v
    return LABEL_IDS[cls], pts


class StandInPredictor:
    """STAND-IN online mapper: degrades ``frame.gt`` (see the module docstring); deterministic per frame key."""

    def __init__(self, config: StandInConfig | None = None, window: Window = DEFAULT_WINDOW) -> None:
        self.config = config or StandInConfig()
        self.window = window

    def __call__(self, frame: FrameInput) -> Vectors:
        if frame.gt is None:
            raise ValueError("StandInPredictor degrades ground truth: FrameInput.gt is required")
        cfg = self.config
        rng = rng_for(cfg.seed, "standin", frame.key)
        gt = frame.gt
        pts = gt.points
        k, p = (pts.shape[0], pts.shape[1]) if len(gt) else (0, NUM_POINTS)
        near = np.linalg.norm(pts, axis=2).min(axis=1) if k else np.zeros(0)
        rel = np.clip(near / cfg.far_range_m, 0.0, 1.0)
        p_range = cfg.miss_near + (cfg.miss_far - cfg.miss_near) * rel
        h = hidden_fraction(pts, frame.occluders)
        p_miss = 1.0 - (1.0 - p_range) * (1.0 - cfg.occluded_miss * h)
        # Fixed draw shapes per element, so one element's fate does not shift the others' draws.
        u_miss = rng.random(k)
        shift = rng.normal(0.0, cfg.shift_std_m, (k, 2))
        rot = np.radians(rng.normal(0.0, cfg.rotation_std_deg, k))
        noise = rng.normal(0.0, cfg.point_std_m, (k, p, 2))
        score_noise = rng.normal(0.0, cfg.score_std, k)
        keep = u_miss >= p_miss
        gain = 1.0 + cfg.jitter_range_gain * rel
        centre = pts.mean(axis=1, keepdims=True) if k else np.zeros((0, 1, 2))
        c, s = np.cos(rot * gain), np.sin(rot * gain)
        d = pts - centre
        turned = np.stack([c[:, None] * d[..., 0] - s[:, None] * d[..., 1],
                           s[:, None] * d[..., 0] + c[:, None] * d[..., 1]], axis=-1)  # fmt: skip
        out_pts = centre + turned + (shift[:, None, :] + noise) * gain[:, None, None]
        out_pts[gt.closed, -1] = out_pts[gt.closed, 0]  # rings stay closed
        score = np.clip(cfg.score_near + (cfg.score_far - cfg.score_near) * rel + score_noise, 0.01, 1.0)
        tp = Vectors(out_pts[keep], gt.labels[keep].copy(), score[keep], gt.closed[keep].copy())
        return Vectors.concat([tp, self._false_positives(rng, gt.points, gt.labels, p)], p)

    def _false_positives(self, rng: np.random.Generator, pts: F64, labels: np.ndarray, p: int) -> Vectors:
        cfg = self.config
        n = int(rng.poisson(cfg.fp_rate))
        out_pts, out_lab, closed = [], [], []
        for _ in range(n):
            if len(labels) and rng.random() < cfg.fp_copy_fraction:
                i = int(rng.integers(len(labels)))
                a = rng.uniform(0.0, 2.0 * math.pi)
                off = rng.uniform(*cfg.fp_offset_m) * np.array([math.cos(a), math.sin(a)])
                lab, q = int(labels[i]), pts[i] + off
            else:
                lab, q = _random_element(rng, cfg, self.window, p)
            out_pts.append(q)
            out_lab.append(lab)
            closed.append(lab == LABEL_IDS[PED_CROSSING])
        if not n:
            return Vectors.empty(p)
        scores = rng.uniform(*cfg.fp_score, n)
        return Vectors(np.asarray(out_pts), np.asarray(out_lab, np.int64), scores, np.asarray(closed))
