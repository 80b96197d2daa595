"""Benchmark: the cost of SQLite synchronous=FULL (the default now) against NORMAL for vehicle uploads.

Each upload (40 elements x 20 points, as bench/priors_query.py's ingest) is stored in its own unit of work, as
POST /v1/uploads does, into a new WAL-mode database file; the table gives uploads/s and ms per upload for both
settings. FULL syncs the WAL at every commit, so an acknowledged upload survives a power loss; NORMAL may lose the
last commits (never corrupts the file).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from sqlalchemy import event

from service.repositories import Store
from service.settings import Limits
from service.store import make_engine, unit_of_work, upgrade_schema
from service.uploads.schemas import UploadIn
from service.uploads.service import store_upload


def _bodies(n: int, per: int, seed: int) -> list[UploadIn]:
    rng = np.random.default_rng(seed)
    now = datetime.now(UTC).isoformat()
    out = []
    for i in range(n):
        els = [{"class": "divider", "points": np.stack([np.linspace(-25, 25, 20), np.full(20, rng.uniform(-14, 14))],
                                                      1).round(3).tolist()} for _ in range(per)]  # fmt: skip
        body = {"upload_id": f"u{i}", "vehicle_id": "bench", "trip_id": f"t{i // 100}", "timestamp": now,
                "pose": {"lat": 47.14 + 1e-4 * (i % 100), "lon": 9.52 + 1e-4 * (i // 100), "yaw": 0.1},
                "model": "bench", "elements": els}  # fmt: skip
        out.append(UploadIn.model_validate_json(orjson.dumps(body)))
    return out


def run(mode: str, bodies: list[UploadIn], folder: Path) -> float:
    url = f"sqlite:///{folder / f'{mode}.db'}"
    upgrade_schema(url)
    engine = make_engine(url)

    @event.listens_for(engine, "connect")
    def _mode(dbapi_conn: Any, _record: Any) -> None:  # after the engine's own pragmas
        dbapi_conn.execute(f"PRAGMA synchronous={mode}")

    store, limits = Store("sqlite"), Limits()
    t0 = time.perf_counter()
    for body in bodies:
        with unit_of_work(engine, write=True) as conn:
            store_upload(conn, store, body, limits)
    seconds = time.perf_counter() - t0
    engine.dispose()
    return seconds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--uploads", type=int, default=400)
    ap.add_argument("--per-upload", type=int, default=40, help="elements per upload")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    bodies = _bodies(args.uploads, args.per_upload, args.seed)
    figures: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="sqlite-sync-") as tmp:
        for mode in ("NORMAL", "FULL", "NORMAL", "FULL"):  # alternated, best of two each
            s = run(mode, bodies, _fresh(tmp))
            figures[mode] = min(figures.get(mode, float("inf")), s)
    print(f"{'synchronous':<12} {'uploads/s':>10} {'ms/upload':>10}")
    for mode, s in figures.items():
        print(f"{mode:<12} {args.uploads / s:>10.1f} {1000 * s / args.uploads:>10.3f}")
    cost = figures["FULL"] / figures["NORMAL"] - 1
    print(f"FULL costs {100 * cost:+.1f} % ingest time ({args.uploads} uploads x {args.per_upload} elements)")
    print(json.dumps({"uploads": args.uploads, "per_upload": args.per_upload,
                      "normal_ms_per_upload": round(1000 * figures["NORMAL"] / args.uploads, 3),
                      "full_ms_per_upload": round(1000 * figures["FULL"] / args.uploads, 3),
                      "full_extra_pct": round(100 * cost, 1)}))  # fmt: skip


def _fresh(tmp: str) -> Path:
    return Path(tempfile.mkdtemp(dir=tmp))


if __name__ == "__main__":
    main()
