"""Counts, total lengths and extent of a world (``priordrive world stats``)."""

from __future__ import annotations

from typing import Any

from model.conventions import CENTERLINE, LAYER_HD
from model.worlds.world import MapWorld

# Stats keys are class names; an HD (lane) centerline is reported apart from the SD (road) centerline.
LANE_CENTERLINE = "lane_centerline"
ORDER = ("ped_crossing", "divider", "boundary", LANE_CENTERLINE, CENTERLINE)


def stat_key(layer: str, cls: str) -> str:
    return LANE_CENTERLINE if (layer == LAYER_HD and cls == CENTERLINE) else cls


def world_stats(world: MapWorld) -> dict[str, Any]:
    """``{"counts": {class: n}, "length_m": {class: m}, "bbox_m": [...], "bbox_deg": [...], "notes": [...]}``,
    plus ``"skipped": {reason: n}`` when the loader left something of the source out, and ``"agents"``:
    {object type: tracks} where the world has agent tracks (AV2 forecasting).

    Lengths are polyline lengths in the world frame (a ped crossing counts its perimeter). ``bbox_m`` is
    [min x, min y, max x, max y] in the world's ENU frame (metres from its origin), ``bbox_deg``
    [min lon, min lat, max lon, max lat].
    """
    counts: dict[str, int] = {}
    length: dict[str, float] = {}
    for e in world.elements:
        k = stat_key(e.layer, e.cls)
        counts[k] = counts.get(k, 0) + 1
        length[k] = length.get(k, 0.0) + e.length_m
    keys = [k for k in ORDER if k in counts]
    out: dict[str, Any] = {
        "counts": {k: counts[k] for k in keys},
        "length_m": {k: round(length[k], 1) for k in keys},
        "bbox_m": [round(v, 2) for v in world.bbox_m()],
        "bbox_deg": [round(v, 7) for v in world.bbox_deg()],
        "notes": list(world.meta.notes),
    }
    if world.meta.skipped:
        out["skipped"] = dict(world.meta.skipped)
    if world.agents is not None:
        a = world.agents
        tracks = {(t, k) for t, k in zip(a.track_id.tolist(), a.object_type.tolist(), strict=True)}
        kinds = sorted({k for _, k in tracks})
        out["agents"] = {k: sum(1 for _, kk in tracks if kk == k) for k in kinds}
    return out
