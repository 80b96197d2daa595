"""The service runs the model: POST /v1/predict and /v1/encode, GET /v1/models, the model registry, and the one
path from prior vectors to the model's input (PriorBench's reader and the service's store give the same bytes).

Real server (both backends), shipped weights, real frames of the small PriorBench build.
"""

from __future__ import annotations

import asyncio
import io
import json
import shutil
import subprocess
import sys
import threading
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from sqlalchemy import Connection

from cli.fleet import import_prior_worlds
from clients.bench import frame_time
from model.conventions import HD_CLASSES, LARGE_WINDOW, LAYER_HD, LAYER_IDS, LAYER_LOCAL, LAYER_SD, NUM_POINTS
from model.mapper.predictor import FrameInput, Predictor, WeightsError
from model.priorbench.config import HDEX_OUTDATED
from model.priorbench.loader import BenchFrame, BenchReader, frame_priors
from model.priorbench.prior_worlds import PriorWorlds, rebuild_prior_worlds
from model.priors.packing import pack_priors
from service.errors import Busy
from service.inference.pool import InferencePool
from service.inference.registry import ModelRegistry
from service.inference.schemas import sweep_to_arrow
from service.inference.service import elements_of
from service.priors.service import PriorQuery, gather, model_priors
from service.settings import Limits, Settings
from service.uploads.schemas import UploadIn
from service.uploads.service import store_upload
from tests.conftest import REPO, Backend, Live

ARROW = {"content-type": "application/vnd.apache.arrow.stream"}


def _ts(t_ns: int) -> datetime:
    return frame_time(t_ns)  # whole microseconds: what the store keeps (and what clients/bench.py sends)


def _trip(trip_id: str) -> str:
    return trip_id.replace("/", ":")  # PriorBench's trip ids as wire ids


def _upload_key_maps(
    conn: Connection, backend: Backend, r: BenchReader, keys: np.ndarray, now: datetime | None = None
) -> None:
    """The maps retrieved for a frame, uploaded as their vehicles would have: at their own pose, trip, time
    (``now``: the clock they are checked against, the newest of them for a replay)."""
    limits = Settings(db=backend.url).limits
    for k in keys:
        pts, lab, sc = r.predicted(int(k))
        pose, t_ns, ti = r.meta(int(k))
        trip = _trip(r.manifest["trips"][ti]["id"])
        # A vehicle per map: PriorBench may retrieve two maps of one trip, the store serves one map per vehicle
        # (the poisoning rule), and this test compares rankings, not that rule. As JSON (the strict models).
        body = UploadIn.model_validate_json(json.dumps({
            "upload_id": f"u{int(k)}", "vehicle_id": f"v-{int(k)}", "trip_id": trip,
            "timestamp": _ts(t_ns).isoformat(), "pose": {"lat": pose.lat, "lon": pose.lon, "yaw": pose.yaw},
            "model": "standin", "elements": [{"class": HD_CLASSES[int(c)], "points": p.astype(np.float64).tolist(),
                                              "score": float(s)} for p, c, s in zip(pts, lab, sc, strict=True)],
        }))  # fmt: skip
        store_upload(conn, backend.store, body, limits, now)


@pytest.fixture(scope="module")
def test_prior_worlds(small_bench: Path) -> list[PriorWorlds]:
    return rebuild_prior_worlds(BenchReader(small_bench).manifest, "test", HDEX_OUTDATED)


def _world_frames(r: BenchReader, world: str, split: str = "test") -> list[int]:
    trips = r.manifest["trips"]
    return [int(i) for i in r.frame_ids(split) if trips[r.meta(int(i))[2]]["world"] == world]


def _times(r: BenchReader, f: BenchFrame) -> np.ndarray:
    return np.array([f.t_ns, *(r.meta(int(k))[1] for k in f.local_keys)], dtype=np.int64)


def _storable(r: BenchReader, f: BenchFrame) -> bool:
    """At least two retrieved maps, all within the store's timestamp age of each other: PriorBench's retrieval
    ranks maps of every trip of a place, and some replayed logs keep GPS-epoch clocks (1980) beside others'."""
    t = _times(r, f)
    return len(f.local_keys) >= 2 and (t.max() - t.min()) / 1e9 < Limits().max_timestamp_age_s


