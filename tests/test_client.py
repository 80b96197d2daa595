"""The httpx client against the live server."""

from __future__ import annotations

import pytest

from clients.prior_client import PriorClient, PriorServiceError
from tests.conftest import Live
from tests.helpers import upload_body


def test_client_round_trip(live: Live) -> None:
    with PriorClient(live.base_url, live.keys["vehicle"]) as c:
        assert c.upload(upload_body())["elements"] == 1
        assert c.upload(upload_body())["upload_id"] == "veh42-trip7-000123"  # idempotent retry
        out = c.priors(47.14, 9.52, 0.3, layers=["local"])
        assert len(out["layers"]["local"]) == 1
        assert c.capabilities()["limits"]["max_points"] >= 20
        with pytest.raises(PriorServiceError) as err:
            c.priors(47.14, 9.52, 0.3, layers="bogus")
        assert err.value.status == 422 and err.value.field == "layers"
    with PriorClient(live.base_url, live.keys["ops"]) as c:
        feats = list(c.elements((9.51, 47.13, 9.53, 47.15), limit=1))
        assert len(feats) == 1 and feats[0]["properties"]["layer"] == "local"
