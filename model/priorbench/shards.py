"""PriorBench shard files: deterministic ``.npz`` archives and the compact sweep encoding (docs/priorbench.md).

A shard is a zip of ``.npy`` members, readable by ``numpy.load``. Shard-level arrays (one row per frame) are
named plainly (``frame_id``, ``pose``, ...); per-frame arrays are ``"{row:04d}.{field}"``, so ``numpy.load``
decompresses only the frame asked for. :func:`write_npz` fixes every zip header field (time stamp,
permissions, member order), so the same arrays give byte-identical files.

Sweeps are stored quantised: x, y, z as int16 in units of ``SWEEP_XYZ_SCALE_M`` (2.5 mm; +-81.9 m covers the
simulator's 80 m range; the quantisation error, at most 1.25 mm, is well below the 2 cm range noise) and
intensity as uint8 in units of 1/255, and (format version 2) each point's time lag behind the frame's own sweep as
uint8 in units of ``SWEEP_LAG_STEP_S`` (10 ms: the 0.1 s sweep spacing of 10 Hz exactly, up to 2.55 s).
"""

from __future__ import annotations

import io
import zipfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

SWEEP_XYZ_SCALE_M = 0.0025
SWEEP_INTENSITY_LEVELS = 255
SWEEP_LAG_STEP_S = 0.01
_UINT8_MAX = np.iinfo(np.uint8).max
COMPRESS_LEVEL = 6
# Sweep members: deflate level 1. The noisy low bits of the coordinates do not compress further at higher
# levels (a 5-sweep frame: 680 kB at level 1 and at level 6), but level 6 takes about twice as long.
SWEEP_COMPRESS_LEVEL = 1
SWEEP_MEMBER = ".sweep_"
_EPOCH = (1980, 1, 1, 0, 0, 0)  # zip's earliest date: a fixed time stamp for every member
_INT16_MAX = np.iinfo(np.int16).max


def encode_sweep(points: NDArray[np.float32]) -> tuple[NDArray[np.int16], NDArray[np.uint8]]:
    """(N, 4+) x, y, z, intensity -> (N, 3) int16 coordinates and (N,) uint8 intensity (clipped to range)."""
    p = np.asarray(points, dtype=np.float64)
    p = p.reshape(-1, p.shape[-1] if p.ndim == 2 else 4)
    xyz = np.clip(np.rint(p[:, :3] / SWEEP_XYZ_SCALE_M), -_INT16_MAX, _INT16_MAX).astype(np.int16)
    inten = np.clip(np.rint(p[:, 3] * SWEEP_INTENSITY_LEVELS), 0, SWEEP_INTENSITY_LEVELS).astype(np.uint8)
    return xyz, inten


def encode_lag(lag_s: NDArray[np.float32]) -> NDArray[np.uint8]:
    """(N,) time lags in seconds -> uint8 steps of SWEEP_LAG_STEP_S (clipped to 0..255 steps)."""
    return np.clip(np.rint(np.asarray(lag_s, dtype=np.float64) / SWEEP_LAG_STEP_S), 0, _UINT8_MAX).astype(np.uint8)


def decode_sweep(
    xyz: NDArray[np.int16], intensity: NDArray[np.uint8], lag: NDArray[np.uint8] | None = None
) -> NDArray[np.float32]:
    """The inverse of :func:`encode_sweep` (and :func:`encode_lag`): (N, 5) float32 x, y, z, intensity, lag
    (seconds); without ``lag`` (builds of format version 1, one sweep a frame) the lag is 0."""
    out = np.zeros((len(xyz), 5), dtype=np.float32)
    out[:, :3] = xyz.astype(np.float32) * np.float32(SWEEP_XYZ_SCALE_M)
    out[:, 3] = intensity.astype(np.float32) / np.float32(SWEEP_INTENSITY_LEVELS)
    if lag is not None:
        out[:, 4] = lag.astype(np.float32) * np.float32(SWEEP_LAG_STEP_S)
    return out


def frame_key(row: int, field: str) -> str:
    return f"{row:04d}.{field}"


def write_npz(path: Path | str, arrays: Mapping[str, np.ndarray]) -> None:
    """Write ``arrays`` (in the mapping's order) as a deflated npz with fixed zip metadata."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=COMPRESS_LEVEL) as zf:
        for name, arr in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arr), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            info.create_system = 3  # unix, whatever the building machine is
            level = SWEEP_COMPRESS_LEVEL if SWEEP_MEMBER in name else COMPRESS_LEVEL
            zf.writestr(info, buf.getvalue(), compresslevel=level)
