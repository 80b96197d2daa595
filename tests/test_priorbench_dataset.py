"""PriorBench datasets: the small build through the CLI, its manifest, splits, loader, GT export, plot, errors
and byte-identical rebuilds."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import shapely
from pyproj import Geod
from scipy.spatial import cKDTree
from typer.testing import CliRunner

from cli.app import app
from model.conventions import CLASS_IDS, DEFAULT_WINDOW, LAYER_IDS, NUM_POINTS, Window
from model.data_paths import data_dir
from model.evaluation.io import load_samples
from model.geometry.frames import wgs84_to_ecef
from model.priorbench.build import build_bench
from model.priorbench.config import FORMAT_VERSION, MANIFEST, BuildConfig, WorldSpec
from model.priorbench.loader import BenchDataError, BenchReader, frame_priors, load_predictions
from model.priorbench.shards import SWEEP_XYZ_SCALE_M, decode_sweep, encode_lag, encode_sweep
from model.priorbench.splits import WorldSplit
from model.priorbench.torch_data import PriorBenchDataset
from model.priors.retrieval import to_query_frame_wgs84
from model.priors.window import clip_and_resample
from model.worlds.gt import PAD_VALUE
from tests.data_required import require_data
from tests.priorbench_helpers import AV2_A, real_world

runner = CliRunner()


def _cli(*args: str) -> tuple[int, str]:
    r = runner.invoke(app, list(args))
    return r.exit_code, r.output


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> Path:
    real_world(AV2_A)  # skips without the data folder
    out = tmp_path_factory.mktemp("bench") / "small"
    code, text = _cli("bench", "build", "--out", str(out), "--size", "small", "--seed", "0")
    assert code == 0, text
    return out


def test_manifest_counts_splits_and_data_card(small: Path) -> None:
    m = json.loads((small / MANIFEST).read_text())
    assert set(m["splits"]) == {"train", "val", "test"}
    assert sum(s["frames"] for s in m["splits"].values()) == m["counts"]["frames"] > 300
    assert m["splits"]["test"]["worlds"] == ["mapping_example", "adcf7d18-0510-35b0-a2fa-b4cea13a6d76"]
    assert "finland-test" in m["splits"]["train"]["worlds"] and "adcf7d18" not in str(m["splits"]["train"])
    assert m["counts"]["bytes"] == sum((small / s["file"]).stat().st_size for s in m["shards"])
    assert m["predictor"]["stand_in"] and "STAND-IN" in m["predictor"]["note"]
    card = m["data_card"]
    assert any("STAND-IN" in s for s in card["synthesized"]) and any("derived" in s for s in card["derived"])
    assert {s["source"] for s in card["sources"]} == {"osm", "lanelet2", "av2"}
    assert all(s["licence"] for s in card["sources"])
    assert any(t["source"] == "replayed log" for t in m["trips"])
    sd = {w["name"]: w["sd_provenance"] for w in m["worlds"]}
    assert sd["finland-test"] == "OpenStreetMap" and sd["mapping_example"] == "derived from HD lanes"


def test_no_location_in_two_splits(small: Path) -> None:
    r = BenchReader(small)
    ecef = {}
    for split in r.splits:
        poses = np.array([_latlon(r, int(f)) for f in r.frame_ids(split)])
        ecef[split] = wgs84_to_ecef(poses[:, 1], poses[:, 0])
    for a in ecef:
        for b in ecef:
            if a < b:
                d, _ = cKDTree(ecef[b]).query(ecef[a])
                assert d.min() >= 100.0, (a, b, d.min())


def _latlon(r: BenchReader, fid: int) -> tuple[float, float]:
    p = r.meta(fid)[0]
    return p.lat, p.lon


def key_distance_m(lon_a: float, lat_a: float, lon_b: float, lat_b: float) -> float:
    """Straight-line distance of two height-0 places: the full 3-D ECEF norm (dropping Z would measure a
    north-south offset at mid latitudes short by up to ~35 %)."""
    return float(np.linalg.norm(wgs84_to_ecef([lon_a], [lat_a])[0] - wgs84_to_ecef([lon_b], [lat_b])[0]))


def test_key_distance_is_the_full_norm() -> None:
    """A key 7.6 m due north of an AV2 Pittsburgh frame (pyproj.Geod, independent of wgs84_to_ecef) is outside
    5 m; the 2-D ECEF norm measured it at 4.93 m and let it pass."""
    geod = Geod(ellps="WGS84")
    lon, lat = -80.01, 40.44
    for az, dist in ((0.0, 7.6), (90.0, 7.6), (45.0, 3.0), (200.0, 5.0)):
        lon2, lat2, _ = geod.fwd(lon, lat, az, dist)
        assert abs(key_distance_m(lon, lat, lon2, lat2) - dist) < 1e-3
    lon_n, lat_n, _ = geod.fwd(lon, lat, 0.0, 7.6)
    assert key_distance_m(lon, lat, lon_n, lat_n) > 5.01
    flat = np.hypot(*(wgs84_to_ecef([lon_n], [lat_n]) - wgs84_to_ecef([lon], [lat]))[0][:2])
    assert flat < 5.01  # the old measure: this test is what tells the two apart


def test_frames_hold_everything(small: Path) -> None:
    r = BenchReader(small)
    fid = int(r.frame_ids("test")[-40])  # an AV2 frame
    f = r.frame(fid)
    assert f.sweep.dtype == np.float32 and f.sweep.shape[1] == 5 and len(f.sweep) > 10_000
    assert np.abs(f.sweep[:, :2]).max() <= 82.0 and f.sweep[:, 3].min() >= 0 and f.sweep[:, 3].max() <= 1
    assert f.gt_points.shape[1:] == (NUM_POINTS, 2) and len(f.gt_lines) == len(f.gt_labels) > 0
    assert f.sd_points.shape[1:] == (NUM_POINTS, 2)
    for mode in ("paper", "outdated"):
        pts, lab = f.hd[mode]
        assert pts.shape[1:] == (NUM_POINTS, 2) and set(lab.tolist()) <= {0, 1, 2}
    assert len(f.pred_points) == len(f.pred_scores) and 0 < len(f.local_keys) <= 5
    # Retrieval keys: within 5 m, other trips first, own trip only earlier.
    for k in f.local_keys:
        p, t_ns, trip = r.meta(int(k))
        assert key_distance_m(p.lon, p.lat, f.pose.lon, f.pose.lat) <= 5.01
        if r.manifest["trips"][trip]["id"] == f.trip_id:
            assert t_ns < f.t_ns


def test_local_priors_land_on_this_frames_map(small: Path) -> None:
    """Maps of the key frames, carried into this frame, lie on this frame's GT: their GT exactly (the frame
    transform), their stand-in predictions within the stand-in's noise."""
    r = BenchReader(small)
    exact, noisy = [], []
    for fid in r.frame_ids("train")[::25]:
        f = r.frame(int(fid))
        if not len(f.gt_lines):
            continue
        gt = shapely.MultiLineString([line.astype(float) for line in f.gt_lines])
        for m in r.local_maps(f):
            noisy.append(shapely.distance(shapely.points(m.points.reshape(-1, 2)), gt))
            g = r.frame(m.frame_id)
            moved = to_query_frame_wgs84(g.gt_points.astype(float), g.pose, f.pose)
            p, _, _ = clip_and_resample(moved, g.gt_labels, np.ones(len(moved)))
            exact.append(shapely.distance(shapely.points(p.reshape(-1, 2)), gt))
    assert len(exact) > 10
    assert np.median(np.concatenate(exact)) < 0.01 and np.percentile(np.concatenate(exact), 90) < 0.3
    assert np.median(np.concatenate(noisy)) < 0.6


