"""Map worlds from real HD and SD maps, and MapTR-style ground truth in the ego frame (docs/worlds.md).

Loaders for the individual formats are imported lazily by :func:`load_world`.
"""

from model.worlds.errors import SourceUnavailable, WorldSourceError
from model.worlds.gt import FrameGT, frame_gt
from model.worlds.loader import load_world
from model.worlds.records import MapElementRecord
from model.worlds.world import MapElement, MapWorld, Trajectory, WorldMeta

__all__ = [
    "FrameGT",
    "MapElement",
    "MapElementRecord",
    "MapWorld",
    "SourceUnavailable",
    "Trajectory",
    "WorldMeta",
    "WorldSourceError",
    "frame_gt",
    "load_world",
]
