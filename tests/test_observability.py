"""Metrics (GET /metrics, Prometheus text) and request logs, over real HTTP: the in-thread live server on both
backends, and `priordrive serve` subprocesses (2 workers: /metrics sums both; the log lines on stderr)."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families

from clients.local_server import serving
from service.observability.logs import ACCESS_FIELDS, ACCESS_LOGGER
from service.observability.metrics import operation
from tests.conftest import Live, free_port
from tests.helpers import upload_body

Samples = dict[tuple[str, frozenset[tuple[str, str]]], float]


def scrape(client: httpx.Client) -> Samples:
    r = client.get("/metrics")
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("text/plain")
    out: Samples = {}
    for fam in text_string_to_metric_families(r.text):
        for s in fam.samples:
            out[(s.name, frozenset(s.labels.items()))] = s.value
    return out


def sample(samples: Samples, name: str, **labels: str) -> float:
    return samples.get((name, frozenset(labels.items())), 0.0)


def test_metrics_count_requests_sizes_queries_uploads_and_auth_failures(live_committed: Live) -> None:
    # Committed transactions on the app's own engine: its statement timings are what is counted.
    live = live_committed
    ops = live.client("ops")
    before = scrape(ops)
    route = {"method": "GET", "route": "/v1/priors", "status": "200"}
    with live.client("vehicle") as veh:
        for _ in range(3):
            assert veh.get("/v1/priors", params={"lat": 47.14, "lon": 9.52, "yaw": 0.3}).status_code == 200
        body = upload_body(elements=[{"class": "divider", "points": [[5.0, -2.0], [25.0, -2.1]], "score": 0.9},
                                     {"class": "boundary", "points": [[0.0, 5.0], [20.0, 5.0]]}])  # fmt: skip
        raw = json.dumps(body).encode()
        hdr = {"Content-Type": "application/json"}
        assert veh.post("/v1/uploads", content=raw, headers=hdr).status_code == 201
        assert veh.post("/v1/uploads", content=raw, headers=hdr).status_code == 200  # a retry: duplicate
    with live.client(None) as anon:
        assert anon.get("/v1/priors", params={"lat": 47.14, "lon": 9.52, "yaw": 0.3}).status_code == 401
        assert anon.get("/v1/priors", headers={"Authorization": "Bearer pd_nope"},
                        params={"lat": 47.14, "lon": 9.52, "yaw": 0.3}).status_code == 401  # fmt: skip
        assert anon.get("/no/such/page").status_code == 404
    assert live.client("researcher").get("/metrics").status_code == 403  # ops only
    after = scrape(ops)

    def delta(name: str, **labels: str) -> float:
        return sample(after, name, **labels) - sample(before, name, **labels)

    assert delta("priordrive_http_requests_total", **route) == 3
    assert delta("priordrive_http_request_duration_seconds_count", **route) == 3
    assert delta("priordrive_http_request_duration_seconds_sum", **route) > 0
    post = {"method": "POST", "route": "/v1/uploads"}
    assert delta("priordrive_http_requests_total", **post, status="201") == 1
    assert delta("priordrive_http_requests_total", **post, status="200") == 1
    assert delta("priordrive_http_request_size_bytes_sum", **post) == 2 * len(raw)
    assert delta("priordrive_http_response_size_bytes_count", **post, status="201") == 1
    assert delta("priordrive_http_response_size_bytes_sum", **route) > 0
    assert delta("priordrive_uploads_total", outcome="created") == 1
    assert delta("priordrive_uploads_total", outcome="duplicate") == 1
    assert delta("priordrive_elements_ingested_total", layer="local") == 2
    assert delta("priordrive_auth_failures_total", reason="missing_key") == 1
    assert delta("priordrive_auth_failures_total", reason="unknown_or_revoked_key") == 1
    assert delta("priordrive_auth_failures_total", reason="forbidden_role") == 1
    # Unmatched paths share one label; paths never become labels.
    assert delta("priordrive_http_requests_total", method="GET", route="unmatched", status="404") == 1
    assert not any(("/no/such/page" in dict(labels).values()) for _, labels in after)
    # The uploads table was written and read by timed statements.
    table = "uploads_rtree" if live.backend.name == "sqlite" else "uploads"
    assert delta("priordrive_store_query_duration_seconds_count", operation=f"select {table}") >= 3
    assert delta("priordrive_store_query_duration_seconds_count", operation="insert uploads") >= 1


def test_metrics_need_a_key(live: Live) -> None:
    with live.client(None) as anon:
        r = anon.get("/metrics")
    assert r.status_code == 401 and r.headers["content-type"] == "application/problem+json"


def test_request_id_echoed_or_generated(live: Live, caplog: pytest.LogCaptureFixture) -> None:
    key = live.keys["researcher"]
    with caplog.at_level(logging.INFO, logger=ACCESS_LOGGER), live.client("researcher") as c:
        r1 = c.get("/v1/capabilities", headers={"X-Request-ID": "trace-42.a"})
        r2 = c.get("/v1/elements", params={"bbox": "9.5,47.1,9.6,47.2"})
        r3 = c.get("/v1/capabilities", headers={"X-Request-ID": "bad id\twith spaces"})
    assert r1.headers["x-request-id"] == "trace-42.a"
    assert len(r2.headers["x-request-id"]) == 32 and r3.headers["x-request-id"] != "bad id\twith spaces"
    recs = {r.__dict__["request_id"]: r.__dict__ for r in caplog.records if r.name == ACCESS_LOGGER}
    rec = recs[r2.headers["x-request-id"]]
    assert (rec["route"], rec["status"], rec["method"]) == ("/v1/elements", 200, "GET")
    assert rec["principal_id"] is not None and rec["role"] == "researcher"
    assert recs["trace-42.a"]["principal_id"] is None  # public endpoint: no key read
    assert all(key not in str(r.__dict__) for r in caplog.records)


def test_store_operation_labels_are_bounded() -> None:
    assert operation("SELECT e.id FROM elements e JOIN map_versions v ON ...") == "select elements"
    assert operation('INSERT INTO "uploads" (upload_id) VALUES (:a)') == "insert uploads"
    assert operation("BEGIN IMMEDIATE") == "begin -"


# ---- `priordrive serve` subprocesses -----------------------------------------------------------------------------


class Served:
    def __init__(self, proc: subprocess.Popen[Any], base: str, stderr: Path) -> None:
        self.proc, self.base, self.stderr = proc, base, stderr

    def lines(self) -> list[str]:
        return self.stderr.read_text().splitlines()


def _serve(tmp: Path, *args: str, env: dict[str, str] | None = None) -> Iterator[Served]:
    err = tmp / f"serve-{time.monotonic_ns()}.err"
    with serving(args, env={**os.environ, **(env or {})}, log=err) as server:
        yield Served(server.proc, server.base, err)


def _access(lines: list[str]) -> list[dict[str, object]]:
    out = []
    for line in lines:
        if line.startswith("{"):
            doc = json.loads(line)
            if doc.get("logger") == ACCESS_LOGGER:
                out.append(doc)
    return out


@pytest.fixture
def served_two_workers(live_committed: Live, tmp_path: Path) -> Iterator[tuple[Served, Live, Path]]:
    live = live_committed  # keys committed: the served processes have their own connections
    mdir = tmp_path / "metrics"
    mdir.mkdir()
    (mdir / "counter_999999.db").write_bytes(b"stale")  # an earlier run's file: must be removed at start
    yield from ((s, live, mdir) for s in _serve(tmp_path, "--db", live.backend.url, "--workers", "2",
                                                 "--metrics-dir", str(mdir), "--log-format", "json"))  # fmt: skip


def test_two_workers_metrics_sum_and_json_logs(served_two_workers: tuple[Served, Live, Path]) -> None:
    served, live, mdir = served_two_workers
    assert not (mdir / "counter_999999.db").exists()
    key = live.keys["vehicle"]
    params = {"lat": 47.14, "lon": 9.52, "yaw": 0.3}

    def one(i: int) -> str:
        # A new connection each time: the kernel hands connections to either worker.
        r = httpx.get(f"{served.base}/v1/priors", params=params, headers={"Authorization": f"Bearer {key}",
                      "X-Request-ID": f"req-{i}"}, timeout=30)  # fmt: skip
        assert r.status_code == 200 and r.headers["x-request-id"] == f"req-{i}"
        return r.headers["x-request-id"]

    sent = 0
    pids: set[object] = set()
    with ThreadPoolExecutor(8) as pool:
        while sent < 400 and len(pids) < 2:
            list(pool.map(one, range(sent, sent + 40)))
            sent += 40
            time.sleep(0.3)  # the log lines are written after the responses
            pids = {d["pid"] for d in _access(served.lines()) if d["route"] == "/v1/priors"}
    assert len(pids) == 2, "both workers served requests"
    with httpx.Client(base_url=served.base, headers={"Authorization": f"Bearer {live.keys['ops']}"}) as ops:
        got = scrape(ops)
        # Each worker knows only its own requests: the exposition sums both workers' files.
        total = sample(got, "priordrive_http_requests_total", method="GET", route="/v1/priors", status="200")
        assert total == sent
        assert sample(got, "priordrive_http_request_duration_seconds_count", method="GET", route="/v1/priors",
                      status="200") == sent  # fmt: skip
    time.sleep(0.3)
    logs = [d for d in _access(served.lines()) if d["route"] == "/v1/priors"]
    assert len(logs) == sent
    assert {d["request_id"] for d in logs} == {f"req-{i}" for i in range(sent)}
    for d in logs:
        assert set(ACCESS_FIELDS) <= set(d)
        assert d["status"] == 200 and d["method"] == "GET" and isinstance(d["duration_ms"], float)
        assert d["role"] == "vehicle" and isinstance(d["principal_id"], int)
    text = served.stderr.read_text()
    for k in live.keys.values():
        assert k not in text
    assert "Bearer" not in text and "authorization" not in text.lower()


def test_metrics_port_and_text_logs(live_committed: Live, tmp_path: Path) -> None:
    live = live_committed  # keys committed: the served process has its own connections
    mport = free_port()
    for served in _serve(tmp_path, "--db", live.backend.url, "--metrics-port", str(mport), "--log-format", "text"):
        r = httpx.get(f"{served.base}/v1/priors", params={"lat": 47.1, "lon": 9.5, "yaw": 0.0},
                      headers={"Authorization": f"Bearer {live.keys['researcher']}"})  # fmt: skip
        assert r.status_code == 200
        # With a metrics port the API has no /metrics (ops key or not); the port serves them without a key.
        ops = {"Authorization": f"Bearer {live.keys['ops']}"}
        assert httpx.get(f"{served.base}/metrics", headers=ops).status_code == 404
        with httpx.Client(base_url=f"http://127.0.0.1:{mport}") as m:
            got = scrape(m)
        assert sample(got, "priordrive_http_requests_total", method="GET", route="/v1/priors", status="200") == 1
        time.sleep(0.3)
        lines = [ln for ln in served.lines() if "priordrive.access" in ln and "route=/v1/priors" in ln]
        assert len(lines) == 1 and "status=200" in lines[0] and f"request_id={r.headers['x-request-id']}" in lines[0]
        assert live.keys["researcher"] not in served.stderr.read_text()


def test_serve_rejects_a_bad_log_format(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "cli", "serve", "--db", f"sqlite:///{tmp_path / 'x.db'}",
                        "--log-format", "xml"], capture_output=True, text=True, timeout=60)  # fmt: skip
    assert r.returncode == 2 and "--log-format" in r.stderr and "Traceback" not in r.stderr


def test_compose_prometheus_scrapes_the_metrics_port() -> None:
    import yaml

    repo = Path(__file__).resolve().parent.parent
    compose = yaml.safe_load((repo / "docker-compose.yml").read_text())
    svc = compose["services"]
    port = svc["priordrive"]["environment"]["PRIORDRIVE_METRICS_PORT"]
    mount = next(v for v in svc["prometheus"]["volumes"] if v.endswith("/etc/prometheus/prometheus.yml:ro"))
    prom = yaml.safe_load((repo / mount.split(":")[0]).read_text())
    targets = [t for sc in prom["scrape_configs"] for cfg in sc["static_configs"] for t in cfg["targets"]]
    assert targets == [f"priordrive:{port}"]