def test_torch_loader_and_collate(small: Path) -> None:
    from model.priorbench.torch_data import PriorBenchDataset, collate

    ds = PriorBenchDataset(small, "train", hd_mode="outdated")
    items = [ds[i] for i in (0, 5, 17)]
    b = collate(items)
    n = max(len(it.sweep) for it in items)
    assert b.sweep.shape == (3, n, 5) and b.sweep_mask.sum(1).tolist() == [len(it.sweep) for it in items]
    k = max(len(it.gt_labels) for it in items)
    assert b.gt_points.shape == (3, k, NUM_POINTS, 2) and b.gt_orders.shape[:3] == (3, k, 38)
    assert (b.gt_labels[~b.gt_mask] == -1).all() and (b.gt_orders[~b.gt_mask] == PAD_VALUE).all()
    assert [len(lines) for lines in b.gt_lines] == [len(it.gt_labels) for it in items]  # carried for validation
    p = b.priors
    m = p.mask
    assert p.points.shape[:2] == m.shape and (p.cls[~m] == -1).all()
    layers = set(p.layer[m].tolist())
    assert layers <= set(LAYER_IDS.values()) and LAYER_IDS["local"] in layers
    sd = p.layer == LAYER_IDS["sd"]
    assert (p.cls[sd] == CLASS_IDS["centerline"]).all()
    local = p.layer == LAYER_IDS["local"]
    assert (p.local_index[local] >= 0).all() and (p.local_index[m & ~local] == -1).all()
    assert p.age_valid[local].all()
    only_hd = frame_priors(ds.reader, ds.reader.frame(int(ds.ids[0])), layers=("hd",))
    assert set(only_hd.layer.tolist()) <= {LAYER_IDS["hd"]}
    f = ds.reader.frame(int(ds.ids[0]))  # the one order, whatever order the layers are named in
    assert np.array_equal(frame_priors(ds.reader, f, ("local", "sd", "hd")).layer, frame_priors(ds.reader, f).layer)
    first = [int(x) for x in dict.fromkeys(frame_priors(ds.reader, f).layer.tolist())]
    assert first == [LAYER_IDS[x] for x in ("hd", "sd", "local") if LAYER_IDS[x] in first]


