"""The plain, store-facing form of one map element (the service writes these through its store)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from model.conventions import ALL_CLASSES, LAYER_HD, LAYER_SD, RING_CLASSES


@dataclass
class MapElementRecord:
    """One element: ``lonlat`` (N, 2) WGS84 degrees in (lon, lat) order; rings closed for ped crossings.

    ``layer`` is ``"hd"`` or ``"sd"``; ``cls`` one of ``model.conventions.ALL_CLASSES`` (an ``hd``
    ``centerline`` is a lane centerline, an ``sd`` one a road centerline). ``attributes`` is JSON-able.
    """

    layer: str
    cls: str
    lonlat: NDArray[np.float64]
    attributes: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.layer not in (LAYER_HD, LAYER_SD):
            raise ValueError(f"layer must be 'hd' or 'sd', got {self.layer!r}")
        if self.cls not in ALL_CLASSES:
            raise ValueError(f"unknown class {self.cls!r}")
        self.lonlat = np.asarray(self.lonlat, dtype=np.float64)
        if self.lonlat.ndim != 2 or self.lonlat.shape[1] != 2 or len(self.lonlat) < 2:
            raise ValueError("lonlat must be an (N>=2, 2) array")
        if self.cls in RING_CLASSES and not np.array_equal(self.lonlat[0], self.lonlat[-1]):
            raise ValueError(f"{self.cls} rings must be closed (last point equal to the first)")
