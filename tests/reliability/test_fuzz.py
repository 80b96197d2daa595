"""Schemathesis (4.x) against the live app, both backends, with a key for every role and none: positive and
negative cases of every operation; upload bodies generated for a vehicle key are made valid for it (its
vehicle id, a current timestamp), so the success paths are fuzzed too. No server error, no answer the schema
does not describe (status, media type, body, headers)."""

from __future__ import annotations

import time
from datetime import UTC, datetime
from typing import Any

import httpx
import requests
import schemathesis
from hypothesis import HealthCheck, Phase, given
from hypothesis import settings as hsettings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.core.result import Ok
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from service.inference.sweeps import ARROW_STREAM
from tests.conftest import Live

# Cases per (operation, role, mode): more where the role may act (its success paths), a few where it gets 401/403.
CASES_ALLOWED = 30
CASES_REFUSED = 8
ALLOWED = {"/v1/uploads": {"vehicle", "vehicle2"}, "/v1/priors": {"vehicle", "vehicle2", "researcher", "ops"},
           "/v1/elements": {"researcher", "ops"}, "/v1/maps/import": {"ops"}, "/metrics": {"ops"}}  # fmt: skip
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance,
          response_headers_conformance]  # fmt: skip
ROLES = ("vehicle", "vehicle2", "researcher", "ops", None)
VEHICLE_OF = {"vehicle": "veh42", "vehicle2": "veh7"}


def _valid_for(body: Any, vehicle: str) -> Any:
    if isinstance(body, dict) and "vehicle_id" in body and "timestamp" in body:
        body = {**body, "vehicle_id": vehicle, "timestamp": datetime.now(UTC).isoformat()}
    return body


def _fuzz(op: Any, role: str | None, mode: GenerationMode, live: Live, session: Any, counts: dict[str, Any]) -> None:
    headers = {"Authorization": f"Bearer {live.keys[role]}"} if role else {}

    allowed = ALLOWED.get(op.path, set(ROLES))
    n = CASES_ALLOWED if role in allowed else CASES_REFUSED

    @hsettings(max_examples=n, deadline=None, derandomize=True, database=None,
               phases=[Phase.generate], suppress_health_check=list(HealthCheck))  # fmt: skip
    @given(case=op.as_strategy(generation_mode=mode))
    def run(case: Any) -> None:
        if role in VEHICLE_OF and mode == GenerationMode.POSITIVE and case.body is not None:
            case.body = _valid_for(case.body, VEHICLE_OF[role])
        response = case.call(base_url=live.base_url, session=session, headers=headers, timeout=30)
        counts["cases"] += 1
        counts["by_status"][response.status_code] = counts["by_status"].get(response.status_code, 0) + 1
        case.validate_response(response, checks=CHECKS, headers=headers)

    try:
        run()
    except Unsatisfiable:
        assert mode == GenerationMode.NEGATIVE  # nothing of it can be made invalid (no parameters, no body)


@schemathesis.serializer(ARROW_STREAM)
def _arrow_bytes(ctx: schemathesis.SerializationContext, value: Any) -> bytes:
    """Generated bodies of the Arrow IPC sweep media type go out as raw bytes (any bytes: the server must
    answer a body that is no Arrow stream with a 4xx, never a 5xx)."""
    if isinstance(value, bytes):
        return value
    return value.encode() if isinstance(value, str) else repr(value).encode()


def test_schemathesis_finds_no_server_error_and_no_schema_violation(live: Live) -> None:
    t0 = time.monotonic()
    doc = httpx.get(live.base_url + "/openapi.json").json()
    schema = schemathesis.openapi.from_dict(doc)
    counts: dict[str, Any] = {"cases": 0, "by_status": {}}
    with requests.Session() as session:
        for result in schema.get_all_operations():
            assert isinstance(result, Ok), result
            for role in ROLES:
                for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
                    _fuzz(result.ok(), role, mode, live, session, counts)
    print(
        f"\nRELIABILITY fuzz [{live.backend.name}]: {counts['cases']} cases in {time.monotonic() - t0:.1f} s, "
        f"statuses {dict(sorted(counts['by_status'].items()))}"
    )
    assert counts["by_status"].get(201, 0) > 0  # the success paths were reached
    assert not any(s >= 500 and s != 503 for s in counts["by_status"])