def test_export_gt_eval_and_plot(small: Path, tmp_path: Path) -> None:
    gt, pred = tmp_path / "gt.json.gz", tmp_path / "pred.json"
    code, text = _cli(
        "bench", "export-gt", "--data", str(small), "--split", "test", "--out", str(gt), "--pred-out", str(pred)
    )
    assert code == 0, text
    samples = load_samples(gt, is_pred=False)
    assert len(samples) == json.loads((small / MANIFEST).read_text())["splits"]["test"]["frames"]
    code, text = _cli("eval", "--gt", str(gt), "--pred", str(pred), "--workers", "1", "--out", str(tmp_path / "r.json"))
    assert code == 0, text
    res = json.loads((tmp_path / "r.json").read_text())
    assert 0.1 < res["mAP"] < 0.9  # the stand-in: a weak mapper, not the GT
    # the GT as a local-prior file: the other trips' true maps copied score far above the stand-in
    npz = tmp_path / "gt.npz"
    code, text = _cli("bench", "export-gt", "--data", str(small), "--split", "test", "--out", str(tmp_path / "g.json"),
                      "--npz", str(npz))  # fmt: skip
    assert code == 0, text
    maps = load_predictions([npz])
    assert len(maps) == len(samples) and all(p.shape[1:] == (NUM_POINTS, 2) for p, _, _ in maps.values())
    code, text = _cli("bench", "passthrough", "--data", str(small), "--split", "test", "--rows", "local",
                      "--local-priors", str(npz))  # fmt: skip
    assert code == 0, text
    assert json.loads(text.strip().splitlines()[-1])["local"]["mAP"] > 100 * res["mAP"] + 20
    token = samples[3].token
    code, text = _cli("bench", "frame", "--data", str(small), "--token", token, "--out-dir", str(tmp_path / "f"))
    assert code == 0, text
    f = tmp_path / "f"
    code, text = _cli("plot", "--gt", str(f / "gt.json"), "--pred", str(f / "pred.json"), "--token", token,
                      "--out", str(tmp_path / "p.png"), "--priors", str(f / "priors.json"),
                      "--points", str(f / "sweep.npy"))  # fmt: skip
    assert code == 0, text
    assert (tmp_path / "p.png").stat().st_size > 10_000


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["bench", "build", "--out", "{tmp}/x", "--size", "huge"], "--size"),
        (["bench", "build", "--out", "{tmp}/x", "--source", "shp:/nope"], "--source"),
        (["bench", "build", "--out", "{tmp}/x", "--source", "av2:{tmp}/missing", "--split", "mine"], "--source"),
        (["bench", "build", "--out", "{tmp}/x", "--source", "av2:{tmp}/f.osm", "--split", "mine"], "--source"),
        (["bench", "build", "--out", "{tmp}/x", "--source", "osm:{tmp}/f.osm"], "--split"),
        (["bench", "build", "--out", "{tmp}/x", "--split", "mine"], "--split"),
        (["bench", "build", "--out", "{tmp}/f.osm"], "--out"),
        (["bench", "build", "--out", "{tmp}/x", "--window", "60"], "--window"),
        (["bench", "build", "--out", "{tmp}/x", "--window", "60,-3"], "--window"),
        (["bench", "build", "--out", "{tmp}/x", "--window", "500,30"], "--window"),
        (
            ["bench", "export-gt", "--data", "{tmp}", "--split", "test", "--out", "{tmp}/gt.json"],
            "not a PriorBench dataset",
        ),
        (["bench", "export-gt", "--data", "{small}", "--split", "holdout", "--out", "{tmp}/gt.json"], "--split"),
        (["bench", "frame", "--data", "{small}", "--token", "abc", "--out-dir", "{tmp}/f"], "--token"),
        (["bench", "frame", "--data", "{small}", "--token", "f9999999", "--out-dir", "{tmp}/f"], "no frame"),
        (
            ["bench", "frame", "--data", "{small}", "--token", "f0000001", "--out-dir", "{tmp}/f", "--hd-mode", "x"],
            "--hd-mode",
        ),
        (["bench", "subsets", "--pred", "{tmp}/p.json"], "--data: missing"),
        (["bench", "export-gt", "{small}", "--data", "{small}", "--split", "test", "--out", "{tmp}/gt.json"], "--data"),
    ],
)
def test_bad_input_is_a_clear_error(small: Path, tmp_path: Path, args: list[str], needle: str) -> None:
    (tmp_path / "f.osm").write_text("<osm></osm>")
    code, text = _cli(*[a.format(tmp=tmp_path, small=small) for a in args])
    assert code == 2, text
    assert "error:" in text and needle in text and "Traceback" not in text


