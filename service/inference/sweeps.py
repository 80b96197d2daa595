"""LiDAR sweeps on the wire: checked once, whatever form they came in (JSON rows or an Arrow IPC stream).

A sweep is (N, 4) x, y, z, intensity or (N, 5) with the time lag, ego frame metres (``model.conventions``'
``SWEEP_COLUMNS``); float32 in binary form; at most ``limits.max_sweep_points`` points, every value finite.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
from numpy.typing import NDArray

from model.conventions import SWEEP_COLUMNS, SWEEP_OPTIONAL
from service.errors import InvalidInput
from service.inference.schemas import ARROW_STREAM, COLUMNS, REQUEST_METADATA
from service.settings import Limits

__all__ = ["ARROW_STREAM", "check_sweep", "sweep_from_arrow", "sweep_from_rows"]


def check_sweep(arr: NDArray[Any], limits: Limits, field: str = "/sweep") -> NDArray[np.float32]:
    if arr.dtype != np.float32:
        raise InvalidInput(f"sweep values must be float32, got {arr.dtype}", field=field)
    if arr.ndim != 2 or arr.shape[1] not in (len(SWEEP_COLUMNS), len(COLUMNS)):
        raise InvalidInput(f"a sweep is (N, 4) {', '.join(SWEEP_COLUMNS)} or (N, 5) with {SWEEP_OPTIONAL[0]}; "
                           f"got shape {list(arr.shape)}", field=field)  # fmt: skip
    if len(arr) > limits.max_sweep_points:
        raise InvalidInput(f"{len(arr)} points: more than {limits.max_sweep_points} per sweep", field=field)
    bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
    if len(bad):
        raise InvalidInput(f"point {int(bad[0])} is not finite", field=f"{field}/{int(bad[0])}")
    return np.ascontiguousarray(arr)


def sweep_from_rows(rows: list[list[float]], limits: Limits) -> NDArray[np.float32]:
    widths = {len(r) for r in rows}
    if len(widths) > 1:
        i = next(i for i, r in enumerate(rows) if len(r) != len(rows[0]))
        raise InvalidInput(f"row {i} has {len(rows[i])} values, row 0 has {len(rows[0])}", field=f"/sweep/{i}")
    if len(rows) > limits.max_sweep_points:
        raise InvalidInput(f"{len(rows)} points: more than {limits.max_sweep_points} per sweep", field="/sweep")
    arr = np.asarray(rows, dtype=np.float64).reshape(len(rows), widths.pop() if widths else len(SWEEP_COLUMNS))
    # JSON numbers are float64: one past float32's range would otherwise become inf in the cast below
    with np.errstate(invalid="ignore"):
        over = np.flatnonzero((np.abs(arr) > np.finfo(np.float32).max).any(axis=1))
    if len(over):
        raise InvalidInput(
            f"point {int(over[0])} holds a value outside float32's range", field=f"/sweep/{int(over[0])}"
        )
    return check_sweep(arr.astype(np.float32), limits)


def sweep_from_arrow(raw: bytes, limits: Limits, options: bool = True) -> tuple[dict[str, Any], NDArray[np.float32]]:
    """An Arrow IPC stream: columns x, y, z, intensity (and time_lag), float32; the JSON options in the schema's
    metadata under ``request``. Returns (options, sweep)."""
    import pyarrow as pa

    try:
        table = pa.ipc.open_stream(raw).read_all()
    except (pa.ArrowInvalid, pa.ArrowException, OSError) as exc:
        raise InvalidInput(f"not an Arrow IPC stream ({exc})", field="/") from None
    meta = table.schema.metadata or {}
    if not options:
        meta = {**meta, REQUEST_METADATA: b"{}"}
    if REQUEST_METADATA not in meta:
        raise InvalidInput("the Arrow schema carries no 'request' metadata (the JSON options)", field="/request")
    try:
        opts = json.loads(meta[REQUEST_METADATA])
    except ValueError as exc:
        raise InvalidInput(f"'request' metadata is not JSON ({exc})", field="/request") from None
    names = table.column_names
    if names not in (list(SWEEP_COLUMNS), list(COLUMNS)):
        raise InvalidInput(f"columns must be {', '.join(SWEEP_COLUMNS)} (and {SWEEP_OPTIONAL[0]}), got {names}",
                           field="/sweep")  # fmt: skip
    for name in names:
        col = table.column(name)
        if col.type != pa.float32():
            raise InvalidInput(f"column {name} must be float32, got {col.type}", field=f"/sweep/{name}")
        if col.null_count:
            raise InvalidInput(f"column {name} has {col.null_count} nulls", field=f"/sweep/{name}")
    if table.num_rows > limits.max_sweep_points:
        raise InvalidInput(f"{table.num_rows} points: more than {limits.max_sweep_points} per sweep", field="/sweep")
    arr = np.stack([table.column(n).to_numpy() for n in names], axis=1) if table.num_rows else np.zeros(
        (0, len(names)), np.float32)  # fmt: skip
    if not isinstance(opts, dict):
        raise InvalidInput("'request' metadata must be a JSON object", field="/request")
    return opts, check_sweep(arr.astype(np.float32, copy=False), limits)
