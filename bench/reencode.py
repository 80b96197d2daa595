"""Benchmark: re-encoding throughput (uploads/s) in process vs on Ray (1 and 2 workers), and consolidation of 10k
uploads into the crowd layer.

    python bench/reencode.py [--db URL] [--frames 8] [--consolidate 10000]

Stores ``--frames`` test frames of the small PriorBench build (or ``--data``) as uploads with their sweeps (the
frames' stand-in maps as the vehicles' maps; SQLite in a temporary folder unless --db), then re-encodes them
with the shipped ``priordrive`` model three times, each a reencode job over the same uploads: the
``ReencodeWorker`` in this process, and on a local Ray (``--cpus`` CPUs) with 1 and with 2 actors; torch runs
``--threads`` threads in each worker (the server's ``torch_threads``, 1). Each job's items are the same work: the store's priors for the upload's pose
(never its own trip), the model, the optimized map written with its done mark. Model loads and Ray start-up
are outside the timings (once per worker, not per job). Then ``--consolidate`` synthetic uploads (vehicles
driving 100 places, noisy copies of each place's lines) are written and one consolidate job over them is
timed. Prints a table; the last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from model.conventions import HD_CLASSES  # noqa: E402
from model.geometry import GeoPose, ego_to_wgs84  # noqa: E402
from model.priorbench.loader import BenchReader  # noqa: E402
from service.jobs import consolidate  # noqa: E402
from service.jobs.runner import Runner, ensure_ray  # noqa: E402
from service.jobs.schemas import JobIn  # noqa: E402
from service.jobs.service import submit  # noqa: E402
from service.repositories import Store  # noqa: E402
from service.settings import Settings  # noqa: E402
from service.store import NewElement, NewUpload, make_engine, unit_of_work, upgrade_schema  # noqa: E402
from service.uploads.schemas import UploadIn  # noqa: E402
from service.uploads.service import put_sweep, store_upload  # noqa: E402

MODEL = "priordrive"
PLACES = 100


def _store_frames(url: str, bench: Path, n: int) -> list[float]:
    """``n`` test frames as uploads + sweeps, three vehicles; the bbox around them."""
    engine = make_engine(url)
    store, limits = Store(engine.dialect.name), Settings().limits
    r = BenchReader(bench)
    ids = [int(i) for i in r.frame_ids("test")[:n]]
    poses = []
    t0 = datetime.now(UTC) - timedelta(days=1)
    for k, fid in enumerate(ids):
        f = r.frame(fid)
        pts, lab, sc = r.predicted(fid)
        body = UploadIn.model_validate_json(json.dumps({
            "upload_id": f"f{fid}", "vehicle_id": f"veh{k % 3}", "trip_id": f"trip{k % 3}",
            "timestamp": (t0 + timedelta(seconds=k)).isoformat(), "model": "standin",
            "pose": {"lat": f.pose.lat, "lon": f.pose.lon, "yaw": f.pose.yaw},
            "elements": [{"class": HD_CLASSES[int(c)], "points": p.astype(np.float64).tolist(), "score": float(s)}
                         for p, c, s in zip(pts, lab, sc, strict=True)],
        }))  # fmt: skip
        with unit_of_work(engine, write=True) as conn:
            store_upload(conn, store, body, limits)
            put_sweep(conn, store, body.upload_id, body.vehicle_id, f.sweep, limits)
        poses.append(f.pose)
    engine.dispose()
    pad = 0.002
    return [min(p.lon for p in poses) - pad, min(p.lat for p in poses) - pad,
            max(p.lon for p in poses) + pad, max(p.lat for p in poses) + pad]  # fmt: skip


def _job(runner: Runner, bbox: list[float], key: str, kind: str = "reencode") -> int:
    body = JobIn.model_validate({"kind": kind, "bbox": bbox, "key": key})
    with unit_of_work(runner.engine, write=True) as conn:
        job, _ = submit(conn, runner.jobs, body, runner.settings.limits, MODEL if kind == "reencode" else None)
    return job.id


def _timed_job(runner: Runner, job_id: int) -> tuple[float, int]:
    t = time.perf_counter()
    assert runner.run_job(job_id)
    s = time.perf_counter() - t
    with unit_of_work(runner.engine) as conn:
        p = runner.jobs.progress(conn, job_id)
    assert p.failed == 0 and p.done == p.total, p
    return s, p.done


def _synthetic_uploads(url: str, n: int, bbox: list[float]) -> list[float]:
    """``n`` uploads at PLACES places in a box beside ``bbox``: 40 vehicles, each place's 6 lines with noise."""
    engine = make_engine(url)
    store = Store(engine.dialect.name)
    rng = np.random.default_rng(0)
    lon0, lat0 = bbox[2] + 0.01, bbox[1]
    places = [GeoPose(lat0 + 0.0008 * (i // 10), lon0 + 0.0012 * (i % 10), float(rng.uniform(-3, 3)))
              for i in range(PLACES)]  # fmt: skip
    x = np.linspace(-25, 25, 20)
    lines = [(HD_CLASSES[1], np.stack([x, np.full(20, y)], 1)) for y in (-1.75, 1.75)]
    lines += [(HD_CLASSES[2], np.stack([x, np.full(20, y)], 1)) for y in (-6.0, 6.0)]
    ring = np.array([[8, -5], [12, -5], [12, 5], [8, 5], [8, -5]], float)
    lines += [(HD_CLASSES[0], ring), (HD_CLASSES[0], ring + [-20, 0])]
    t0 = datetime.now(UTC) - timedelta(days=30)
    with unit_of_work(engine, write=True) as conn:
        for i in range(n):
            pose = places[i % PLACES]
            els = []
            for cls, pts in lines:
                p = pts + rng.normal(0, 0.15, pts.shape)
                if cls == HD_CLASSES[0]:
                    p[-1] = p[0]
                lon, lat = ego_to_wgs84(pose, p[:, 0], p[:, 1])
                els.append(NewElement(cls, np.stack([lon, lat], 1), float(rng.uniform(0.5, 1.0))))
            store.uploads.put_upload(conn, NewUpload(f"s{i}", f"sv{i % 40}", f"st{i}", t0 + timedelta(minutes=i),
                                                     pose.lat, pose.lon, pose.yaw, "synthetic", f"h{i}", els))  # fmt: skip
    engine.dispose()
    return [lon0 - 0.001, lat0 - 0.001, lon0 + 0.0012 * 10 + 0.001, lat0 + 0.0008 * 10 + 0.001]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--db", default=None, help="SQLAlchemy URL (default: SQLite in a temporary folder)")
    ap.add_argument("--data", type=Path, default=None, help="a PriorBench build (default: build the small one)")
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--cpus", type=int, default=2, help="Ray's CPUs")
    ap.add_argument("--threads", type=int, default=1, help="torch threads per worker (in process and each actor)")
    ap.add_argument("--consolidate", type=int, default=10_000, help="synthetic uploads to consolidate")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="reencode-bench-"))
    bench = args.data
    if bench is None:
        from model.priorbench.build import build_bench
        from model.priorbench.config import preset

        bench = tmp / "small"
        build_bench(preset("small", 0), bench)
    url = args.db or f"sqlite:///{tmp / 'store.db'}"
    upgrade_schema(url)
    bbox = _store_frames(url, bench, args.frames)
    settings = Settings(db=url, ray_num_cpus=args.cpus, jobs_chunk=2, torch_threads=args.threads)
    engine = make_engine(url)
    out: dict[str, float] = {}
    rows = []

    torch.set_num_threads(args.threads)
    inproc = Runner(engine, settings, use_ray=False)
    inproc.workers_for(MODEL)  # load the model (not timed)
    s, n = _timed_job(inproc, _job(inproc, bbox, "bench-inprocess"))
    out["inprocess_uploads_per_s"] = round(n / s, 3)
    rows.append(("in process", 1, n, s))
    inproc.close()

    ensure_ray(settings)
    for workers in (1, 2):
        runner = Runner(engine, settings, use_ray=True, workers=workers)
        runner.workers_for(MODEL)  # start the actors and load the model (not timed)
        s, n = _timed_job(runner, _job(runner, bbox, f"bench-ray-{workers}"))
        out[f"ray_uploads_per_s_{workers}"] = round(n / s, 3)
        rows.append(("ray", workers, n, s))
        runner.close()

    cbox = _synthetic_uploads(url, args.consolidate, bbox)
    runner = Runner(engine, settings, use_ray=False)
    s, _ = _timed_job(runner, _job(runner, cbox, "bench-consolidate", kind="consolidate"))
    with unit_of_work(engine) as conn:
        crowd = len(runner.store.maps.map_elements(conn, consolidate._WORLD, ["crowd"]))  # noqa: SLF001
    out["consolidate_10k_s"] = round(s, 3)
    engine.dispose()

    print(f"re-encoding {args.frames} uploads (shipped {MODEL}; {args.threads} torch thread(s) per worker, Ray "
          f"on {args.cpus} CPUs; {url.split(':')[0]})")  # fmt: skip
    print(f"{'runner':<12}{'workers':>8}{'uploads':>9}{'s':>9}{'uploads/s':>11}")
    for name, w, n, s in rows:
        print(f"{name:<12}{w:>8}{n:>9}{s:>9.2f}{n / s:>11.3f}")
    ratio = out["ray_uploads_per_s_1"] / out["inprocess_uploads_per_s"]
    print(f"ray (1 worker) / in process: {ratio:.2f}")
    print(f"consolidate {args.consolidate} uploads ({PLACES} places): {out['consolidate_10k_s']:.2f} s, "
          f"{crowd} crowd elements")  # fmt: skip
    print(json.dumps(out))


if __name__ == "__main__":
    main()