def test_positional_dataset_still_works_with_a_warning(small: Path, tmp_path: Path) -> None:
    """The 0.1 spelling (``bench frame DIR``) for one more release: the same files, and a warning naming --data."""
    token = "f0000001"
    new, old = tmp_path / "new", tmp_path / "old"
    code, text = _cli("bench", "frame", "--data", str(small), "--token", token, "--out-dir", str(new))
    assert code == 0 and "deprecated" not in text, text
    code, text = _cli("bench", "frame", str(small), "--token", token, "--out-dir", str(old))
    assert code == 0, text
    assert "warning:" in text and "deprecated" in text and f"--data {small}" in text
    assert (old / "gt.json").read_bytes() == (new / "gt.json").read_bytes()
    usage = _cli("bench", "frame", "--help")[1]
    assert "--data" in usage and "positional" not in usage  # the old form is not advertised


def _tiny(seed: int, out: Path, window: Window = DEFAULT_WINDOW) -> dict:
    spec = WorldSpec("av2/adcf7d18-0510-35b0-a2fa-b4cea13a6d76", "av2", WorldSplit("test"), 1, 2, 60.0)
    cfg = BuildConfig("tiny", seed, (spec,), shard_frames=16, window=window).seeded()
    return build_bench(cfg, out).manifest


