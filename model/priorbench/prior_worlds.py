"""A built world's prior layers: its SD prior and HD-EX maps (rebuilt whole from a manifest for a map store),
and each layer as the store holds it (``MapLayer``), which a frame's SD / HD-EX priors are cut from
(docs/priorbench.md, "Priors cut as the store cuts them")."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from model.conventions import CLASS_IDS, LAYER_HD, PED_CROSSING, Window
from model.data_paths import data_dir
from model.geometry.frames import GeoPose
from model.priorbench.common import Vectors
from model.priorbench.config import HDEX_OUTDATED, BenchBuildError
from model.priorbench.hdex import HdExConfig, hdex_world, prior_map
from model.priorbench.sd import SdConfig, SdPrior, sd_prior
from model.priors.window import MapLayer
from model.worlds.loader import load_world
from model.worlds.world import MapWorld


def resolve_source(path: str) -> Path:
    p = Path(path)
    return p if p.is_absolute() else data_dir() / p


def world_priors(world: MapWorld, sd: SdConfig, hdex: dict[str, HdExConfig]) -> tuple[SdPrior, dict[str, MapWorld]]:
    """A world's SD prior and its HD-EX map per mode: what every frame of the world clips its priors from."""
    return sd_prior(world, sd), {mode: hdex_world(world, c) for mode, c in hdex.items()}


@dataclass(frozen=True)
class PriorWorlds:
    """A built world's SD prior and HD-EX map, rebuilt whole (the frames hold only their clipped windows)."""

    name: str
    sd: MapWorld
    hd: MapWorld
    hd_mode: str


def rebuild_prior_worlds(manifest: dict[str, Any], split: str, hd_mode: str = HDEX_OUTDATED) -> list[PriorWorlds]:
    """The SD and HD-EX ``hd_mode`` maps of every world with frames in ``split``, rebuilt from the build's manifest
    (its sources, names and prior configs; every draw is keyed by seed and names, so they are the build's own):
    what a map store holds to serve a split's priors itself (``priordrive fleet run``)."""
    config = manifest["config"]
    sd_cfg = SdConfig(**config["sd"])
    hd_fields: dict[str, Any] = {
        k: tuple(v) if isinstance(v, list) else v for k, v in config[f"hdex_{hd_mode}"].items()
    }
    hd_cfg = HdExConfig(**hd_fields)  # JSON lists back to the config's tuples
    out = []
    for w in manifest["worlds"]:
        if not w["frames"].get(split):
            continue
        path = resolve_source(w["path"])
        if not path.exists():
            raise BenchBuildError(f"map source not found: {path} (set PRIORDRIVE_DATA_DIR)")
        world = replace_name(load_world(path, synthesize_hd=w["kind"] == "osm"), w["name"])
        prior, hd = world_priors(world, sd_cfg, {hd_mode: hd_cfg})
        out.append(PriorWorlds(w["name"], prior.world, hd[hd_mode], hd_mode))
    return out


def prior_layer(world: MapWorld, layer: str) -> MapLayer:
    """A prior world's ``layer`` as a store holds it after importing the world (``service.maps.importers.
    world_imports``, in record order): the SD prior's SD layer, or an HD-EX map as ``hdex.prior_map`` makes it
    (what ``priordrive fleet`` imports)."""
    recs = [r for r in (prior_map(world) if layer == LAYER_HD else world).to_records() if r.layer == layer]
    return MapLayer.of([r.lonlat for r in recs], [r.cls for r in recs])


def frame_prior(layer: MapLayer, pose: GeoPose, window: Window) -> Vectors:
    """A frame's prior from one layer (SD centerlines or HD-EX elements), as the store serves that layer."""
    parts, owner = layer.cut(pose, window)
    labels = np.array([CLASS_IDS[layer.classes[i]] for i in owner], dtype=np.int64)
    return Vectors(parts, labels, np.ones(len(labels)), labels == CLASS_IDS[PED_CROSSING])


def replace_name(world: MapWorld, name: str) -> MapWorld:
    if world.meta.name == name:
        return world
    world.meta = replace(world.meta, name=name)
    return world
