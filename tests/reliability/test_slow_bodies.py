"""Partial bodies (issue 21, defect 7): a request that declares a body and sends part of it is answered 408
within timeouts.body_read_s instead of being held; a client that disconnects mid-body is one INFO log line, no
ERROR, no traceback."""

from __future__ import annotations

import logging
import time
from pathlib import Path

import orjson
import pytest

from service.auth.keys import Role, create_key
from service.repositories import Store
from service.settings import Settings, Timeouts
from service.store import make_engine, unit_of_work
from tests.helpers import upload_body
from tests.reliability.servers import send_partial, thread_server

READ_S = 0.5


def _vehicle_key(db: str) -> str:
    engine = make_engine(db)
    with unit_of_work(engine, write=True) as c:
        key = create_key(Store("sqlite"), c, Role.VEHICLE, "veh42")[0]
    engine.dispose()
    return key


def test_partial_body_is_408_within_the_read_timeout(tmp_path: Path) -> None:
    settings = Settings(db=f"sqlite:///{tmp_path / 's.db'}", timeouts=Timeouts(body_read_s=READ_S))
    raw = orjson.dumps(upload_body())
    with thread_server(settings) as base:
        headers = {"Authorization": f"Bearer {_vehicle_key(settings.db)}", "Content-Type": "application/json"}
        t0 = time.monotonic()
        answer = send_partial(base, "/v1/uploads", headers, raw[:20], declared=len(raw), wait_s=5.0)
        took = time.monotonic() - t0
    assert answer.startswith(b"HTTP/1.1 408"), answer[:200]
    assert b"application/problem+json" in answer
    assert READ_S <= took < READ_S + 2.0


def test_client_disconnect_is_one_info_line(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    settings = Settings(db=f"sqlite:///{tmp_path / 's.db'}")
    raw = orjson.dumps(upload_body())
    caplog.set_level(logging.INFO)
    with thread_server(settings) as base:
        headers = {"Authorization": f"Bearer {_vehicle_key(settings.db)}", "Content-Type": "application/json"}
        for _ in range(3):
            send_partial(base, "/v1/uploads", headers, raw[:20], declared=len(raw), close=True)
        time.sleep(1.0)
    gone = [r for r in caplog.records if "disconnected" in r.getMessage()]
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(gone) == 3 and all(r.levelno == logging.INFO and r.exc_info is None for r in gone)
    assert not errors, [r.getMessage() for r in errors]