def test_large_window_build(tmp_path: Path) -> None:
    real_world(AV2_A)
    big = Window(60.0, 30.0)
    m = _tiny(4, tmp_path / "big", big)
    _tiny(4, tmp_path / "std")
    assert m["encoding"]["window"] == {"range_x": 60.0, "range_y": 30.0}
    r, std = BenchReader(tmp_path / "big"), BenchReader(tmp_path / "std")
    assert r.window == big and std.window == DEFAULT_WINDOW
    beyond = 0
    for fid in r.frame_ids("test"):
        f, g = r.frame(int(fid)), std.frame(int(fid))
        pri = frame_priors(r, f)
        for pts in (f.gt_points, f.sd_points, f.hd["paper"][0], pri.points):  # raw stand-in maps overshoot
            assert np.all(np.abs(pts[..., 0]) <= 60 + 1e-3) and np.all(np.abs(pts[..., 1]) <= 30 + 1e-3)
        beyond += int((np.abs(f.gt_points[..., 0]) > 31).any())
        assert len(f.gt_labels) >= len(g.gt_labels)  # the same frame sees more of the map
    assert beyond > 0
    ds = PriorBenchDataset(tmp_path / "big", "test")
    assert ds.window == big


def test_same_seed_byte_identical_shards(tmp_path: Path) -> None:
    real_world(AV2_A)
    a, b, c = _tiny(4, tmp_path / "a"), _tiny(4, tmp_path / "b"), _tiny(5, tmp_path / "c")
    assert len(a["shards"]) > 1
    for sa, sb in zip(a["shards"], b["shards"], strict=True):
        assert (tmp_path / "a" / sa["file"]).read_bytes() == (tmp_path / "b" / sb["file"]).read_bytes()
    assert (tmp_path / "a" / MANIFEST).read_bytes() == (tmp_path / "b" / MANIFEST).read_bytes()
    assert [s["sha256"] for s in a["shards"]] != [s["sha256"] for s in c["shards"]]


def test_source_build_puts_every_frame_in_one_split(tmp_path: Path) -> None:
    real_world(AV2_A)

    out = tmp_path / "mine"
    src = f"av2:{data_dir() / AV2_A}"
    code, text = _cli("bench", "build", "--out", str(out), "--source", src, "--split", "pittsburgh")
    assert code == 0, text
    m = json.loads((out / MANIFEST).read_text())
    assert list(m["splits"]) == ["pittsburgh"] and m["counts"]["frames_dropped_in_split_gaps"] == 0
    assert m["data_card"]["sources"][0]["source"] == "av2"


def test_sweep_quantisation() -> None:
    rng = np.random.default_rng(0)
    p = np.column_stack([rng.uniform(-80, 80, (1000, 3)), rng.uniform(0, 1, 1000)]).astype(np.float32)
    back = decode_sweep(*encode_sweep(p))
    assert np.abs(back[:, :3] - p[:, :3]).max() <= SWEEP_XYZ_SCALE_M / 2 + 1e-5
    assert np.abs(back[:, 3] - p[:, 3]).max() <= 0.5 / 255 + 1e-6
    assert back.shape == (1000, 5) and (back[:, 4] == 0).all()  # no lag stored: one sweep, lag 0
    lag = rng.integers(0, 5, 1000) * 0.1
    with_lag = decode_sweep(*encode_sweep(p), encode_lag(lag))
    assert np.abs(with_lag[:, 4] - lag).max() < 1e-6 and np.array_equal(with_lag[:, :4], back[:, :4])


def test_retrieval_with_another_radius(small_bench: Path) -> None:
    stored = BenchReader(small_bench)
    ids = [int(f) for s in stored.splits for f in stored.frame_ids(s)]
    again = stored._retrieve(5.0)  # the build's radius, recomputed from the frames' poses and times
    assert all(np.array_equal(again[f], stored.frame(f).local_keys) for f in ids)
    wide = BenchReader(small_bench, search_radius_m=15.0)
    more = 0
    for f in ids:
        a, b = stored.frame(f), wide.frame(f)
        assert len(b.local_keys) >= len(a.local_keys)
        more += len(b.local_keys) > len(a.local_keys)
        for k in b.local_keys:
            d = np.linalg.norm(wgs84_to_ecef(b.pose.lon, b.pose.lat) - wgs84_to_ecef(*_lonlat(wide, int(k))))
            assert d <= 15.0 + 0.01
    assert more > 0
    with pytest.raises(BenchDataError, match="search_radius_m"):
        BenchReader(small_bench, search_radius_m=500.0)


