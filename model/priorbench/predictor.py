"""The predictor interface of the online local priors: a callable frame -> predicted elements with scores.

Online local priors are maps predicted on earlier drives through the same place. Anything that maps a
:class:`FrameInput` to :class:`~model.priorbench.common.Vectors` in the frame's ego frame is a
:class:`Predictor`: the PriorDrive mapper once it is trained (from ``sweep``), and until then
:class:`model.priorbench.standin.StandInPredictor` (from ``gt``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from model.geometry.frames import GeoPose
from model.priorbench.common import F64, Vectors
from model.worlds.gt import FrameGT


@dataclass(frozen=True)
class FrameInput:
    """One frame as a predictor sees it.

    ``key`` names the frame stably (e.g. ``f"{trip_id}/{index}"``) and seeds stochastic predictors, so a
    frame's prediction does not depend on the order frames are processed in. ``occluders`` are boxes in the
    ego frame as (x, y, yaw, length, width) rows (metres, radians); ``sweep`` is the (N, 5) LiDAR cloud
    (x, y, z, intensity, time lag).
    """

    key: str
    pose: GeoPose
    gt: FrameGT | None = None
    occluders: F64 | None = None
    sweep: NDArray[np.float32] | None = None


@runtime_checkable
class Predictor(Protocol):
    """Predicts the map elements of a frame (ego frame, ``Vectors.scores`` in [0, 1])."""

    def __call__(self, frame: FrameInput) -> Vectors: ...
