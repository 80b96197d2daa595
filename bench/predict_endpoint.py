"""Benchmark: the shipped mapper in process vs POST /v1/predict through a real `priordrive serve`, and /v1/encode.

    python bench/predict_endpoint.py [--db postgresql+psycopg://postgres@127.0.0.1:55432/DB] [--frames 30]

Builds the small PriorBench build (or takes --data), imports the places of its test split (their SD and HD layers)
into the store (PostGIS when --db or $PRIORDRIVE_TEST_PG_URL names a server: a fresh database there, dropped
afterwards; else SQLite), starts `priordrive serve` (one worker, one torch thread, one inference thread), then on
the same test frames: the in-process Predictor (priors fetched with the service's own code, then the model:
the same work without HTTP), POST /v1/predict end to end at 1 and 4 concurrent clients (Arrow IPC bodies), and
/v1/encode of 128 vectors against the in-process UVE. Prints a table, and as its last line one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
import uuid
from datetime import UTC, datetime
from pathlib import Path
from statistics import median
from typing import Any

import httpx
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from clients.local_server import LocalServer, start_serve  # noqa: E402
from model.conventions import LAYERS, NUM_POINTS  # noqa: E402
from model.mapper.predictor import FrameInput, Predictor  # noqa: E402
from model.priorbench.loader import BenchReader  # noqa: E402
from model.priors.vectors import FramePriors  # noqa: E402
from model.worlds.loader import load_world  # noqa: E402
from service.auth.keys import Role, create_key  # noqa: E402
from service.inference.schemas import ARROW_STREAM, sweep_to_arrow  # noqa: E402
from service.maps.importers import run_world_import, world_imports  # noqa: E402
from service.priors.service import PriorQuery, gather, model_priors  # noqa: E402
from service.repositories import Store  # noqa: E402
from service.store import make_engine, unit_of_work, upgrade_schema  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
MODEL = "priordrive"


def _pct(xs: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs), q)) if xs else float("nan")


def _database(url: str | None, tmp: Path) -> tuple[str, Any]:
    """A fresh database URL and a function that drops it."""
    if not url:
        return f"sqlite:///{tmp / 'bench.db'}", lambda: None
    from sqlalchemy import create_engine, text
    from sqlalchemy.engine import make_url

    db = f"bench_{uuid.uuid4().hex[:8]}"
    admin = create_engine(url, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f'CREATE DATABASE "{db}"'))

    def drop() -> None:
        with admin.connect() as c:
            c.execute(text(f'DROP DATABASE IF EXISTS "{db}" WITH (FORCE)'))

    return make_url(url).set(database=db).render_as_string(hide_password=False), drop


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, help="a built PriorBench dataset (default: build 'small' first)")
    ap.add_argument("--db", help="PostgreSQL admin URL (default: $PRIORDRIVE_TEST_PG_URL; none: SQLite)")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(1)
    tmp = Path(tempfile.mkdtemp(prefix="predict-bench-"))
    data = args.data
    if data is None:
        from model.priorbench.build import build_bench
        from model.priorbench.config import preset

        data = tmp / "small"
        build_bench(preset("small", 0), data)
    url, drop = _database(args.db or os.environ.get("PRIORDRIVE_TEST_PG_URL"), tmp)
    server: LocalServer | None = None
    try:
        upgrade_schema(url)
        engine = make_engine(url)
        store = Store(engine.dialect.name)
        reader = BenchReader(data)
        test_worlds = [w for w in reader.manifest["worlds"] if w["frames"].get("test")]
        t0 = time.perf_counter()
        root = Path(os.environ.get("PRIORDRIVE_DATA_DIR", REPO.parent / "shared" / "data"))
        with unit_of_work(engine, write=True) as conn:
            for w in test_worlds:
                world = load_world(root / w["path"], synthesize_hd=w["kind"] == "osm")
                run_world_import(conn, store, world_imports(world))
            key = create_key(store, conn, Role.RESEARCHER, None)[0]
        import_s = time.perf_counter() - t0
        ids = reader.frame_ids("test")[: args.frames + args.warmup]
        frames = [reader.frame(int(i)) for i in ids]

        predictor = Predictor.load(MODEL)
        now = datetime.now(UTC)

        def fetch(f: Any) -> FramePriors:
            q = PriorQuery(f.pose, predictor.window, frozenset(LAYERS), NUM_POINTS, 5.0, 5, None, None)
            with unit_of_work(engine) as conn:
                return model_priors(gather(conn, store, q, now=now), q.layers)

        inproc, vectors = [], []
        for k, f in enumerate(frames):
            t = time.perf_counter()
            fp = fetch(f)
            predictor.predict([FrameInput(f.sweep, fp)])
            if k >= args.warmup:
                inproc.append(time.perf_counter() - t)
                vectors.append(len(fp))

        env = {**os.environ, "PRIORDRIVE_TORCH_THREADS": "1", "PRIORDRIVE_INFERENCE_WORKERS": "1",
               "PRIORDRIVE_INFERENCE_QUEUE": "8", "PRIORDRIVE_LOG_FORMAT": "text"}  # fmt: skip
        server = start_serve(["--db", url, "--model", MODEL], env=env, cwd=REPO)
        base = server.base
        headers = {"Authorization": f"Bearer {key}"}
        bodies = [sweep_to_arrow(f.sweep, {"pose": {"lat": f.pose.lat, "lon": f.pose.lon, "yaw": f.pose.yaw},
                                           "timestamp": now.isoformat()}) for f in frames]  # fmt: skip

        def post(client: httpx.Client, body: bytes) -> float:
            t = time.perf_counter()
            r = client.post("/v1/predict", content=body, headers={"content-type": ARROW_STREAM})
            r.raise_for_status()
            return time.perf_counter() - t

        with httpx.Client(base_url=base, headers=headers, timeout=120) as c:
            for b in bodies[: args.warmup]:
                post(c, b)
            t = time.perf_counter()
            one = [post(c, b) for b in bodies[args.warmup :]]
            fps_1 = len(one) / (time.perf_counter() - t)

        four: list[float] = []
        lock = threading.Lock()

        def worker(part: list[bytes]) -> None:
            with httpx.Client(base_url=base, headers=headers, timeout=300) as c:
                for b in part:
                    dt = post(c, b)
                    with lock:
                        four.append(dt)

        work = bodies[args.warmup :]
        threads = [threading.Thread(target=worker, args=(work[i::4],)) for i in range(4)]
        t = time.perf_counter()
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        fps_4 = len(four) / (time.perf_counter() - t)

        # /v1/encode of 128 vectors: a frame's fused priors, repeated up to 128
        fp = fetch(frames[-1])
        reps = -(-128 // max(1, len(fp)))
        pts = np.concatenate([fp.points] * reps)[:128]
        cls = np.concatenate([fp.cls] * reps)[:128]
        from model.conventions import ALL_CLASSES

        vecs = [
            {"class": ALL_CLASSES[int(c)], "points": p.astype(np.float64).round(3).tolist()}
            for p, c in zip(pts, cls, strict=True)
        ]
        in_fp = FramePriors.layer_of("hd", np.round(pts.astype(np.float64), 3), cls)
        enc_in, enc_http = [], []
        with httpx.Client(base_url=base, headers=headers, timeout=120) as c:
            for k in range(args.warmup + 20):
                t = time.perf_counter()
                predictor.encode(in_fp)
                e1 = time.perf_counter() - t
                t = time.perf_counter()
                r = c.post("/v1/encode", json={"vectors": vecs})
                r.raise_for_status()
                e2 = time.perf_counter() - t
                if k >= args.warmup:
                    enc_in.append(e1)
                    enc_http.append(e2)
            assert r.json()["vectors"] == 128
    finally:
        if server is not None:
            server.stop()
        drop()

    ms = lambda xs, q: round(1e3 * _pct(xs, q), 1)  # noqa: E731
    out = {
        "inprocess_fps": round(len(inproc) / sum(inproc), 2), "inprocess_ms": ms(inproc, 50),
        "http_fps_1": round(fps_1, 2), "http_p50_ms_1": ms(one, 50), "http_p99_ms_1": ms(one, 99),
        "http_fps_4": round(fps_4, 2), "http_p50_ms_4": ms(four, 50), "http_p99_ms_4": ms(four, 99),
        "encode_p50_ms": ms(enc_http, 50), "inprocess_encode_ms": ms(enc_in, 50),
        "frames": len(inproc), "prior_vectors_median": median(vectors), "backend": url.split(":")[0],
        "import_s": round(import_s, 1), "load_avg": round(os.getloadavg()[0], 2), "torch": torch.__version__,
    }  # fmt: skip
    print(
        f"{MODEL} on {out['frames']} test frames of the small build, {out['backend']}, 1 torch thread, load {out['load_avg']}"
    )
    print(f"{'':<26}{'FPS':>8}{'p50 ms':>10}{'p99 ms':>10}")
    print(f"{'in-process (priors+model)':<26}{out['inprocess_fps']:>8}{out['inprocess_ms']:>10}{ms(inproc, 99):>10}")
    print(
        f"{'POST /v1/predict, 1 client':<26}{out['http_fps_1']:>8}{out['http_p50_ms_1']:>10}{out['http_p99_ms_1']:>10}"
    )
    print(
        f"{'POST /v1/predict, 4 clients':<26}{out['http_fps_4']:>8}{out['http_p50_ms_4']:>10}{out['http_p99_ms_4']:>10}"
    )
    print(f"{'encode 128 vectors':<26}{'':>8}{out['encode_p50_ms']:>10}  (in process {out['inprocess_encode_ms']} ms)")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
