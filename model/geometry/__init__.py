"""Geometry helpers shared by the model and the service: frames, resampling, clipping."""

from model.geometry.clip import clip_elements, clip_polyline
from model.geometry.frames import (
    GeoPose,
    ego_to_ego,
    ego_to_wgs84,
    lines_to_ego,
    lines_to_wgs84,
    lonlat_bbox_of_window,
    wgs84_to_ego,
)
from model.geometry.resample import direction_vectors, polyline_length, resample_polyline

__all__ = [
    "GeoPose",
    "clip_elements",
    "clip_polyline",
    "direction_vectors",
    "ego_to_ego",
    "ego_to_wgs84",
    "lines_to_ego",
    "lines_to_wgs84",
    "lonlat_bbox_of_window",
    "polyline_length",
    "resample_polyline",
    "wgs84_to_ego",
]
