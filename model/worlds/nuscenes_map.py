"""nuScenes map expansion (optional): needs ``nuscenes-devkit`` and the map expansion data.

The data folder is ``PRIORDRIVE_NUSCENES_DIR`` (default ``<data dir>/nuscenes``, holding ``maps/expansion``).
When the package or the data is missing, :func:`load_nuscenes` raises :class:`SourceUnavailable` with a
message that says which; tests skip on it.

Elements as MapTR builds nuScenes ground truth: dividers = road and lane dividers; ped crossings = crossing
polygons; boundaries = contours of the union of road segments and lanes; lane centerlines from the devkit's
discretized lanes and lane connectors, with outgoing lanes as successors.
The map frame is taken as the ENU plane at the location's reference coordinate (the south-west corner
published with the devkit's export_poses script); that georeference is approximate (metres), as the
devkit's own conversion is.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import shapely

from model.conventions import BOUNDARY, CENTERLINE, DIVIDER, LAYER_HD, PED_CROSSING
from model.data_paths import data_dir
from model.worlds.errors import SourceUnavailable
from model.worlds.geom import orient_ring, union_contours
from model.worlds.world import MapWorld, WorldMeta

NUSCENES_DIR_ENV = "PRIORDRIVE_NUSCENES_DIR"
LICENCE = "CC BY-NC-SA 4.0, nuScenes (Motional); non-commercial use only"
REFERENCE_COORDINATES: dict[str, tuple[float, float]] = {
    "boston-seaport": (42.336849169438615, -71.05785369873047),
    "singapore-onenorth": (1.2882100868743724, 103.78475189208984),
    "singapore-hollandvillage": (1.2993652317780957, 103.78217697143555),
    "singapore-queenstown": (1.2782562240223188, 103.76741409301758),
}


def nuscenes_dir() -> Path:
    env = os.environ.get(NUSCENES_DIR_ENV, "").strip()
    return Path(env).expanduser() if env else data_dir() / "nuscenes"


def _map_api(dataroot: Path, location: str) -> Any:
    try:
        from nuscenes.map_expansion.map_api import NuScenesMap
    except ImportError as exc:
        raise SourceUnavailable("nuScenes maps need nuscenes-devkit: pip install nuscenes-devkit") from exc
    if location not in REFERENCE_COORDINATES:
        raise SourceUnavailable(f"unknown nuScenes location {location!r}")
    if not (dataroot / "maps" / "expansion" / f"{location}.json").exists():
        raise SourceUnavailable(
            f"no nuScenes map expansion at {dataroot}/maps/expansion/{location}.json "
            f"(set {NUSCENES_DIR_ENV} to the nuScenes data root)"
        )
    return NuScenesMap(dataroot=str(dataroot), map_name=location)


def load_nuscenes(location: str = "boston-seaport", dataroot: str | Path | None = None) -> MapWorld:
    root = Path(dataroot) if dataroot is not None else nuscenes_dir()
    nmap = _map_api(root, location)
    items: list[tuple[str, str, np.ndarray, dict[str, Any]]] = []
    for layer in ("road_divider", "lane_divider"):
        for rec in getattr(nmap, layer):
            line = nmap.extract_line(rec["line_token"])
            if not line.is_empty:
                items.append((LAYER_HD, DIVIDER, np.asarray(line.coords), {"token": rec["token"], "layer": layer}))
    for rec in nmap.ped_crossing:
        poly = nmap.extract_polygon(rec["polygon_token"])
        if poly.is_valid and not poly.is_empty:
            ring = orient_ring(np.asarray(poly.exterior.coords))
            items.append((LAYER_HD, PED_CROSSING, ring, {"token": rec["token"]}))
    drivable = [nmap.extract_polygon(r["polygon_token"]) for r in list(nmap.road_segment) + list(nmap.lane)]
    for ring in union_contours([p for p in drivable if not p.is_empty]):
        items.append((LAYER_HD, BOUNDARY, ring, {}))
    lane_tokens = [r["token"] for r in list(nmap.lane) + list(nmap.lane_connector)]
    for token, poses in nmap.discretize_lanes(lane_tokens, 0.5).items():
        pts = np.asarray(poses, dtype=np.float64)[:, :2]
        if len(pts) >= 2 and shapely.LineString(pts).length > 0:
            succ = list(nmap.get_outgoing_lane_ids(token))
            items.append((LAYER_HD, CENTERLINE, pts, {"token": token, "successors": succ}))
    version = str(getattr(nmap, "version", "unknown"))
    meta = WorldMeta(name=location, source="nuscenes", licence=LICENCE, version=version)
    return MapWorld.from_xy(meta, REFERENCE_COORDINATES[location], items)
