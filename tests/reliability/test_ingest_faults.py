"""Ingest under faults (issue 21), both backends, real committed transactions: concurrent clients with retries,
concurrent duplicates and aborted bodies; then a `priordrive serve` subprocess SIGKILLed mid-ingest, restarted,
several times. Afterwards every acknowledged upload is stored exactly once and whole (all its elements), and
nothing unacknowledged is half-stored."""

from __future__ import annotations

import random
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import orjson
from sqlalchemy import text

from service.auth.keys import Role
from tests.conftest import Live
from tests.helpers import upload_body
from tests.reliability.servers import Serve, send_partial

CLIENTS = 8
PER_CLIENT = 25
KILLS = 3


def _body(vid: str, i: int) -> dict[str, Any]:
    n = 1 + i % 5
    els = [{"class": "divider", "points": [[-20.0 + k, -10.0 + j], [10.0 + k, -10.0 + j]], "score": 0.5}
           for j in range(n) for k in (0,)]  # fmt: skip
    return upload_body(f"{vid}-u{i}", vehicle_id=vid, trip_id=f"{vid}-t", lat=47.14 + 1e-4 * i, elements=els,
                       timestamp="2026-12-16T10:00:00Z")  # fmt: skip


def _stored(live: Live) -> dict[tuple[str, str], tuple[int, int]]:
    parts = "ST_NumGeometries(geoms)" if live.backend.name == "postgis" else "json_array_length(classes)"
    with live.tx(write=False) as c:
        rows = c.execute(text(f"SELECT vehicle_id, upload_id, element_count, {parts} AS parts FROM uploads")).all()
    return {(r.vehicle_id, r.upload_id): (int(r.element_count), int(r.parts)) for r in rows}


def _check(live: Live, acked: dict[tuple[str, str], int]) -> dict[tuple[str, str], tuple[int, int]]:
    stored = _stored(live)
    for k, n in acked.items():
        assert stored.get(k) == (n, n), (k, n, stored.get(k))  # found, once (unique key), whole
    assert all(count == parts for count, parts in stored.values())  # nothing half-stored
    return stored


def test_concurrent_uploads_with_retries_duplicates_and_aborted_bodies(live_committed: Live) -> None:
    live = live_committed
    t0 = time.monotonic()
    keys = {f"c{i}": live.new_key(Role.VEHICLE, f"c{i}") for i in range(CLIENTS)}
    acked: dict[tuple[str, str], int] = {}
    lock = threading.Lock()
    sent = [0]

    def client(vid: str) -> None:
        rng = random.Random(vid)
        headers = {"Authorization": f"Bearer {keys[vid]}"}
        with httpx.Client(base_url=live.base_url, headers=headers, timeout=30) as c:
            for i in range(PER_CLIENT):
                body = _body(vid, i)
                raw = orjson.dumps(body)
                if rng.random() < 0.3:  # an aborted body first: nothing of it may be stored
                    send_partial(live.base_url, "/v1/uploads", {**headers, "Content-Type": "application/json"},
                                 raw[: len(raw) // 2], declared=len(raw), close=True)  # fmt: skip
                tries = 2 if rng.random() < 0.5 else 1  # a retry of an acknowledged upload: 200
                for _ in range(tries):
                    while True:
                        r = c.post("/v1/uploads", content=raw, headers={"content-type": "application/json"})
                        with lock:
                            sent[0] += 1
                        if r.status_code != 503:
                            break
                        time.sleep(0.05)
                    assert r.status_code in (200, 201), r.text
                with lock:
                    acked[(vid, body["upload_id"])] = len(body["elements"])

    def duplicate(vid: str, i: int) -> list[int]:
        # The same body from two connections at once: one 201, one 200 (or both after each other).
        raw = orjson.dumps(_body(vid, 1000 + i))
        hdr = {"Authorization": f"Bearer {keys[vid]}", "content-type": "application/json"}
        with ThreadPoolExecutor(2) as ex:
            codes = sorted(ex.map(lambda _: httpx.post(live.base_url + "/v1/uploads", content=raw, headers=hdr,
                                                       timeout=30).status_code, range(2)))  # fmt: skip
        with lock:
            acked[(vid, f"{vid}-u{1000 + i}")] = len(orjson.loads(raw)["elements"])
        return codes

    with ThreadPoolExecutor(CLIENTS + 2) as ex:
        futures = [ex.submit(client, vid) for vid in keys]
        dups = [ex.submit(duplicate, "c0", i) for i in range(10)]
        for f in futures:
            f.result()
        assert all(d.result() == [200, 201] for d in dups)
    stored = _check(live, acked)
    assert len(stored) == len(acked) == CLIENTS * PER_CLIENT + 10
    print(
        f"\nRELIABILITY concurrent [{live.backend.name}]: sent {sent[0] + 20}, acknowledged {len(acked)}, "
        f"found {len(stored)}"
    )
    assert time.monotonic() - t0 < 90


def test_sigkill_of_the_server_mid_ingest(live_committed: Live, tmp_path: Path) -> None:
    live = live_committed
    t0 = time.monotonic()
    vids = [f"k{i}" for i in range(4)]
    keys = {v: live.new_key(Role.VEHICLE, v) for v in vids}
    serve = Serve(live.backend.url, tmp_path)
    acked: dict[tuple[str, str], int] = {}
    unsure: dict[tuple[str, str], dict[str, Any]] = {}
    lock = threading.Lock()
    counter = {v: 0 for v in vids}
    sent = [0]

    def pump(vid: str, stop: threading.Event) -> None:
        with httpx.Client(base_url=serve.base, headers={"Authorization": f"Bearer {keys[vid]}"}, timeout=10) as c:
            while not stop.is_set():
                body = _body(vid, counter[vid])
                counter[vid] += 1
                k = (vid, body["upload_id"])
                try:
                    with lock:
                        sent[0] += 1
                    r = c.post("/v1/uploads", json=body)
                except httpx.HTTPError:
                    with lock:
                        unsure[k] = body  # in flight when the server died: stored whole or not at all
                    return
                with lock:
                    if r.status_code in (200, 201):
                        acked[k] = len(body["elements"])
                    else:
                        unsure[k] = body

    try:
        for _ in range(KILLS):
            serve.start()
            stop = threading.Event()
            threads = [threading.Thread(target=pump, args=(v, stop)) for v in vids]
            for t in threads:
                t.start()
            time.sleep(1.5)
            serve.kill()
            stop.set()
            for t in threads:
                t.join(30)
        serve.start()
        stored = _check(live, acked)
        retried = 0
        for (vid, _uid), body in unsure.items():  # clients retry what was never acknowledged
            r = httpx.post(serve.base + "/v1/uploads", json=body, headers={"Authorization": f"Bearer {keys[vid]}"})
            assert r.status_code in (200, 201), r.text
            acked[(vid, body["upload_id"])] = len(body["elements"])
            retried += 1
    finally:
        serve.stop()
    stored = _check(live, acked)
    assert len(stored) == len(acked)
    print(
        f"\nRELIABILITY kill [{live.backend.name}]: {KILLS} SIGKILLs survived, sent {sent[0]}, acknowledged "
        f"{len(acked) - retried} before the kills (+{retried} retried after), found {len(stored)}"
    )
    assert time.monotonic() - t0 < 120
