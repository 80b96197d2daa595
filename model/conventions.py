"""The one place for the project's conventions (see docs/conventions.md).

Every other module imports these names; nothing else hard-codes a class id, a window size or a point count.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

# HD map element classes, in label-id order (StreamMapNet's order and the order of the paper's tables;
# MapTR uses divider=0, ped_crossing=1 instead).
HD_CLASSES: Final[tuple[str, ...]] = ("ped_crossing", "divider", "boundary")
LABEL_IDS: Final[dict[str, int]] = {name: i for i, name in enumerate(HD_CLASSES)}
PED_CROSSING: Final = "ped_crossing"
DIVIDER: Final = "divider"
BOUNDARY: Final = "boundary"

# SD (OpenStreetMap) road centerlines.
CENTERLINE: Final = "centerline"
SD_CLASSES: Final[tuple[str, ...]] = (CENTERLINE,)

# Every class an element may carry, with a point-type id for encoders (HD label ids first).
ALL_CLASSES: Final[tuple[str, ...]] = HD_CLASSES + SD_CLASSES
CLASS_IDS: Final[dict[str, int]] = {name: i for i, name in enumerate(ALL_CLASSES)}

# Closed-ring classes: stored and served as rings whose last point equals the first.
RING_CLASSES: Final[frozenset[str]] = frozenset({PED_CROSSING})

# Layers of the prior store.
LAYER_SD: Final = "sd"
LAYER_HD: Final = "hd"
LAYER_LOCAL: Final = "local"
LAYERS: Final[tuple[str, ...]] = (LAYER_SD, LAYER_HD, LAYER_LOCAL)
LAYER_IDS: Final[dict[str, int]] = {name: i for i, name in enumerate(LAYERS)}  # layer ids of packed priors
# The crowd consensus layer (many vehicles' maps fused, with provenance): served by the store beside the three
# layers above, but no model is trained on it (it is not among the packed prior layers).
LAYER_CROWD: Final = "crowd"
SERVED_LAYERS: Final[tuple[str, ...]] = (*LAYERS, LAYER_CROWD)

# Points per element after arc-length resampling (MapTR's and PriorDrive's 20).
NUM_POINTS: Final = 20
# Evaluation resamples both prediction and GT to this many points (MapTRv2 protocol).
EVAL_NUM_POINTS: Final = 100

# Storage CRS.
STORAGE_EPSG: Final = 4326


@dataclass(frozen=True)
class Window:
    """Ego-frame window: x forward in [-range_x, range_x], y left in [-range_y, range_y], metres."""

    range_x: float = 30.0
    range_y: float = 15.0

    @property
    def half_diagonal(self) -> float:
        return float((self.range_x**2 + self.range_y**2) ** 0.5)

    def bounds(self) -> tuple[float, float, float, float]:
        return (-self.range_x, -self.range_y, self.range_x, self.range_y)


DEFAULT_WINDOW: Final = Window()
# The paper's large-window setting (its table f): x in [-60, 60], y in [-30, 30].
LARGE_WINDOW: Final = Window(60.0, 30.0)

# Uploaded points may lie this far outside the window (predictions overshoot a little); farther is an error.
WINDOW_SLACK_M: Final = 10.0

# Online local prior retrieval (the paper's best): search radius in metres and maximum number of maps.
LOCAL_SEARCH_RADIUS_M: Final = 5.0
LOCAL_MAX_MAPS: Final = 5
SECONDS_PER_DAY: Final = 86_400.0  # local-prior ages are in days (the UVE's age input)
# A LiDAR sweep's columns (ego frame metres; intensity in [0, 1]); the time lag (seconds behind the sweep's
# reference time, accumulated sweeps) is optional.
SWEEP_COLUMNS: Final[tuple[str, ...]] = ("x", "y", "z", "intensity")
SWEEP_OPTIONAL: Final[tuple[str, ...]] = ("time_lag",)

# OpenStreetMap highway classes that carry cars (the SD prior); the official code uses trunk ... residential
# and the *_link classes; we add the remaining public car roads.
DRIVABLE_HIGHWAYS: Final[frozenset[str]] = frozenset(
    {
        "motorway", "trunk", "primary", "secondary", "tertiary", "unclassified", "residential",
        "motorway_link", "trunk_link", "primary_link", "secondary_link", "tertiary_link",
        "living_street", "service", "road",
    }
)  # fmt: skip
