"""Batch jobs (service/jobs/): POST /v1/jobs -> the runner on a local Ray -> optimized maps served by GET /v1/priors;
cancel, duplicate keys, bad input, a killed runner resumed.

Real server (``live_committed``: committed transactions, as Ray's worker processes see them), both backends, the
shipped ``priordrive`` weights on frames of the small PriorBench build; one local Ray for the session.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from sqlalchemy import text

from model.geometry import GeoPose
from model.priorbench.loader import BenchReader
from service.auth.keys import Role
from service.inference.schemas import sweep_to_arrow
from service.jobs.runner import ensure_ray
from service.settings import Settings
from service.store import unit_of_work
from service.store.geometry import encode_multiline
from tests.conftest import REPO, Live
from tests.geodesy import lonlat_line, lonlat_to_ego
from tests.helpers import upload_body
from tests.jobs_helpers import HONEST, PLACE, client_as, runner_for

ARROW = {"content-type": "application/vnd.apache.arrow.stream"}
FRAMES = 4


@pytest.fixture(scope="session")
def ray_local() -> Iterator[None]:
    import ray

    ensure_ray(Settings(ray_num_cpus=2))
    yield
    ray.shutdown()


def _frames(bench: Path) -> tuple[BenchReader, list[int]]:
    r = BenchReader(bench)
    return r, [int(i) for i in r.frame_ids("test")[:FRAMES]]


def _bbox_around(poses: list[GeoPose], pad: float = 0.002) -> list[float]:
    return [min(p.lon for p in poses) - pad, min(p.lat for p in poses) - pad,
            max(p.lon for p in poses) + pad, max(p.lat for p in poses) + pad]  # fmt: skip


def _store_frames(live: Live, bench: Path) -> tuple[list[GeoPose], str]:
    """FRAMES test frames predicted and stored (upload + sweep) by three vehicles, each on its own trip."""
    r, ids = _frames(bench)
    keys = {v: live.new_key(Role.VEHICLE, f"fleet{v}") for v in range(3)}
    poses, model = [], ""
    t0 = datetime(2026, 12, 12, 10, 0, tzinfo=UTC)
    for n, fid in enumerate(ids):
        f = r.frame(fid)
        v = n % 3
        opts = {"pose": {"lat": f.pose.lat, "lon": f.pose.lon, "yaw": f.pose.yaw}, "store": True,
                "upload_id": f"u{n}", "trip_id": f"trip{v}", "timestamp": (t0 + timedelta(seconds=n)).isoformat()}  # fmt: skip
        with client_as(live, keys[v]) as c:
            res = c.post("/v1/predict", content=sweep_to_arrow(f.sweep, opts), headers=ARROW)
        assert res.status_code == 200, res.text
        poses.append(f.pose)
        model = res.json()["model"]
    return poses, model


def _map_counts(live: Live, job_id: int) -> dict[int, int]:
    with unit_of_work(live.backend.engine) as c:
        return live.backend.store.jobs.upload_map_counts(c, job_id)


def test_reencode_lifecycle_and_optimized_maps_served(live_committed: Live, small_bench: Path, ray_local: None) -> None:
    live = live_committed
    poses, model = _store_frames(live, small_bench)
    body = {"kind": "reencode", "bbox": _bbox_around(poses), "model": "priordrive"}
    with live.client("ops") as ops:
        first = ops.post("/v1/jobs", json=body)
        assert first.status_code == 201, first.text
        job = first.json()
        assert job["state"] == "pending" and job["items_total"] is None and job["spec"]["model"] == "priordrive"
        again = ops.post("/v1/jobs", json=body)  # the same job: the first one
        assert again.status_code == 200 and again.json()["id"] == job["id"]
        assert runner_for(live).run_pending() == [job["id"]]
        done = ops.get(f"/v1/jobs/{job['id']}").json()
        assert done["state"] == "done" and done["items_total"] == done["items_done"] == FRAMES, done
        assert done["items_failed"] == 0 and done["timings"]["run_s"] > 0 and done["timings"]["item_s_mean"] > 0
        assert ops.get("/v1/jobs").json()["jobs"][0]["id"] == job["id"]
        assert ops.post("/v1/jobs", json=body).json()["state"] == "done"  # still the first job, not a rerun
        assert set(_map_counts(live, job["id"]).values()) == {1}
        # GET /v1/priors serves each upload's newest map and says which: version 1, made by the served model
        p = poses[0]
        res = ops.get("/v1/priors", params={"lat": p.lat, "lon": p.lon, "yaw": p.yaw, "layers": "local"}).json()
        local = res["layers"]["local"]
        assert local and all(m["version"] == 1 and m["producer"] == model for m in local), local
        assert all(m["model"] == model for m in local)  # the raw upload's model stays
        # and GET /v1/elements lists those maps (map=newest): version 1 of every upload, by the job's model
        box = ",".join(map(str, body["bbox"]))
        feats = ops.get("/v1/elements", params={"bbox": box, "layer": "local", "map": "newest", "limit": 10000}).json()
        assert {f["properties"]["upload_id"] for f in feats["features"]} == {f"u{n}" for n in range(FRAMES)}
        assert all(f["properties"]["version"] == 1 and f["properties"]["producer"] == model
                   and f["properties"]["job_id"] == job["id"] and "@1/" in f["id"] for f in feats["features"])  # fmt: skip
        # a second run (another key) writes version 2 beside it; the raw map stays version 0 underneath
        rerun = ops.post("/v1/jobs", json={**body, "key": "lap-2"}).json()
        assert rerun["id"] != job["id"]
        clash = ops.post("/v1/jobs", json={**body, "key": "lap-2", "since": "2026-01-01T00:00:00Z"})
        assert clash.status_code == 409 and clash.json()["errors"][0]["field"] == "/key"
        runner_for(live, use_ray=False).run_pending()
        res = ops.get("/v1/priors", params={"lat": p.lat, "lon": p.lon, "yaw": p.yaw, "layers": "local"}).json()
        assert {m["version"] for m in res["layers"]["local"]} == {2}
    with unit_of_work(live.backend.engine) as c:
        n_raw = c.execute(text("SELECT COUNT(*) FROM uploads")).scalar_one()
        n_opt = c.execute(text("SELECT COUNT(*) FROM upload_maps")).scalar_one()
    assert (n_raw, n_opt) == (FRAMES, 2 * FRAMES)


def test_cancel_and_bad_input(live_committed: Live) -> None:
    live = live_committed
    box = [9.5, 47.1, 9.51, 47.11]
    bad: list[tuple[dict[str, Any], int, str]] = [
        ({"kind": "shred", "bbox": box}, 422, "/kind"),
        ({"kind": "reencode", "bbox": [9.5, 47.1, 9.4, 47.2]}, 422, "/bbox"),
        ({"kind": "reencode", "bbox": [9.5, 47.1, 9.6]}, 422, "/bbox"),
        ({"kind": "reencode"}, 422, "/bbox"),
        ({"kind": "reencode", "bbox": [0, 0, 10, 10]}, 422, "/bbox"),  # larger than a region may be
        ({"kind": "reencode", "bbox": box, "model": "nope"}, 422, "/model"),
        ({"kind": "reencode", "tiles": ["1/5/0"]}, 422, "/tiles/0"),
        ({"kind": "consolidate", "bbox": box, "model": "priordrive"}, 422, "/model"),
        ({"kind": "reencode", "bbox": box, "colour": "red"}, 422, "/colour"),
    ]
    with live.client("ops") as ops, live.client("vehicle") as veh:
        for body, status, field in bad:
            r = ops.post("/v1/jobs", json=body)
            assert r.status_code == status and r.headers["content-type"] == "application/problem+json", (body, r.text)
            assert r.json()["errors"][0]["field"] == field, (body, r.json())
        assert veh.post("/v1/jobs", json={"kind": "consolidate", "bbox": box}).status_code == 403
        assert ops.get("/v1/jobs/999").status_code == 404 and ops.delete("/v1/jobs/999").status_code == 404
        job = ops.post("/v1/jobs", json={"kind": "reencode", "tiles": ["18/137000/91000"]}).json()
        gone = ops.delete(f"/v1/jobs/{job['id']}")
        assert gone.status_code == 200 and gone.json()["state"] == "cancelled"
        again = ops.delete(f"/v1/jobs/{job['id']}")
        assert again.status_code == 409 and again.json()["errors"][0]["field"] == "job_id"
        assert runner_for(live, use_ray=False).run_pending() == []  # nothing to run: it was cancelled
        assert ops.get("/v1/jobs", params={"state": "cancelled"}).json()["jobs"][0]["id"] == job["id"]


def test_killed_runner_resumes_without_redoing_items(live_committed: Live, small_bench: Path, ray_local: None) -> None:
    """``priordrive jobs run`` SIGKILLed mid-job; a runner taking over the orphaned job writes only the rest."""
    live = live_committed
    poses, _ = _store_frames(live, small_bench)
    with live.client("ops") as ops:
        job = ops.post("/v1/jobs", json={"kind": "reencode", "bbox": _bbox_around(poses)}).json()
    env = {**os.environ, "PRIORDRIVE_JOBS_CHUNK": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "cli", "jobs", "run", "--no-ray", "--db", live.backend.url],
                            cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)  # fmt: skip
    deadline = time.monotonic() + 120
    try:
        while not _map_counts(live, job["id"]):
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            assert time.monotonic() < deadline, "the runner wrote nothing in 120 s"
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
    written = _map_counts(live, job["id"])
    assert 0 < len(written) < FRAMES, written  # killed mid-way
    with live.client("ops") as ops:
        orphan = ops.get(f"/v1/jobs/{job['id']}").json()
        assert orphan["state"] == "running" and orphan["items_done"] == len(written)
        # not taken over while its heartbeat is fresh; taken over once stale (here: at once)
        assert runner_for(live).run_pending() == []
        assert runner_for(live).run_pending(stale_s=0) == [job["id"]]
        done = ops.get(f"/v1/jobs/{job['id']}").json()
    assert done["state"] == "done" and done["items_done"] == done["items_total"] == FRAMES
    counts = _map_counts(live, job["id"])
    assert len(counts) == FRAMES and set(counts.values()) == {1}  # none twice, none missing


def test_the_servers_runner_thread_runs_submitted_jobs(live_committed: Live) -> None:
    """With ``jobs_runner`` (what ``priordrive serve`` turns on) a job finishes without any CLI."""
    from service.app import create_app
    from tests.conftest import free_port
    from tests.servers import serve_in_thread

    live = live_committed
    app = create_app(Settings(db=live.backend.url, jobs_runner=True, jobs_poll_s=0.2))
    with serve_in_thread(app, free_port()) as url, httpx.Client(base_url=url, timeout=30,
                                                               headers={"Authorization": f"Bearer {live.keys['ops']}"}) as ops:  # fmt: skip
        job = ops.post("/v1/jobs", json={"kind": "consolidate", "bbox": [9.5, 47.1, 9.51, 47.11]}).json()
        deadline = time.monotonic() + 30
        while (state := ops.get(f"/v1/jobs/{job['id']}").json())["state"] != "done":
            assert state["state"] in ("pending", "running") and time.monotonic() < deadline, state
            time.sleep(0.1)
    assert state["items_done"] == state["items_total"] == 1 and state["timings"]["finished_at"]


def test_cli_list_show_and_clear_errors(tmp_path: Path) -> None:
    from tests.cli_checks import assert_clear_error

    db = f"sqlite:///{tmp_path / 'jobs.db'}"
    run = [sys.executable, "-m", "cli", "jobs"]
    listed = subprocess.run([*run, "list", "--db", db], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert listed.returncode == 0 and "kind" in listed.stdout, listed.stderr
    none = subprocess.run([*run, "run", "--no-ray", "--db", db], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert none.returncode == 0 and "no runnable job" in none.stderr
    missing = subprocess.run([*run, "show", "999", "--db", db], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert missing.returncode == 2
    assert_clear_error(missing, "no job 999")


def _elements(c: httpx.Client, **params: Any) -> list[dict[str, Any]]:
    """Every feature of a GET /v1/elements listing, paged one feature at a time (the cursor under test too)."""
    feats: list[dict[str, Any]] = []
    cursor = None
    while True:
        r = c.get("/v1/elements", params={**params, "limit": 1, **({"cursor": cursor} if cursor else {})})
        assert r.status_code == 200, r.text
        feats += r.json()["features"]
        if not (cursor := r.json().get("next")):
            return feats


def test_elements_list_raw_newest_and_every_optimized_map(live: Live) -> None:
    """GET /v1/elements ``map=``: raw (the default: as uploaded, each saying its newest version), newest (what
    GET /v1/priors serves) and optimized (every version a job wrote, with producer and job)."""
    pose = GeoPose(PLACE["lat"], PLACE["lon"], PLACE["yaw"])
    # three vehicles at one place (GET /v1/priors serves one map per vehicle): A one divider, B no optimized
    # map, E an empty raw map
    owners = {"A": "veh42", "B": "veh7", "E": "veh9"}
    keys = {"veh42": live.keys["vehicle"], "veh7": live.keys["vehicle2"], "veh9": live.new_key(Role.VEHICLE, "veh9")}
    for uid, els in (("A", HONEST[:1]), ("B", HONEST[1:]), ("E", [])):
        body = upload_body(upload_id=uid, vehicle_id=owners[uid], trip_id=f"t{uid}", elements=els,
                           lat=pose.lat, lon=pose.lon, yaw=pose.yaw)  # fmt: skip
        with client_as(live, keys[owners[uid]]) as veh:
            assert veh.post("/v1/uploads", json=body).status_code == 201
    with live.client("ops") as ops:  # two runs: versions 1 and 2
        jobs = {v: ops.post("/v1/jobs", json={"kind": "reencode", "bbox": _bbox_around([pose]), "key": f"run{v}"}).json()["id"]
                for v in (1, 2)}  # fmt: skip
    job = {"id": jobs[2]}
    lines = {1: [[[-20.0, -1.0], [20.0, -1.0]]], 2: [[[-20.0, -1.5], [20.0, -1.5]], [[-25.0, 6.0], [25.0, 6.0]]]}
    with live.tx() as c:
        pk = {u: live.backend.store.uploads.get_upload(c, v, u).pk for u, v in owners.items()}  # type: ignore[union-attr]
        for version, ls in lines.items():
            wkb, _ = encode_multiline([lonlat_line(pose.lat, pose.lon, pose.yaw, ego) for ego in ls])
            classes = ["divider", "boundary"][: len(ls)]
            n = live.backend.store.jobs.put_upload_map(c, pk["A"], f"priordrive@v{version}", jobs[version], wkb, classes,
                                                       [0.5] * len(ls))  # fmt: skip
            assert n == version
        wkb, _ = encode_multiline([lonlat_line(pose.lat, pose.lon, pose.yaw, [[-29.0, 12.0], [-27.0, 12.0]])])
        live.backend.store.jobs.put_upload_map(c, pk["E"], "priordrive@v1", jobs[1], wkb, ["divider"], [0.7])
    bbox = ",".join(map(str, _bbox_around([pose])))

    def props(f: dict[str, Any]) -> tuple[Any, ...]:
        p = f["properties"]
        return f["id"], p["version"], p["producer"], p["latest_version"], p.get("job_id"), p["class"]

    with live.client("researcher") as res:
        raw = [props(f) for f in _elements(res, bbox=bbox, layer="local")]
        assert raw == [("A/0", 0, "priordrive-lidar-v1", 2, None, "divider"),
                       ("B/0", 0, "priordrive-lidar-v1", 0, None, "boundary")]  # fmt: skip
        assert [f["id"] for f in _elements(res, bbox=bbox)] == ["A/0", "B/0"]  # the default is raw, as before
        newest = _elements(res, bbox=bbox, layer="local", map="newest")
        assert [props(f) for f in newest] == [
            ("A@2/0", 2, "priordrive@v2", 2, job["id"], "divider"), ("A@2/1", 2, "priordrive@v2", 2, job["id"], "boundary"),
            ("B/0", 0, "priordrive-lidar-v1", 0, None, "boundary"), ("E@1/0", 1, "priordrive@v1", 1, jobs[1], "divider"),
        ]  # fmt: skip
        # the optimized geometry, not the raw one: A's newest divider lies 1.5 m right of the pose's x axis
        ego_y = lonlat_to_ego(pose.lat, pose.lon, pose.yaw, *np.array(newest[0]["geometry"]["coordinates"]).T)[1]
        assert np.allclose(ego_y, -1.5, atol=1e-3)
        every = [props(f) for f in _elements(res, bbox=bbox, layer="local", map="optimized")]
        assert [f[:3] for f in every] == [("A@1/0", 1, "priordrive@v1"), ("A@2/0", 2, "priordrive@v2"),
                                          ("A@2/1", 2, "priordrive@v2"), ("E@1/0", 1, "priordrive@v1")]  # fmt: skip
        # GET /v1/priors serves the same newest maps
        pri = res.get("/v1/priors", params={**PLACE, "layers": "local"}).json()["layers"]["local"]
        assert sorted((m["upload_id"], m["version"], m["producer"]) for m in pri) == [
            ("A", 2, "priordrive@v2"), ("B", 0, "priordrive-lidar-v1"), ("E", 1, "priordrive@v1")]  # fmt: skip
        # a bbox that meets only E's optimized element (12 m left, 28 m behind) lists only it
        lo, la = lonlat_line(pose.lat, pose.lon, pose.yaw, [[-28.0, 12.0]])[0]
        tight = f"{lo - 1e-6},{la - 1e-6},{lo + 1e-6},{la + 1e-6}"
        assert [f["id"] for f in _elements(res, bbox=tight, map="newest")] == ["E@1/0"]
        assert _elements(res, bbox=tight) == []  # E's raw map is empty
        bad = res.get("/v1/elements", params={"bbox": bbox, "map": "best"})
        assert bad.status_code == 422 and bad.json()["errors"][0]["field"] == "map"
        page = res.get("/v1/elements", params={"bbox": bbox, "layer": "local", "map": "optimized", "limit": 1}).json()
        mixed = res.get("/v1/elements", params={"bbox": bbox, "cursor": page["next"]})  # a map=optimized cursor
        assert mixed.status_code == 400 and mixed.json()["errors"][0]["field"] == "cursor"


def test_reencode_since_takes_only_frames_from_then_on(live_committed: Live) -> None:
    """``since``: only uploads whose frame time is at or after it are planned and re-encoded (in process: the
    runner's plan is what is under test); bad values are 422 at ``/since``, nothing stored."""
    live = live_committed
    t0 = datetime(2026, 12, 12, 10, 0, tzinfo=UTC)
    rng = np.random.default_rng(18)
    sweep = np.concatenate([rng.uniform(-30, 30, (2000, 2)), rng.uniform(-0.2, 0.3, (2000, 1)),
                            rng.uniform(0, 1, (2000, 1))], axis=1).astype(np.float32)  # fmt: skip
    with live.client() as veh:
        for n in range(3):  # frames at t0, t0 + 1 min, t0 + 2 min
            body = upload_body(upload_id=f"s{n}", trip_id=f"ts{n}", timestamp=(t0 + timedelta(minutes=n)).isoformat(),
                               lat=PLACE["lat"], lon=PLACE["lon"], yaw=PLACE["yaw"])  # fmt: skip
            assert veh.post("/v1/uploads", json=body).status_code == 201
            put = veh.put(f"/v1/uploads/s{n}/sweep", content=sweep_to_arrow(sweep, {}), headers=ARROW)
            assert put.status_code == 201, put.text
    box = _bbox_around([GeoPose(PLACE["lat"], PLACE["lon"], PLACE["yaw"])])
    with live.client("ops") as ops:
        for since in ("2026-12-12", "soon", 1765533600, "2026-12-12T10:01:00", "0001-01-01T00:00:00+01:00"):
            r = ops.post("/v1/jobs", json={"kind": "reencode", "bbox": box, "since": since})
            assert r.status_code == 422 and r.headers["content-type"] == "application/problem+json", (since, r.text)
            assert r.json()["errors"][0]["field"] == "/since", (since, r.json())
        r = ops.post("/v1/jobs", json={"kind": "consolidate", "bbox": box, "since": "2026-12-12T10:01:00Z"})
        assert r.status_code == 422 and r.json()["errors"][0]["field"] == "/since"
        assert ops.get("/v1/jobs").json()["jobs"] == []  # none of them was stored
        # 10:01 in UTC+01:00 is 09:01 UTC, before every frame; 11:01+01:00 = 10:01 UTC, the second frame's time
        every = ops.post("/v1/jobs", json={"kind": "reencode", "bbox": box, "since": "2026-12-12T10:01:00+01:00"})
        later = ops.post("/v1/jobs", json={"kind": "reencode", "bbox": box, "since": "2026-12-12T11:01:00+01:00"})
        assert every.status_code == later.status_code == 201, (every.text, later.text)
        assert later.json()["spec"]["since"] == "2026-12-12T10:01:00+00:00"  # kept in UTC
        ran = runner_for(live, use_ray=False).run_pending()
        assert sorted(ran) == sorted([every.json()["id"], later.json()["id"]])
        done = {j: ops.get(f"/v1/jobs/{j}").json() for j in ran}
    assert done[every.json()["id"]]["items_total"] == done[every.json()["id"]]["items_done"] == 3
    assert done[later.json()["id"]]["items_total"] == done[later.json()["id"]]["items_done"] == 2
    with unit_of_work(live.backend.engine) as c:
        mapped = c.execute(text("SELECT u.upload_id FROM upload_maps m JOIN uploads u ON u.id = m.upload_pk "
                                "WHERE m.job_id = :j ORDER BY u.upload_id"), {"j": later.json()["id"]}).scalars().all()  # fmt: skip
    assert mapped == ["s1", "s2"]  # s0 (10:00) is older than since (10:01): not re-encoded


def _runners_of(live: Live) -> dict[int, str]:
    with unit_of_work(live.backend.engine) as c:
        return {int(r.id): str(r.runner) for r in c.execute(text("SELECT id, runner FROM jobs ORDER BY id"))}


def _consolidate_and_wait(ops: httpx.Client, n: int) -> int:
    job = ops.post("/v1/jobs", json={"kind": "consolidate", "bbox": [9.5, 47.1, 9.51, 47.11], "key": f"k{n}"}).json()
    deadline = time.monotonic() + 60
    while (state := ops.get(f"/v1/jobs/{job['id']}").json())["state"] != "done":
        assert state["state"] in ("pending", "running") and time.monotonic() < deadline, state
        time.sleep(0.1)
    return int(job["id"])


def test_runner_threads_sharing_a_lock_file_run_one_at_a_time(live_committed: Live, tmp_path: Path) -> None:
    """``jobs_runner_lock``: of two runner threads (as two workers of one server have), only the holder runs jobs;
    when it stops, the other takes over."""
    from service.jobs.runner import RunnerThread

    live = live_committed
    settings = Settings(db=live.backend.url, jobs_poll_s=0.1, jobs_runner_lock=str(tmp_path / "jobs.lock"))
    first, second = RunnerThread(live.backend.engine, settings), RunnerThread(live.backend.engine, settings)
    first.start()
    second.start()
    try:
        with live.client("ops") as ops:
            ids = [_consolidate_and_wait(ops, n) for n in range(3)]
            assert first.holds_lock != second.holds_lock  # exactly one: whichever polled first
            holder, other = (first, second) if first.holds_lock else (second, first)
            assert {_runners_of(live)[i] for i in ids} == {holder.runner.name}
            holder.stop()
            later = _consolidate_and_wait(ops, 3)
        assert other.holds_lock and _runners_of(live)[later] == other.runner.name
    finally:
        first.stop()
        second.stop()


def test_serve_with_two_workers_runs_jobs_in_one_of_them(live_committed: Live, tmp_path: Path) -> None:
    """``priordrive serve --workers 2``: each worker has a runner thread polling every 0.1 s, but one holds the
    server's lock, so every job is run by the same process (the one local Ray a reencode job would start)."""
    from clients.local_server import serving

    live = live_committed
    env = {**os.environ, "PRIORDRIVE_JOBS_POLL_S": "0.1"}
    env.pop("PRIORDRIVE_JOBS_RUNNER_LOCK", None)
    auth = {"Authorization": f"Bearer {live.keys['ops']}"}
    with (
        serving(["--db", live.backend.url, "--workers", "2"], env=env, log=tmp_path / "serve.err") as server,
        httpx.Client(base_url=server.base, timeout=30, headers=auth) as ops,
    ):
        ids = [_consolidate_and_wait(ops, n) for n in range(4)]
    runners = _runners_of(live)
    assert len({runners[i].split(":")[1] for i in ids}) == 1, runners  # host:pid:id -- one process
    assert int(runners[ids[0]].split(":")[1]) != server.proc.pid  # a worker, not the supervisor


def test_a_local_ray_is_started_whatever_ray_address_says() -> None:
    """Without PRIORDRIVE_RAY_ADDRESS the runner starts its own local Ray (address "local"), even where RAY_ADDRESS
    names another cluster (Ray would try to join it, and refuse ``num_cpus``)."""
    code = ("import ray; from service.jobs.runner import ensure_ray; from service.settings import Settings; "
            "ensure_ray(Settings(ray_num_cpus=1)); print(ray.cluster_resources().get('CPU'))")  # fmt: skip
    env = {**os.environ, "RAY_ADDRESS": "127.0.0.1:9"}  # nothing listens there
    env.pop("PRIORDRIVE_RAY_ADDRESS", None)
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip().splitlines()[-1] == "1.0"