def test_store_and_priorbench_give_the_model_the_same_bytes(
    conn: Connection, backend: Backend, small_bench: Path, test_prior_worlds: list[PriorWorlds]
) -> None:
    """Every layer of a frame: its world's SD and HD-EX ``outdated`` maps imported as ``priordrive fleet`` imports
    them, the frame's retrieved maps uploaded to the store, all fetched through the service's code for the frame's
    pose, packed -> every PriorBatch tensor equal to PriorBench's, bit for bit; and so the model's answers."""
    predictor = Predictor.load("priordrive")
    cfg = predictor.cfg
    r = BenchReader(small_bench)
    layers = (LAYER_SD, LAYER_HD, LAYER_LOCAL)
    checked = {name: 0 for name in layers}
    for pw in test_prior_worlds:
        ids = _world_frames(r, pw.name)
        frames = [f for f in (r.frame(i) for i in ids[:: max(len(ids) // 8, 1)]) if _storable(r, f)][:3]
        assert frames, pw.name
        for f in frames:
            sp = conn.begin_nested()
            import_prior_worlds(conn, backend.store, [pw])
            _upload_key_maps(conn, backend, r, f.local_keys, _ts(int(_times(r, f).max())))
            q = PriorQuery(f.pose, r.window, frozenset(layers), NUM_POINTS, 5.0, 5, _trip(f.trip_id), None)
            g = gather(conn, backend.store, q, now=_ts(f.t_ns))
            sp.rollback()
            assert not g.truncated
            svc, bench = model_priors(g, q.layers), frame_priors(r, f, layers, HDEX_OUTDATED)
            assert [u.upload_id for u, _ in g.picked] == [f"u{int(k)}" for k in f.local_keys]  # the same ranking
            for name in layers:
                checked[name] += int(np.sum(bench.layer == LAYER_IDS[name]))
            a = pack_priors([bench], cfg.uve, cfg.max_prior_vectors)
            b = pack_priors([svc], cfg.uve, cfg.max_prior_vectors)
            for name, t in vars(a).items():
                other = getattr(b, name)
                assert t.dtype == other.dtype and t.shape == other.shape and torch.equal(t, other), (f.frame_id, name)
            pa = predictor.predict([FrameInput(f.sweep, bench)])[0]
            pb = predictor.predict([FrameInput(f.sweep, svc)])[0]
            assert np.array_equal(pa.points, pb.points) and np.array_equal(pa.scores, pb.scores)
    assert all(n > 0 for n in checked.values()), checked  # each layer took part


def _pose(f: Any) -> dict[str, float]:
    return {"lat": f.pose.lat, "lon": f.pose.lon, "yaw": f.pose.yaw}


def test_predict_without_priors_equals_in_process(live: Live, small_bench: Path) -> None:
    r = BenchReader(small_bench)
    f = r.frame(int(r.frame_ids("test")[0]))
    predictor = Predictor.load("priordrive")
    want = predictor.predict([FrameInput(f.sweep, None)])[0]
    with live.client("researcher") as c:
        a = c.post("/v1/predict", json={"pose": _pose(f), "sweep": f.sweep.tolist()})
        b = c.post("/v1/predict", content=sweep_to_arrow(f.sweep, {"pose": _pose(f)}), headers=ARROW)
    assert a.status_code == b.status_code == 200, a.text
    doc = a.json()
    assert doc["elements"] == b.json()["elements"] == elements_of(want.labels, want.scores, want.points)
    assert doc["model"].startswith("priordrive@") and doc["priors"]["counts"] == {"hd": 0, "sd": 0, "local": 0}
    assert set(doc["timing_ms"]) == {"queue", "priors", "inference", "store", "total"} and doc["stored"] is None
    assert 0 < len(doc["elements"]) <= predictor.cfg.topk


def test_store_becomes_a_local_prior_of_another_trip(live: Live, small_bench: Path) -> None:
    r = BenchReader(small_bench)
    f = r.frame(int(r.frame_ids("test")[0]))
    opts = {"pose": _pose(f), "store": True, "upload_id": "pred-1", "trip_id": "tripA",
            "timestamp": "2026-12-12T10:00:00Z"}  # fmt: skip
    with live.client("vehicle") as veh, live.client("vehicle2") as veh2:
        first = veh.post("/v1/predict", content=sweep_to_arrow(f.sweep, opts), headers=ARROW)
        assert first.status_code == 200, first.text
        assert first.json()["stored"] == {"upload_id": "pred-1", "created": True}
        again = veh.post("/v1/predict", content=sweep_to_arrow(f.sweep, opts), headers=ARROW)
        assert again.json()["stored"] == {"upload_id": "pred-1", "created": False}  # idempotent retry
        other = {**opts, "trip_id": "tripB", "upload_id": "pred-2", "timestamp": "2026-12-12T10:05:00Z"}
        clash = veh.post("/v1/predict", content=sweep_to_arrow(f.sweep, {**opts, "trip_id": "tripZ"}), headers=ARROW)
        assert clash.status_code == 409  # same upload id, other content: POST /v1/uploads' rule
        second = veh2.post("/v1/predict", content=sweep_to_arrow(f.sweep, {**other, "store": False}), headers=ARROW)
        assert second.status_code == 200, second.text
        used = second.json()["priors"]
        assert used["counts"]["local"] > 0  # parts clipped to the window
        # another vehicle sees the map under its key's opaque id, the same in both answers; the owner sees its own
        priors = veh2.get("/v1/priors", params={**_pose(f), "layers": "local"}).json()["layers"]["local"]
        assert [m["upload_id"] for m in priors] == used["local_uploads"] and len(priors) == 1
        assert used["local_uploads"] != ["pred-1"] and priors[0]["model"] == first.json()["model"]
        own = veh.get("/v1/priors", params={**_pose(f), "layers": "local", "trip_id": "tripB"}).json()
        assert [m["upload_id"] for m in own["layers"]["local"]] == ["pred-1"]
        # the answer with priors is the in-process Predictor's on the store's priors
        with live.tx(write=False) as conn:
            q = PriorQuery(f.pose, r.window, frozenset({"hd", "sd", "local"}), NUM_POINTS, 5.0, 5, None, None)
            g = gather(conn, live.backend.store, q, now=datetime(2026, 12, 12, 10, 5, tzinfo=UTC))
        fp = model_priors(g, q.layers)
        want = Predictor.load("priordrive").predict([FrameInput(f.sweep, fp)])[0]
        assert second.json()["elements"] == elements_of(want.labels, want.scores, want.points)
        # /v1/encode of the same pose: one [VEC] embedding per fused vector
        enc = veh2.post("/v1/encode", json={"pose": _pose(f)}).json()
        assert enc["vectors"] == min(len(fp), 128) and len(enc["embeddings"][0]) == enc["dim"]


def test_encode_vectors_json_and_npy(live: Live) -> None:
    vecs = [{"class": "divider", "points": [[0, 0], [10, 1]]},
            {"class": "boundary", "points": [[0, 5], [20, 5], [25, 6]], "layer": "sd"}]  # fmt: skip
    predictor = Predictor.load("priordrive")
    with live.client("vehicle") as c:
        js = c.post("/v1/encode", json={"vectors": vecs, "per_point": True})
        npy = c.post("/v1/encode", json={"vectors": vecs, "format": "npy"})
    assert js.status_code == npy.status_code == 200, js.text
    doc = js.json()
    assert doc["index"] == [0, 1] and doc["model"] == predictor.model_id  # hd first: PRIOR_ORDER
    assert np.array(doc["point_embeddings"]).shape == (2, NUM_POINTS, doc["dim"])
    arr = np.load(io.BytesIO(npy.content), allow_pickle=False)
    assert arr.dtype == np.float32 and arr.shape == (2, doc["dim"])
    assert np.allclose(arr, np.array(doc["embeddings"]), atol=1e-6)
    assert npy.headers["x-priordrive-index"] == "0,1"


SWEEP = np.tile(np.array([[5.0, 1.0, -1.5, 0.4]], np.float32), (16, 1))


def _arrow_float64() -> bytes:
    import pyarrow as pa

    schema = pa.schema([(n, pa.float64()) for n in ("x", "y", "z", "intensity")],
                       metadata={b"request": b'{"pose": {"lat": 47.1, "lon": 9.5, "yaw": 0}}'})  # fmt: skip
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, schema) as w:
        w.write_batch(pa.record_batch([pa.array(SWEEP[:, i].astype(np.float64)) for i in range(4)], schema=schema))
    return bytes(sink.getvalue().to_pybytes())


POSE = {"lat": 47.1, "lon": 9.5, "yaw": 0.0}
NAN = SWEEP.copy()
NAN[3, 2] = np.nan
BAD: dict[str, tuple[dict[str, Any], int, str]] = {
    "nan": ({"content": sweep_to_arrow(NAN, {"pose": POSE}), "headers": ARROW}, 422, "/sweep/3"),
    "shape": ({"json": {"pose": POSE, "sweep": [[1.0, 2.0, 3.0]]}}, 422, "/sweep"),
    "ragged": ({"json": {"pose": POSE, "sweep": [[1.0, 2.0, 3.0, 0.1], [1.0, 2.0, 3.0]]}}, 422, "/sweep/1"),
    "past float32": ({"json": {"pose": POSE, "sweep": [[1.0, 2.0, 3.0, 0.1], [1e39, 2.0, 3.0, 0.1]]}}, 422, "/sweep/1"),
    "six columns": ({"json": {"pose": POSE, "sweep": [[1.0, 2.0, 3.0, 0.1, 0.0, 9.0]]}}, 422, "/sweep"),
    "dtype": ({"content": _arrow_float64(), "headers": ARROW}, 422, "/sweep/x"),
    "too many": (
        {"content": sweep_to_arrow(np.zeros((300_001, 4), np.float32), {"pose": POSE}), "headers": ARROW},
        422,
        "/sweep",
    ),  # fmt: skip
    "not arrow": ({"content": b"garbage", "headers": ARROW}, 422, "/"),
    "no request": ({"content": sweep_to_arrow(SWEEP, {}), "headers": ARROW}, 422, "/pose"),
    "media type": ({"content": b"x", "headers": {"content-type": "text/plain"}}, 415, "Content-Type"),
    "pose": ({"json": {"pose": {"lat": 95, "lon": 9.5, "yaw": 0}, "sweep": SWEEP.tolist()}}, 422, "/pose/lat"),
    "model": ({"json": {"pose": POSE, "sweep": SWEEP.tolist(), "model": "nope"}}, 422, "/model"),
    "layer": ({"json": {"pose": POSE, "sweep": SWEEP.tolist(), "layers": ["lidar"]}}, 422, "/layers/0"),
    "store without ids": ({"json": {"pose": POSE, "sweep": SWEEP.tolist(), "store": True}}, 422, "/upload_id"),
    "extra field": ({"json": {"pose": POSE, "sweep": SWEEP.tolist(), "colour": 1}}, 422, "/colour"),
    "body size": ({"content": b"\0" * (8 * 1024 * 1024 + 1), "headers": ARROW}, 413, "/"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_predict_input(live: Live, case: str) -> None:
    kw, status, field = BAD[case]
    with live.client("vehicle") as c:
        r = c.post("/v1/predict", **kw)
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    assert field in [e["field"] for e in r.json().get("errors", [])] or r.json().get("field") == field, r.json()


def test_researcher_cannot_store(live: Live) -> None:
    with live.client("researcher") as c:
        r = c.post("/v1/predict", json={"pose": POSE, "sweep": SWEEP.tolist(), "store": True, "upload_id": "x",
                                        "trip_id": "t"})  # fmt: skip
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "/store"


@pytest.mark.parametrize(
    ("body", "field"),
    [({}, "/vectors"), ({"vectors": [{"class": "divider", "points": [[0, 0], [1, 0]]}], "pose": POSE}, "/vectors"),
     ({"vectors": [{"class": "lamp", "points": [[0, 0]]}]}, "/vectors/0/class"),
     ({"vectors": [{"class": "divider", "points": []}]}, "/vectors/0/points"),
     ({"vectors": [{"class": "divider", "points": [[0, 0], [1, 1]]}, {"class": "divider", "points": [[0, 0], [1e39, 0]]}]},
      "/vectors/1/points"),
     ({"vectors": [{"class": "divider", "points": [[0, 0]]}] * 513}, "/vectors")],
)  # fmt: skip
def test_bad_encode_input(live: Live, body: dict[str, Any], field: str) -> None:
    with live.client("researcher") as c:
        r = c.post("/v1/encode", json=body)
    assert r.status_code == 422 and field in [e["field"] for e in r.json()["errors"]], r.json()


def test_models_and_capabilities(live: Live) -> None:
    with live.client("ops") as c:
        models = c.get("/v1/models").json()["models"]
        limits = c.get("/v1/capabilities").json()["limits"]
    p = Predictor.load("priordrive")
    assert [m["name"] for m in models] == ["priordrive"] and models[0]["default"]
    assert models[0]["config_hash"] == p.config_hash and models[0]["parameters"] == p.parameters
    assert models[0]["prior_layers"] == ["hd", "sd", "local"] and models[0]["model_card"]
    assert limits["max_sweep_points"] == 300_000 and limits["max_sweep_body_bytes"] == 8 * 1024 * 1024


def test_pool_refuses_when_full() -> None:
    async def scenario() -> None:
        pool = InferencePool(workers=1, queue=0)
        gate = threading.Event()
        first = asyncio.ensure_future(pool.run(gate.wait))
        await asyncio.sleep(0.05)
        with pytest.raises(Busy) as e:
            await pool.run(lambda: None)
        assert e.value.retry_after_s >= 1
        gate.set()
        assert await first is True
        assert await pool.run(lambda: 7) == 7  # free again
        pool.shutdown()

    asyncio.run(scenario())


def _serve(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cli", "serve", "--db", "sqlite:///:memory:", *args],
                          cwd=REPO, capture_output=True, text=True, timeout=120)  # fmt: skip


def test_serve_refuses_missing_or_corrupt_weights(tmp_path: Path) -> None:
    r = _serve("--model", str(tmp_path / "nothing"))
    assert (
        r.returncode == 2
        and "--model" in r.stderr
        and "no mapper checkpoint" in r.stderr
        and "Traceback" not in r.stderr
    )
    bad = tmp_path / "corrupt"
    shutil.copytree(REPO / "weights" / "priordrive", bad)
    (bad / "mapper.safetensors").write_bytes(b"not safetensors")
    r = _serve("--model", "priordrive", "--model", str(bad))
    assert r.returncode == 2 and "unreadable mapper checkpoint" in r.stderr and "Traceback" not in r.stderr
    with pytest.raises(WeightsError):
        Predictor.load(bad)


def _with_window(tmp_path: Path, name: str, range_x: float, range_y: float) -> Path:
    """A copy of the shipped priordrive checkpoint whose config says another window (the weights still load: no
    parameter's shape depends on the window)."""
    out = tmp_path / name
    shutil.copytree(REPO / "weights" / "priordrive", out)
    doc = json.loads((out / "config.json").read_text())
    doc["config"] |= {"range_x": range_x, "range_y": range_y}
    (out / "config.json").write_text(json.dumps(doc))
    return out


def test_serve_refuses_a_model_window_over_the_large_window(tmp_path: Path) -> None:
    """map=newest and the store's window queries reach LARGE_WINDOW from a pose: a model mapping more is refused
    at start, in one line naming the model and both windows."""
    wide = _with_window(tmp_path, "wide", LARGE_WINDOW.range_x + 20, LARGE_WINDOW.range_y)
    r = _serve("--model", "priordrive", "--model", str(wide))
    errors = [line for line in r.stderr.splitlines() if line.startswith("error:")]
    assert r.returncode == 2 and "Traceback" not in r.stderr and len(errors) == 1, r.stderr
    assert errors[0] == (
        f"error: --model: {wide}: model 'wide' maps a window of x +-80 m, y +-30 m, larger than the large window "
        "x +-60 m, y +-30 m (model.conventions.LARGE_WINDOW) the store's queries assume"
    )
    with pytest.raises(WeightsError, match="y \\+-40 m, larger than the large window"):
        ModelRegistry.load([str(_with_window(tmp_path, "tall", LARGE_WINDOW.range_x, LARGE_WINDOW.range_y + 10))])
    # the large window itself is served
    at = ModelRegistry.load([str(_with_window(tmp_path, "large", LARGE_WINDOW.range_x, LARGE_WINDOW.range_y))])
    assert at.predictors["large"].window == LARGE_WINDOW


def test_sweeps_kept_with_uploads(live: Live) -> None:
    from tests.helpers import upload_body

    sweep = np.random.default_rng(0).normal(size=(500, 5)).astype(np.float32)
    with live.client("vehicle") as veh, live.client("vehicle2") as veh2, live.client("ops") as ops:
        assert veh.post("/v1/uploads", json=upload_body("up-s")).status_code == 201
        put = veh.put("/v1/uploads/up-s/sweep", content=sweep_to_arrow(sweep, {}), headers=ARROW)
        assert put.status_code == 201 and put.json() == {
            "upload_id": "up-s",
            "points": 500,
            "columns": 5,
            "created": True,
        }
        assert veh.put("/v1/uploads/up-s/sweep", content=sweep_to_arrow(sweep, {}), headers=ARROW).status_code == 200
        other = veh.put("/v1/uploads/up-s/sweep", content=sweep_to_arrow(sweep[:10], {}), headers=ARROW)
        assert other.status_code == 409
        # another vehicle's upload id is not observable: no such upload of veh2
        assert veh2.put("/v1/uploads/up-s/sweep", content=sweep_to_arrow(sweep, {}), headers=ARROW).status_code == 404
        assert veh.put("/v1/uploads/nope/sweep", content=sweep_to_arrow(sweep, {}), headers=ARROW).status_code == 404
        assert veh.put("/v1/uploads/up-s/sweep", content=b"x", headers=ARROW).status_code == 422
        got = ops.get("/v1/uploads/up-s/sweep")
        assert got.status_code == 200 and np.array_equal(np.load(io.BytesIO(got.content)), sweep)  # lossless
        assert veh.get("/v1/uploads/up-s/sweep").status_code == 403
        assert ops.get("/v1/uploads/nope/sweep").status_code == 404
        caps = ops.get("/v1/capabilities").json()["sweeps"]
        assert caps["stored"] == 1 and 0 < caps["bytes"] < sweep.nbytes * 1.1
        # predict with store keeps the sweep with the answer
        r = veh.post("/v1/predict", content=sweep_to_arrow(SWEEP, {"pose": POSE, "store": True, "upload_id": "p-s",
                                                                   "trip_id": "t"}), headers=ARROW)  # fmt: skip
        assert r.status_code == 200, r.text
        assert np.array_equal(np.load(io.BytesIO(ops.get("/v1/uploads/p-s/sweep").content)), SWEEP)
        assert ops.get("/v1/capabilities").json()["sweeps"]["stored"] == 2


def test_client_predict_encode_models_put_sweep(live: Live) -> None:
    from clients.prior_client import PriorClient, PriorServiceError
    from tests.helpers import upload_body

    with PriorClient(live.base_url, live.keys["vehicle"], timeout=60) as c:
        assert [m["name"] for m in c.models()] == ["priordrive"]
        doc = c.predict(POSE, SWEEP, trip_id="t1")
        want = Predictor.load("priordrive").predict([FrameInput(SWEEP, None)])[0]
        assert doc["elements"] == elements_of(want.labels, want.scores, want.points)
        enc = c.encode(vectors=[{"class": "divider", "points": [[0, 0], [4, 0]]}])
        assert enc["vectors"] == 1 and len(enc["embeddings"][0]) == enc["dim"]
        c.upload(upload_body("cu-1"))
        assert c.put_sweep("cu-1", SWEEP)["created"] is True
        with pytest.raises(PriorServiceError) as e:
            c.predict(POSE, SWEEP[:, :3])
        assert e.value.status == 422 and e.value.field == "/sweep"


def _cli(*args: str) -> Any:
    from typer.testing import CliRunner

    from cli.app import app

    return CliRunner().invoke(app, list(args))


def test_predict_through_the_server_scores_what_in_process_scores(
    live: Live, small_bench: Path, tmp_path: Path
) -> None:
    """``priordrive predict --server``: the val split through POST /v1/predict, the store holding the build's
    stand-in maps as uploads (the local priors PriorBench retrieves for those frames) -> the same prediction
    file as the in-process ``priordrive predict --standin-local --batch-size 1``, and so the same score."""
    from model.evaluation.evaluator import evaluate_checked
    from model.evaluation.io import load_samples
    from model.priorbench.loader import gt_document

    r = BenchReader(small_bench)
    ids = [int(i) for i in r.frame_ids("val")]
    keys = sorted({int(k) for i in ids for k in r.frame(i).local_keys})
    assert keys and len(ids) > 2
    with live.tx() as conn:
        _upload_key_maps(conn, live.backend, r, np.array(keys))
    common = ["predict", "--weights", "priordrive", "--data", str(small_bench), "--split", "val", "--priors", "local"]
    # One frame per forward pass and one torch thread, as the server runs it (a batch of 8, or another thread
    # count, can move a point by a rounding step).
    threads = str(live.settings.torch_threads)
    # --any-trip: the store ranks the caller's own trip's maps after the other trips' (the weights' default is
    # other trips only, as in training)
    a = _cli(*common, "--standin-local", "--any-trip", "--batch-size", "1", "--threads", threads,
             "--out", str(tmp_path / "inprocess.json"))  # fmt: skip
    assert a.exit_code == 0, a.output
    b = _cli(*common, "--server", live.base_url, "--key", live.keys["researcher"], "--out", str(tmp_path / "http.json"))
    assert b.exit_code == 0, b.output
    doc_a = json.loads((tmp_path / "inprocess.json").read_text())
    doc_b = json.loads((tmp_path / "http.json").read_text())
    assert [s["token"] for s in doc_b["samples"]] == [r.frame(i).token for i in ids]
    assert doc_a == doc_b  # the same vectors, frame by frame
    (tmp_path / "gt.json").write_text(json.dumps(gt_document(r, "val")))
    gt = load_samples(tmp_path / "gt.json", is_pred=False)
    res = [evaluate_checked(gt, load_samples(tmp_path / n, is_pred=True)) for n in ("inprocess.json", "http.json")]
    assert res[0].to_dict() == res[1].to_dict() and res[0].map > 0
    # the local priors did reach the model: without them the server's answers differ
    c = _cli(*common[:-2], "--no-priors", "--server", live.base_url, "--key", live.keys["researcher"],
             "--out", str(tmp_path / "none.json"))  # fmt: skip
    assert c.exit_code == 0, c.output
    assert json.loads((tmp_path / "none.json").read_text()) != doc_b


@pytest.mark.parametrize(
    ("extra", "needle"),
    [(["--local-priors", "x.npz"], "--local-priors: not with --server"),
     (["--hd-mode", "outdated"], "--hd-mode: not with --server"),
     (["--weights", "nope"], "--weights: 'nope' is not served"),
     (["--priors", "lidar"], "--priors: lidar not among"),
     (["--split", "nope"], "--data:")],
)  # fmt: skip
def test_predict_through_the_server_bad_input(live: Live, small_bench: Path, extra: list[str], needle: str) -> None:
    from tests.cli_checks import assert_clear_error

    base = {"--weights": "priordrive", "--split": "val"}
    for k, v in zip(extra[::2], extra[1::2], strict=True):
        base[k] = v
    args = ["predict", "--data", str(small_bench), "--out", "/dev/null", "--server", live.base_url,
            "--key", live.keys["researcher"], *[x for kv in base.items() for x in kv]]  # fmt: skip
    assert_clear_error(_cli(*args), needle)


def test_predict_through_an_unreachable_server(small_bench: Path, tmp_path: Path) -> None:
    from tests.cli_checks import assert_clear_error
    from tests.conftest import free_port

    r = _cli("predict", "--weights", "priordrive", "--data", str(small_bench), "--split", "val", "--out",
             str(tmp_path / "p.json"), "--server", f"http://127.0.0.1:{free_port()}", "--key", "k")  # fmt: skip
    assert_clear_error(r, "--server: cannot reach")
    assert_clear_error(_cli("predict", "--weights", "priordrive", "--data", str(small_bench), "--split", "val",
                            "--out", str(tmp_path / "p.json"), "--key", "k"), "--key: only with --server")  # fmt: skip
