"""The crowd consensus layer (``consolidate`` jobs): built from honest vehicles' maps, unmoved by a poisoning
vehicle, and fed to a model that takes local maps as its nearest local map (POST /v1/predict ``layers``).

Real server (``live_committed``), both backends, the shipped ``priordrive`` weights.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
import pytest

from model.geometry import GeoPose, ego_to_wgs84
from service.auth.keys import Role
from tests.conftest import Live
from tests.helpers import upload_body
from tests.jobs_helpers import HONEST, PLACE, client_as, runner_for


def _shifted(elements: list[dict[str, Any]], dy: float) -> list[dict[str, Any]]:
    return [{**e, "points": [[x, y + dy] for x, y in e["points"]]} for e in elements]


def _crowd(live: Live, poison: bool) -> list[dict[str, Any]]:
    """Three honest vehicles map PLACE (a little noise each); with ``poison`` a fourth uploads it 100 times,
    shifted 3 m; consolidate; the crowd layer at PLACE."""
    rng = np.random.default_rng(0)
    vehicles = ["h0", "h1", "h2"] + (["evil"] if poison else [])
    t0 = datetime(2026, 12, 12, 10, 0, tzinfo=UTC)
    for v in vehicles:
        key = live.new_key(Role.VEHICLE, v)
        with client_as(live, key) as c:
            for n in range(100 if v == "evil" else 2):
                els = _shifted(HONEST, 3.0) if v == "evil" else [
                    {**e, "points": (np.array(e["points"]) + rng.normal(0, 0.05, (len(e["points"]), 2))).tolist()}
                    for e in HONEST]  # fmt: skip
                body = upload_body(upload_id=f"{v}-{n}", vehicle_id=v, trip_id=f"{v}-t{n}", elements=els,
                                   timestamp=(t0 + timedelta(minutes=n)).isoformat(), **PLACE)  # fmt: skip
                assert c.post("/v1/uploads", json=body).status_code == 201
    lon, lat = ego_to_wgs84(GeoPose(PLACE["lat"], PLACE["lon"], PLACE["yaw"]), [0.0], [0.0])
    box = [float(lon[0]) - 0.001, float(lat[0]) - 0.001, float(lon[0]) + 0.001, float(lat[0]) + 0.001]
    with live.client("ops") as ops:
        job = ops.post("/v1/jobs", json={"kind": "consolidate", "bbox": box}).json()
        assert runner_for(live, use_ray=False).run_pending() == [job["id"]]
        done = ops.get(f"/v1/jobs/{job['id']}").json()
        assert done["state"] == "done" and done["items_done"] == 1, done
        res = ops.get("/v1/priors", params={**PLACE, "layers": "crowd"})
        assert res.status_code == 200, res.text
        geo = ops.get("/v1/elements", params={"bbox": ",".join(map(str, box)), "layer": "crowd"})
        assert geo.status_code == 200 and len(geo.json()["features"]) == 2, geo.text
    return sorted(res.json()["layers"]["crowd"], key=lambda e: e["class"])


def test_crowd_layer_with_and_without_a_poisoning_vehicle(live_committed: Live) -> None:
    live = live_committed
    clean = _crowd(live, poison=False)
    assert [e["class"] for e in clean] == ["boundary", "divider"]
    div = clean[1]
    assert div["source"] == "crowd" and div["attributes"]["vehicles"] == 3 and div["attributes"]["observations"] == 6
    assert abs(div["attributes"]["mean_score"] - 0.9) < 1e-6
    assert div["attributes"]["first_seen"].startswith("2026-12-12T10:00")
    assert np.abs(np.array(div["points"])[:, 1] + 2.0).max() < 0.1  # the fused line where the honest saw it
    live.backend.reset()
    live.with_keys()
    poisoned = _crowd(live, poison=True)
    assert [e["class"] for e in poisoned] == ["boundary", "divider"]
    for a, b in zip(clean, poisoned, strict=True):
        assert np.allclose(np.array(a["points"]), np.array(b["points"]), atol=2e-3), a["class"]  # served to the mm
        assert b["attributes"]["vehicles"] == 3


def test_the_crowd_layer_feeds_the_model_as_its_nearest_local_map(live_committed: Live) -> None:
    """POST /v1/predict ``layers`` with ``crowd``: the crowd layer becomes local map 0 (its mean scores, aged by
    its newest observation), the uploads' maps follow it, and the answer is the in-process model's on that input."""
    from model.conventions import CLASS_IDS, LAYER_IDS, LAYER_LOCAL, NUM_POINTS
    from model.mapper.predictor import FrameInput, Predictor
    from service.errors import InvalidInput
    from service.inference.service import _layers, elements_of
    from service.priors.service import PriorQuery, gather, model_priors
    from service.settings import Limits

    live = live_committed
    crowd = _crowd(live, poison=False)
    predictor = Predictor.load("priordrive")
    now = datetime(2026, 12, 14, 10, 0, tzinfo=UTC)
    sweep = np.random.default_rng(1).uniform(-20, 20, (500, 5)).astype(np.float32)
    sweep[:, 2:] = np.abs(sweep[:, 2:]) / 20
    layers = [*predictor.layers, "crowd"]
    with live.client("researcher") as c:
        body = {"pose": PLACE, "sweep": sweep.tolist(), "layers": layers, "timestamp": now.isoformat()}
        r = c.post("/v1/predict", json=body)
    assert r.status_code == 200, r.text
    counts = r.json()["priors"]["counts"]
    assert counts["crowd"] == len(crowd) == 2 and counts["local"] > 0, counts

    pose = GeoPose(PLACE["lat"], PLACE["lon"], PLACE["yaw"])
    radius = predictor.search_radius_m or Limits().default_search_radius_m
    max_local = predictor.max_local_maps or Limits().default_max_local

    def priors(names: list[str]) -> Any:
        q = PriorQuery(pose, predictor.window, frozenset(names), NUM_POINTS, radius, max_local, None, None)
        with live.tx(write=False) as conn:
            return model_priors(gather(conn, live.backend.store, q, now=now, causal_own_trip=True), q.layers)

    with_crowd, without = priors(layers), priors(list(predictor.layers))
    local = with_crowd.layer == LAYER_IDS[LAYER_LOCAL]
    first = local & (with_crowd.local_index == 0)
    assert sorted(with_crowd.cls[first].tolist()) == sorted(CLASS_IDS[e["class"]] for e in crowd)
    assert sorted(with_crowd.score[first].tolist()) == pytest.approx([0.8, 0.9], abs=1e-5)
    assert with_crowd.age_valid[first].all() and (with_crowd.age_days[first] > 0).all()
    rest = without.layer == LAYER_IDS[LAYER_LOCAL]
    assert np.array_equal(with_crowd.local_index[local & ~first], without.local_index[rest] + 1)
    assert np.array_equal(with_crowd.points[local & ~first], without.points[rest])
    want = predictor.predict([FrameInput(sweep, with_crowd)])[0]
    assert r.json()["elements"] == elements_of(want.labels, want.scores, want.points)

    with pytest.raises(InvalidInput, match="crowd is fed as a local map") as e:
        _layers(Predictor.load("baseline"), ["crowd"], "latest")
    assert e.value.field == "/layers"
