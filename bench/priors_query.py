"""Benchmark: GET /v1/priors latency/throughput and POST /v1/uploads ingest rate, through a real uvicorn process.

    python bench/priors_query.py --db postgresql+psycopg://user@host:port/db --elements 1000000

Loads synthetic map-like HD elements (20-point lines of 15-40 m along a jittered street grid, a density that
puts ~40 elements in a 60x30 m window) through the store's import path, starts `priordrive serve`, then
measures priors latency at 1 connection (sequential) and throughput at 8 concurrent connections for the
default 60x30 m window, then ingest through POST /v1/uploads (realistic 40-element uploads, 8 connections).
The load comes from wrk (Debian package `wrk`: a C load generator that leaves the CPU to the server) when it
is installed, else from httpx in this process (which then competes with the server for the 2 cores).
With ``--read-replica URL`` (a hot standby streaming from --db, e.g. from `python -m tests.pgcluster up DIR`),
the 8-connection priors phase runs twice in the one run: against the primary alone, then, once the standby has
replayed the load, with ``PRIORDRIVE_DB_READ=URL`` (reads on the standby), then against the primary alone again;
the ratio to the mean of the two primary-alone phases is reported (docs/scaling.md). The ingest phase then runs against the primary alone again.
Prints a table, and as its last line one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from urllib.parse import urlencode

import httpx
import numpy as np
import orjson

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from clients.local_server import LocalServer, free_port, start_serve  # noqa: E402
from model.conventions import DEFAULT_WINDOW, HD_CLASSES, NUM_POINTS  # noqa: E402
from model.geometry import GeoPose, ego_to_wgs84  # noqa: E402
from service.auth.keys import Role, create_key  # noqa: E402
from service.repositories import Store  # noqa: E402
from service.store import NewElement, make_engine, unit_of_work, upgrade_schema  # noqa: E402
from service.store.engine import is_sqlite  # noqa: E402

ORIGIN = GeoPose(47.0, 9.0, 0.0)
DENSITY_PER_M2 = 40 / (67.0 * 67.0)  # elements whose bbox meets the window's lon/lat box


def synthetic_elements(n: int, rng: np.random.Generator) -> tuple[list[NewElement], float]:
    """Lines along a street grid (both axes, ~8 lines per street cross-section) over a square of side ``side``."""
    side = math.sqrt(n / DENSITY_PER_M2)
    length = rng.uniform(15, 40, n)
    horizontal = rng.random(n) < 0.5
    start = rng.uniform(0, side, (n, 2))
    # Snap the across-street coordinate near a street every 50 m, spread over the carriageway.
    across = np.round(start[:, 1] / 50.0) * 50.0 + rng.uniform(-12, 12, n)
    t = np.linspace(0.0, 1.0, NUM_POINTS)
    along = start[:, :1] + length[:, None] * t[None, :]
    wiggle = across[:, None] + 0.3 * np.sin(t[None, :] * math.pi * rng.uniform(0.5, 2, (n, 1)))
    x = np.where(horizontal[:, None], along, wiggle)
    y = np.where(horizontal[:, None], wiggle, along)
    lon, lat = ego_to_wgs84(ORIGIN, x.ravel(), y.ravel())
    lonlat = np.stack([lon, lat], axis=1).reshape(n, NUM_POINTS, 2)
    classes = rng.choice(len(HD_CLASSES), n, p=[0.1, 0.5, 0.4])
    # Ped crossings: closed 4 x 8 m rectangles (19 + closing point), like imported crossing rings.
    ped = np.flatnonzero(classes == 0)
    box = np.array([[0, 0], [4, 0], [4, 8], [0, 8], [0, 0]], dtype=float)
    ring = np.stack([np.interp(np.linspace(0, 4, NUM_POINTS), np.arange(5), box[:, d]) for d in range(2)], axis=1)
    rx = start[ped, :1] + ring[None, :, 0]
    ry = across[ped, None] + ring[None, :, 1]
    plon, plat = ego_to_wgs84(ORIGIN, rx.ravel(), ry.ravel())
    lonlat[ped] = np.stack([plon, plat], axis=1).reshape(len(ped), NUM_POINTS, 2)
    lonlat[ped, -1] = lonlat[ped, 0]
    return [NewElement(HD_CLASSES[c], lonlat[i]) for i, c in enumerate(classes)], side


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


def query_params(rng: np.random.Generator, side: float) -> dict[str, float]:
    x, y = rng.uniform(100, side - 100, 2)
    lon, lat = ego_to_wgs84(ORIGIN, x, y)
    return {"lat": float(lat), "lon": float(lon), "yaw": float(rng.uniform(-math.pi, math.pi))}


def sequential(base: str, key: str, side: float, n: int, rng: np.random.Generator) -> tuple[list[float], float, int]:
    lat_ms, sizes = [], 0
    with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {key}"}) as c:
        for _ in range(20):  # warm-up
            c.get("/v1/priors", params=query_params(rng, side))
        t0 = time.perf_counter()
        for _ in range(n):
            p = query_params(rng, side)
            s = time.perf_counter()
            r = c.get("/v1/priors", params=p)
            lat_ms.append((time.perf_counter() - s) * 1000)
            r.raise_for_status()
            sizes += len(r.json()["layers"]["hd"])
        wall = time.perf_counter() - t0
    return lat_ms, n / wall, sizes // n


async def concurrent(
    base: str, key: str, side: float, conns: int, seconds: float, seed: int
) -> tuple[list[float], float]:
    rng = np.random.default_rng(seed)
    lat_ms: list[float] = []
    stop = time.perf_counter() + seconds
    limits = httpx.Limits(max_connections=conns, max_keepalive_connections=conns)
    async with httpx.AsyncClient(base_url=base, headers={"Authorization": f"Bearer {key}"}, limits=limits) as c:

        async def worker() -> None:
            while time.perf_counter() < stop:
                s = time.perf_counter()
                r = await c.get("/v1/priors", params=query_params(rng, side))
                r.raise_for_status()
                lat_ms.append((time.perf_counter() - s) * 1000)

        t0 = time.perf_counter()
        await asyncio.gather(*(worker() for _ in range(conns)))
        wall = time.perf_counter() - t0
    return lat_ms, len(lat_ms) / wall


def upload_bodies(n: int, per: int, side: float, rng: np.random.Generator, tag: str) -> list[dict]:  # type: ignore[type-arg]
    bodies = []
    w = DEFAULT_WINDOW
    t = np.linspace(0.0, 1.0, NUM_POINTS)
    for i in range(n):
        p = query_params(rng, side)
        y0 = rng.uniform(-w.range_y, w.range_y, per)
        x0 = rng.uniform(-w.range_x, 0, per)
        length = rng.uniform(10, w.range_x, per)
        els = []
        for j in range(per):
            xs = x0[j] + length[j] * t
            ys = y0[j] + 0.2 * np.sin(t * 3)
            els.append({"class": HD_CLASSES[j % 3 if j % 5 else 0], "points": np.round(np.stack([xs, ys], 1), 3).tolist(),
                        "score": 0.9})  # fmt: skip
        bodies.append({"upload_id": f"{tag}-{i:06d}", "vehicle_id": "bench", "trip_id": f"trip{i % 50}",
                       "timestamp": "2026-12-12T10:00:00Z", "pose": p, "model": "bench", "elements": els})  # fmt: skip
    return bodies


async def ingest(base: str, key: str, bodies: list[dict], conns: int) -> float:  # type: ignore[type-arg]
    # Serialized before the clock starts: the client's JSON encoding is not the server's ingest cost.
    queue = [orjson.dumps(b) for b in reversed(bodies)]
    limits = httpx.Limits(max_connections=conns, max_keepalive_connections=conns)
    async with httpx.AsyncClient(base_url=base, headers={"Authorization": f"Bearer {key}"}, limits=limits,
                                 timeout=60) as c:  # fmt: skip

        async def worker() -> None:
            while queue:
                body = queue.pop()
                r = await c.post("/v1/uploads", content=body, headers={"content-type": "application/json"})
                if r.status_code != 201:
                    raise RuntimeError(f"upload failed: {r.status_code} {r.text[:200]}")

        t0 = time.perf_counter()
        await asyncio.gather(*(worker() for _ in range(conns)))
        return time.perf_counter() - t0


_WRK_QUERY = """
local lines = {}
for l in io.lines(os.getenv("PD_QUERIES")) do lines[#lines + 1] = l end
local i = 0
local key = os.getenv("PD_KEY")
request = function()
  i = i + 1
  return wrk.format("GET", lines[(i % #lines) + 1], {["Authorization"] = "Bearer " .. key})
end
"""

_WRK_UPLOAD = """
local bodies = {}
for l in io.lines(os.getenv("PD_BODIES")) do bodies[#bodies + 1] = l end
local i, tid = 0, 0
local key = os.getenv("PD_KEY")
local tag = os.getenv("PD_TAG")
local counter = 1
setup = function(thread) thread:set("tid", counter); counter = counter + 1 end
init = function(args) tid = tonumber(wrk.thread:get("tid")) or 0 end
request = function()
  i = i + 1
  local body = bodies[(i % #bodies) + 1]:gsub("__ID__", string.format("%s-t%d-%09d", tag, tid, i), 1)
  return wrk.format("POST", "/v1/uploads", {["Authorization"] = "Bearer " .. key,
                    ["Content-Type"] = "application/json"}, body)
end
"""


def _proc_cpu_s(pid: int) -> float:
    """User + system CPU seconds of one process (Linux /proc), 0 if it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def tree_cpu_s(pid: int) -> float:
    """CPU seconds of a process and all its descendants (the serve process and its uvicorn workers)."""
    total, todo = 0.0, [pid]
    while todo:
        p = todo.pop()
        total += _proc_cpu_s(p)
        for task in Path(f"/proc/{p}/task").glob("*/children"):
            todo += [int(c) for c in task.read_text().split()]
    return total


def postgres_cpu_s() -> float:
    """CPU seconds of every process named postgres on this machine (a local server's backends)."""
    total = 0.0
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if (d / "comm").read_text().strip() == "postgres":
                    total += _proc_cpu_s(int(d.name))
            except OSError:
                continue
    return total


def _ms(text: str) -> float:
    value = float(re.sub(r"[a-z]+$", "", text))
    unit = re.sub(r"^[0-9.]+", "", text)
    return value * {"us": 1e-3, "ms": 1.0, "s": 1000.0, "m": 60000.0}[unit]


def run_wrk(base: str, script: str, env: dict[str, str], conns: int, seconds: float) -> dict[str, float]:
    """wrk (C, a few % of a core) drives the load so that the client does not eat the server's CPU."""
    threads = min(2, conns)
    out = subprocess.run(
        ["wrk", f"-t{threads}", f"-c{conns}", f"-d{int(seconds)}s", "--latency", "-s", script, base],
        capture_output=True, text=True, env={**os.environ, **env}, timeout=seconds + 60, check=True,
    ).stdout  # fmt: skip
    if "Non-2xx" in out or "Socket errors" in out:
        raise RuntimeError(f"wrk saw failed requests:\n{out}")
    pct = dict(re.findall(r"^\s+(50|99)%\s+(\S+)$", out, re.M))
    if len(pct) != 2:
        raise RuntimeError(f"wrk printed no latency percentiles:\n{out}")
    rps = float(re.search(r"Requests/sec:\s+([0-9.]+)", out).group(1))  # type: ignore[union-attr]
    return {"p50_ms": _ms(pct["50"]), "p99_ms": _ms(pct["99"]), "rps": rps}


def start_server(db: str, port: int, workers: int, extra_env: dict[str, str]) -> LocalServer:
    env = {**os.environ, "PYTHONUNBUFFERED": "1", **extra_env}
    return start_serve(["--db", db, "--workers", str(workers)], env=env, cwd=Path(__file__).resolve().parent.parent,
                       port=port, timeout_s=60)  # fmt: skip


def stop_server(server: LocalServer) -> None:
    server.stop(20)


def wait_replayed(primary: str, standby: str, timeout: float = 300.0) -> float:
    """Until the standby has replayed all the primary had written (the loaded map); seconds waited."""
    t0 = time.perf_counter()
    p, s = make_engine(primary), make_engine(standby)
    try:
        with p.connect() as c:
            target = c.exec_driver_sql("SELECT pg_current_wal_lsn()::text").scalar_one()
        while True:
            with s.connect() as c:
                if c.exec_driver_sql(f"SELECT pg_last_wal_replay_lsn() >= '{target}'::pg_lsn").scalar_one():
                    return time.perf_counter() - t0
            if time.perf_counter() - t0 > timeout:
                raise RuntimeError(f"standby did not replay the load within {timeout:.0f} s")
            time.sleep(0.5)
    finally:
        p.dispose()
        s.dispose()


def replica_states(base: str) -> list[str]:
    return [r["state"] for r in httpx.get(base + "/v1/health").json().get("replicas", [])]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--db", default=None, help="SQLAlchemy URL (default: a temporary SQLite file)")
    ap.add_argument("--elements", type=int, default=1_000_000)
    ap.add_argument("--queries", type=int, default=2000, help="sequential queries at 1 connection")
    ap.add_argument("--seconds", type=float, default=15.0, help="duration of each wrk / 8-connection phase")
    ap.add_argument("--uploads", type=int, default=1500, help="uploads in the ingest phase")
    ap.add_argument("--per-upload", type=int, default=40, help="elements per upload")
    ap.add_argument("--workers", type=int, default=2, help="uvicorn worker processes")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--read-replica",
        default=None,
        metavar="URL",
        help="a hot standby of --db: also measure 8-connection priors reads with it (PRIORDRIVE_DB_READ)",
    )
    args = ap.parse_args()
    if args.read_replica and (args.db is None or is_sqlite(args.db)):
        ap.error("--read-replica needs --db, the PostgreSQL primary that the standby streams from")
    load_avg = [os.getloadavg()]
    tmp = tempfile.mkdtemp(prefix="pd-bench-")
    db = args.db or f"sqlite:///{tmp}/bench.db"
    rng = np.random.default_rng(args.seed)

    try:
        upgrade_schema(db)
    except Exception as e:  # an unreachable server or a missing database: one line, not a traceback
        ap.error(f"--db: cannot open {db}: {str(e).splitlines()[0]}")
    engine = make_engine(db)
    store = Store(engine.dialect.name)
    tag = f"b{int(time.time())}"
    t0 = time.perf_counter()
    records, side = synthetic_elements(args.elements, rng)
    gen_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    with unit_of_work(engine, write=True) as conn:
        result = store.maps.import_map(conn, f"bench-{args.elements}", "hd", f"seed{args.seed}", records)
        key, _ = create_key(store, conn, Role.RESEARCHER, None)
        vkey, _ = create_key(store, conn, Role.VEHICLE, "bench")
    load_s = time.perf_counter() - t0
    with engine.connect() as c:  # earlier runs' uploads near a query would add local maps to its answer
        uploads_at_start = int(c.exec_driver_sql("SELECT count(*) FROM uploads").scalar_one())
    if not is_sqlite(db):
        with engine.connect() as c:
            c.exec_driver_sql("ANALYZE")
            c.commit()
    engine.dispose()
    del records

    port = free_port()
    base = f"http://127.0.0.1:{port}"
    server = start_server(db, port, args.workers, {})
    replica: dict[str, object] = {}

    def with_replica(measure_8: object) -> None:
        """The same 8-connection phase with reads on the standby (a fresh server with PRIORDRIVE_DB_READ)."""
        nonlocal server
        replay_s = wait_replayed(db, args.read_replica)
        stop_server(server)
        server = start_server(db, port, args.workers, {"PRIORDRIVE_DB_READ": args.read_replica})
        before = replica_states(base)
        if before != ["ok"]:
            raise RuntimeError(f"the standby is not serving reads: {before}")
        measure_8(2.0)  # type: ignore[operator]  # warm-up: the new workers' pools and caches
        p50, p99, rps = measure_8(args.seconds)  # type: ignore[operator]
        replica.update(replay_wait_s=round(replay_s, 1), p50_ms_8=round(p50, 2), p99_ms_8=round(p99, 2),
                       rps_8=round(rps, 1), states_before=before, states_after=replica_states(base))  # fmt: skip
        stop_server(server)
        server = start_server(db, port, args.workers, {})
        # The primary alone once more, after: on a shared machine the load drifts, so the standby phase is
        # bracketed by two primary phases and compared with their mean.
        measure_8(2.0)  # type: ignore[operator]
        replica["rps_8_primary_after"] = round(measure_8(args.seconds)[2], 1)  # type: ignore[operator]

    try:
        lat1, rps1, per_resp = sequential(base, key, side, args.queries, rng)
        if shutil.which("wrk"):
            generator = "wrk"
            qfile, bfile = Path(tmp) / "queries.txt", Path(tmp) / "bodies.jsonl"
            qfile.write_text("\n".join("/v1/priors?" + urlencode(query_params(rng, side)) for _ in range(5000)))
            bodies = upload_bodies(500, args.per_upload, side, rng, "__ID__")
            bfile.write_bytes(b"\n".join(orjson.dumps({**b, "upload_id": "__ID__"}) for b in bodies))
            (Path(tmp) / "q.lua").write_text(_WRK_QUERY)
            (Path(tmp) / "u.lua").write_text(_WRK_UPLOAD)
            w1 = run_wrk(base, str(Path(tmp) / "q.lua"), {"PD_QUERIES": str(qfile), "PD_KEY": key}, 1, args.seconds)
            w8 = run_wrk(base, str(Path(tmp) / "q.lua"), {"PD_QUERIES": str(qfile), "PD_KEY": key}, 8, args.seconds)
            cpu0 = (tree_cpu_s(server.proc.pid), postgres_cpu_s())
            wu = run_wrk(
                base,
                str(Path(tmp) / "u.lua"),
                {"PD_BODIES": str(bfile), "PD_KEY": vkey, "PD_TAG": tag},
                8,
                args.seconds,
            )
            cpu1 = (tree_cpu_s(server.proc.pid), postgres_cpu_s())
            p50_1, p99_1, rps1 = w1["p50_ms"], w1["p99_ms"], w1["rps"]
            lat8_p50, lat8_p99, rps8 = w8["p50_ms"], w8["p99_ms"], w8["rps"]
            if args.read_replica:

                def wrk_8(seconds: float) -> tuple[float, float, float]:
                    w = run_wrk(base, str(Path(tmp) / "q.lua"), {"PD_QUERIES": str(qfile), "PD_KEY": key}, 8, seconds)
                    return w["p50_ms"], w["p99_ms"], w["rps"]

                with_replica(wrk_8)
            uploads_per_s = wu["rps"]
        else:
            generator = "httpx"
            p50_1, p99_1 = percentile(lat1, 50), percentile(lat1, 99)
            lat8, rps8 = asyncio.run(concurrent(base, key, side, 8, args.seconds, args.seed + 1))
            lat8_p50, lat8_p99 = percentile(lat8, 50), percentile(lat8, 99)
            if args.read_replica:

                def httpx_8(seconds: float) -> tuple[float, float, float]:
                    lat, rps = asyncio.run(concurrent(base, key, side, 8, seconds, args.seed + 1))
                    return percentile(lat, 50), percentile(lat, 99), rps

                with_replica(httpx_8)
            bodies = upload_bodies(args.uploads, args.per_upload, side, rng, tag)
            cpu0 = (tree_cpu_s(server.proc.pid), postgres_cpu_s())
            uploads_per_s = args.uploads / asyncio.run(ingest(base, vkey, bodies, 8))
            cpu1 = (tree_cpu_s(server.proc.pid), postgres_cpu_s())
    finally:
        stop_server(server)
    load_avg.append(os.getloadavg())
    ingest_eps = uploads_per_s * args.per_upload
    n_up = uploads_per_s * args.seconds if generator == "wrk" else float(args.uploads)
    # Where an upload's CPU goes: the service (all workers) and a local PostgreSQL (0 for SQLite or a remote one).
    server_ms, db_ms = ((cpu1[k] - cpu0[k]) * 1000 / max(n_up, 1) for k in (0, 1))
    backend = "sqlite" if is_sqlite(db) else "postgis"
    figures = {
        "backend": backend, "elements": args.elements, "status": result.status, "load_s": round(load_s, 1),
        "generate_s": round(gen_s, 1), "uploads_at_start": uploads_at_start, "hd_elements_per_response": per_resp,
        "p50_ms": round(p50_1, 2), "p99_ms": round(p99_1, 2), "rps_1": round(rps1, 1),
        "p50_ms_8": round(lat8_p50, 2), "p99_ms_8": round(lat8_p99, 2), "rps_8": round(rps8, 1),
        "ingest_elements_per_s": round(ingest_eps), "ingest_uploads_per_s": round(uploads_per_s, 1),
        "server_cpu_ms_per_upload": round(server_ms, 2), "db_cpu_ms_per_upload": round(db_ms, 2),
        "workers": args.workers, "load_generator": generator,
        "load_avg_1m_start_end": [round(load_avg[0][0], 2), round(load_avg[-1][0], 2)],
    }  # fmt: skip
    if replica:
        figures["replica"] = replica
        primary_rps = (rps8 + float(replica["rps_8_primary_after"])) / 2  # type: ignore[arg-type]
        figures["rps_8_ratio_replica_vs_primary"] = round(float(replica["rps_8"]) / primary_rps, 3)  # type: ignore[arg-type]
    rows = [
        ("backend / elements", f"{backend} / {args.elements:,} ({result.status}, load {load_s:.1f} s)"),
        ("load generator", f"{generator} (1-conn sequential check with httpx: {percentile(lat1, 50):.2f} ms p50)"),
        ("hd elements per response", f"{per_resp}"),
        ("uploads in the store at start", f"{uploads_at_start:,} (each run's upload ids are new)"),
        ("GET /v1/priors 1 conn  p50 / p99", f"{figures['p50_ms']} ms / {figures['p99_ms']} ms"),
        ("GET /v1/priors 1 conn  throughput", f"{figures['rps_1']} req/s"),
        ("GET /v1/priors 8 conns p50 / p99", f"{figures['p50_ms_8']} ms / {figures['p99_ms_8']} ms"),
        ("GET /v1/priors 8 conns throughput", f"{figures['rps_8']} req/s"),
        ("POST /v1/uploads 8 conns ingest", f"{figures['ingest_elements_per_s']:,} elements/s "
                                            f"({figures['ingest_uploads_per_s']} uploads/s x {args.per_upload})"),
        ("CPU per upload: service / PostgreSQL", f"{figures['server_cpu_ms_per_upload']} ms / "
                                                 f"{figures['db_cpu_ms_per_upload']} ms"),
    ]  # fmt: skip
    if replica:
        rows += [
            ("GET /v1/priors 8 conns, standby  p50 / p99", f"{replica['p50_ms_8']} ms / {replica['p99_ms_8']} ms"),
            ("GET /v1/priors 8 conns, standby  throughput", f"{replica['rps_8']} req/s "
             f"(x{figures['rps_8_ratio_replica_vs_primary']} of the primary alone; standby state "
             f"{replica['states_before']} -> {replica['states_after']})"),
            ("GET /v1/priors 8 conns, primary alone again", f"{replica['rps_8_primary_after']} req/s "
             "(the ratio uses the mean of both primary-alone phases)"),
        ]  # fmt: skip
    rows.append(("load average (1 min) at start / end", f"{load_avg[0][0]:.2f} / {load_avg[-1][0]:.2f} "
                                                         f"on {os.cpu_count()} cores"))  # fmt: skip
    width = max(len(a) for a, _ in rows)
    print(f"{'measure'.ljust(width)}  value")
    print(f"{'-' * width}  {'-' * 40}")
    for a, b in rows:
        print(f"{a.ljust(width)}  {b}")
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