def _lonlat(reader: BenchReader, fid: int) -> tuple[float, float]:
    pose = reader.meta(fid)[0]
    return pose.lon, pose.lat


def test_opendrive_source_builds(tmp_path: Path) -> None:
    """``--source opendrive:FILE`` is accepted (and checked against the file), and a CARLA town builds:
    trips route along its lane graph and every frame has ground truth."""
    from model.priorbench.config import BenchBuildError, parse_source

    town = require_data("opendrive/carla/Town02.xodr")
    assert parse_source(f"opendrive:{town}", "carla").kind == "opendrive"
    with pytest.raises(BenchBuildError, match="is a opendrive map, not lanelet2"):
        parse_source(f"lanelet2:{town}", "carla")
    spec = WorldSpec(str(town), "opendrive", WorldSplit("fixed", fixed="carla"), 1, 1, 60.0)
    m = build_bench(BuildConfig("tiny", 0, (spec,), shard_frames=16).seeded(), tmp_path / "b").manifest
    assert m["data_card"]["sources"][0]["source"] == "opendrive" and m["splits"]["carla"]["frames"] > 0
    assert any("designed HD" in r for r in m["data_card"]["real"])
    r = BenchReader(tmp_path / "b")
    f = r.frame(int(r.frame_ids("carla")[0]))
    assert len(f.gt_labels) > 0


def test_manifest_records_the_sensor_and_frames_carry_the_lags(small: Path) -> None:
    m = json.loads((small / MANIFEST).read_text())
    assert m["format_version"] == FORMAT_VERSION == 5 and "sweep_lag" in m["encoding"]
    sensor = m["sensor"]
    assert (sensor["name"], sensor["units"], sensor["beams"], sensor["rate_hz"]) == ("av2", 2, 64, 10.0)
    assert sensor["sweeps_accumulated"] == m["config"]["lidar"]["sweeps"] == 5
    assert sensor["lags_s"] == [0.0, 0.1, 0.2, 0.3, 0.4] and sensor["voxel_m"] == 0.1
    assert any("2 unit(s) x 32 beams at 10 Hz, 5 sweep(s)" in s for s in m["data_card"]["synthesized"])
    r = BenchReader(small)
    frames = [r.frame(int(f)) for f in r.frame_ids("train")[:6]]
    first, later = [f for f in frames if f.seq == 0], [f for f in frames if f.seq >= 1]
    assert first and later  # a trip's first frame has no earlier sweeps; 0.5 s in, all five exist
    assert all((f.sweep[:, 4] == 0).all() for f in first)
    for f in later:
        assert np.unique(f.sweep[:, 4]) == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4], abs=1e-6)


def test_format_1_builds_read_with_lag_0_and_other_versions_fail_clearly(small: Path, tmp_path: Path) -> None:
    m = json.loads((small / MANIFEST).read_text())
    for version in (1, 6):
        d = tmp_path / f"v{version}"
        d.mkdir()
        for sh in m["shards"]:
            (d / sh["file"]).symlink_to(small / sh["file"])
        (d / MANIFEST).write_text(json.dumps({**m, "format_version": version}))
        if version == 1:  # a version-1 frame is read without its (absent there) lag column: lag 0
            f = BenchReader(d).frame(int(BenchReader(d).frame_ids("train")[3]))
            assert f.sweep.shape[1] == 5 and (f.sweep[:, 4] == 0).all() and len(f.sweep) > 10_000
        else:
            with pytest.raises(BenchDataError, match="format_version 6"):
                BenchReader(d)
