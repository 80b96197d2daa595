"""What the batch-job tests share (tests/test_jobs.py, tests/test_crowd.py): a client as a key, a runner over the
live backend, one place and what honest vehicles map there."""

from __future__ import annotations

from typing import Any

import httpx

from service.jobs.runner import Runner
from service.settings import Settings
from tests.conftest import Live


def client_as(live: Live, key: str) -> httpx.Client:
    return httpx.Client(base_url=live.base_url, headers={"Authorization": f"Bearer {key}"}, timeout=60)


def runner_for(live: Live, **kw: Any) -> Runner:
    return Runner(live.backend.engine, Settings(db=live.backend.url, ray_num_cpus=2), **kw)


PLACE = {"lat": 47.14, "lon": 9.52, "yaw": 0.3}
HONEST: list[dict[str, Any]] = [{"class": "divider", "points": [[-20.0, -2.0], [0.0, -2.0], [20.0, -2.0]], "score": 0.9},
          {"class": "boundary", "points": [[-25.0, 6.0], [25.0, 6.0]], "score": 0.8}]  # fmt: skip
