"""Types and helpers shared by the PriorBench prior and trip modules.

- :class:`Vectors`: the elements of one frame in its ego frame (points resampled to a fixed count, class ids
  from ``model.conventions.CLASS_IDS``, scores), the one form every prior and prediction takes;
- :func:`rng_for`: a numpy generator keyed by a seed and names, so every random draw is reproducible and does
  not depend on the order in which worlds, trips or frames are processed;
- :func:`car_lanes`: the lane centerlines cars drive on (trips and derived SD roads follow them).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from model.conventions import CENTERLINE, CLASS_IDS, LAYER_HD, NUM_POINTS
from model.evaluation.samples import Sample
from model.worlds.gt import FrameGT
from model.worlds.world import MapElement, MapWorld

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]


def _key(part: int | str) -> int:
    # crc32 of names: Python's hash() of a str changes between processes.
    return zlib.crc32(part.encode()) if isinstance(part, str) else int(part) & 0xFFFFFFFF


def rng_for(seed: int, *keys: int | str) -> np.random.Generator:
    """A generator for (seed, key, ...), e.g. ``rng_for(seed, "hdex", world.meta.name)``."""
    return np.random.default_rng([_key(seed), *(_key(k) for k in keys)])


@dataclass
class Vectors:
    """Elements of one frame in the ego frame (x forward, y left, metres).

    ``points`` (K, P, 2) resampled by arc length; ``labels`` (K,) ids of ``model.conventions.CLASS_IDS``
    (0 ped crossing, 1 divider, 2 boundary as the GT, 3 centerline); ``scores`` (K,) in [0, 1] (1 for maps);
    ``closed`` (K,) marks rings (ped crossings: first point = last point).
    """

    points: F64
    labels: I64
    scores: F64
    closed: NDArray[np.bool_]

    def __post_init__(self) -> None:
        k = len(self.labels)
        if self.points.shape[0] != k or len(self.scores) != k or len(self.closed) != k:
            raise ValueError("points, labels, scores and closed must have one row per element")

    def __len__(self) -> int:
        return len(self.labels)

    @classmethod
    def empty(cls, num_points: int = NUM_POINTS) -> Vectors:
        return cls(np.zeros((0, num_points, 2)), np.zeros(0, np.int64), np.zeros(0), np.zeros(0, bool))

    @classmethod
    def from_gt(cls, gt: FrameGT) -> Vectors:
        """A map's frame (ground truth or HD-EX through :func:`model.worlds.gt.frame_gt`), scores 1."""
        return cls(gt.points.copy(), gt.labels.copy(), np.ones(len(gt)), gt.closed.copy())

    def select(self, mask: NDArray[np.bool_] | NDArray[np.intp]) -> Vectors:
        return Vectors(self.points[mask], self.labels[mask], self.scores[mask], self.closed[mask])

    @staticmethod
    def concat(parts: list[Vectors], num_points: int = NUM_POINTS) -> Vectors:
        if not parts:
            return Vectors.empty(num_points)
        return Vectors(
            np.concatenate([p.points for p in parts]),
            np.concatenate([p.labels for p in parts]),
            np.concatenate([p.scores for p in parts]),
            np.concatenate([p.closed for p in parts]),
        )

    def to_sample(self, token: str) -> Sample:
        """The evaluator's prediction form (HD classes only; centerlines are not evaluated)."""
        keep = self.labels < CLASS_IDS[CENTERLINE]
        return Sample(token, self.labels[keep], list(self.points[keep]), self.scores[keep])


# Lane kinds a car drives on (AV2 ``lane_type``, Lanelet2 ``subtype``); synthesized lanes carry neither.
_CAR_LANE_TYPES = frozenset({"VEHICLE", "BUS"})
_CAR_LANELET_SUBTYPES = frozenset({"road", "highway", "bus_lane", "play_street", "emergency_lane"})


def car_lanes(world: MapWorld) -> list[MapElement]:
    """HD lane centerlines a car drives on (no bike lanes, crosswalk or walkway lanelets, rails)."""
    out = []
    for e in world.of(LAYER_HD, CENTERLINE):
        lane_type = e.attributes.get("lane_type")
        subtype = e.attributes.get("subtype")
        if lane_type is not None and lane_type not in _CAR_LANE_TYPES:
            continue
        if subtype is not None and subtype not in _CAR_LANELET_SUBTYPES:
            continue
        if len(e.xy) >= 2 and e.length_m > 0.0:
            out.append(e)
    return out
