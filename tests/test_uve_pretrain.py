"""UVE pre-training: corruption generator, loss, overfitting, determinism and resume, patch sources, CLI."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from safetensors.torch import load_file
from typer.testing import CliRunner

from cli.app import app
from model.conventions import DEFAULT_WINDOW
from model.uve.config import PretrainConfig, UVEConfig
from model.uve.data import ListSource, PatchSource, SyntheticPatches, load_patches, open_source, save_patches
from model.uve.packing import PriorBatch, pack_map, pack_maps
from model.uve.pretrain import (
    CONFIG_FILE,
    WEIGHTS_FILE,
    UVEPretrainer,
    corrupt,
    epoch_batches,
    evaluate_rmse,
    load_encoder,
    pretrain_uve,
    rmse_loss,
    split_holdout,
)
from tests.cli_checks import assert_clear_error

TINY = UVEConfig(dim=16, heads=2, intra_layers=1, inter_layers=1, max_vectors=32, num_points=8, pos_bands=8,
                 dir_bands=4, dropout=0.0)  # fmt: skip
FAST = PretrainConfig(batch_size=2, lr=3e-3, warmup_steps=5, val_fraction=0.0)


def run(src: PatchSource, out: Path, pcfg: PretrainConfig, resume: bool = False) -> dict[str, Any]:
    return pretrain_uve(src, out, TINY, pcfg, resume=resume, progress=False, log=lambda s: None)


def synthetic_batch(n: int, cfg: UVEConfig = TINY, seed: int = 0) -> PriorBatch:
    src = SyntheticPatches(n, seed)
    return pack_maps([src[i] for i in range(n)], cfg)


@pytest.mark.parametrize("mode", ["noise", "mask", "noise+mask"])
def test_corruption_rates_and_values(mode: str) -> None:
    cfg = UVEConfig(num_points=20)
    pcfg = PretrainConfig(mode=mode)
    batch = synthetic_batch(64, cfg)
    c = corrupt(batch, cfg, pcfg, torch.Generator().manual_seed(0))
    real = batch.vec_mask[..., None].expand(c.noised.shape)
    assert not (c.corrupted & ~real).any()  # padding untouched
    assert not (c.noised & c.masked).any()
    rate = float(c.corrupted.sum() / real.sum())
    seg_mean = (pcfg.segment_min_points + cfg.num_points) / 2 / cfg.num_points
    expected = pcfg.segment_ratio * seg_mean + pcfg.point_ratio  # ~ union of both levels
    assert 0.5 * expected < rate < 1.5 * expected
    assert (mode == "noise") == (not c.masked.any()) and (mode == "mask") == (not c.noised.any())
    assert torch.equal(c.batch.xy[~c.corrupted], batch.xy[~c.corrupted])
    assert torch.equal(c.batch.dirs, batch.dirs) and torch.equal(c.batch.cls, batch.cls)  # x, y only
    assert (c.batch.xy[c.masked] == pcfg.mask_value).all() and torch.equal(c.batch.point_flag, c.masked)
    if c.noised.any():
        scale = torch.tensor([cfg.range_x, cfg.range_y])
        d = (c.batch.xy - batch.xy)[c.noised] * scale  # metres
        assert 0.8 < float(d.std()) < 1.2  # N(0, 1 m)


def test_segment_noise_is_contiguous() -> None:
    cfg = UVEConfig(num_points=20)
    pcfg = PretrainConfig(mode="noise", point_ratio=0.0, segment_ratio=1.0)
    c = corrupt(synthetic_batch(8, cfg), cfg, pcfg, torch.Generator().manual_seed(1))
    for row in c.noised.reshape(-1, cfg.num_points):
        idx = torch.nonzero(row).flatten()
        if len(idx):
            assert int(idx[-1] - idx[0]) + 1 == len(idx) >= pcfg.segment_min_points


def test_rmse_loss_is_metric_and_masks_padding() -> None:
    batch = synthetic_batch(2)
    pred = batch.xy.clone()
    pred[..., 0] += 1.0 / TINY.range_x  # 1 m off along x everywhere (padding too)
    assert rmse_loss(pred, batch.xy, batch.vec_mask, TINY).item() == pytest.approx(1.0, abs=1e-3)


def test_identity_baseline_and_holdout() -> None:
    model = UVEPretrainer(TINY)
    maps = [pack_map(SyntheticPatches(6, 2)[i], TINY) for i in range(6)]
    m = evaluate_rmse(model, maps, PretrainConfig(mode="noise"))
    assert m["rmse_identity_noised"] == pytest.approx(2**0.5, rel=0.35)  # N(0, 1) on x and y
    assert m["rmse_identity_all"] < m["rmse_identity_corrupted"] and m["num_corrupted"] > 0
    assert split_holdout(10, 0.1) == (range(0, 9), range(9, 10)) and split_holdout(1, 0.5)[1] == range(1, 1)


def test_pretraining_overfits_a_tiny_set(tmp_path: Path) -> None:
    pcfg = PretrainConfig(**{**FAST.__dict__, "mode": "noise", "epochs": 120})
    meta = run(SyntheticPatches(2, 0), tmp_path, pcfg)
    first, last = meta["history"][0]["train_rmse"], meta["history"][-1]["train_rmse"]
    assert last < 0.25 * first, (first, last)


def test_training_is_deterministic_and_resumable(tmp_path: Path) -> None:
    src = SyntheticPatches(5, 3)
    pcfg = PretrainConfig(**{**FAST.__dict__, "epochs": 2, "val_fraction": 0.2})
    run(src, tmp_path / "a", pcfg)
    run(src, tmp_path / "b", PretrainConfig(**{**pcfg.__dict__, "epochs": 1}))
    run(src, tmp_path / "b", pcfg, resume=True)
    a, b = load_file(str(tmp_path / "a" / WEIGHTS_FILE)), load_file(str(tmp_path / "b" / WEIGHTS_FILE))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    meta = json.loads((tmp_path / "b" / CONFIG_FILE).read_text())
    assert meta["epoch"] == 2 and len(meta["history"]) == 2 and "rmse_model_corrupted" in meta["history"][-1]
    run(src, tmp_path / "c", PretrainConfig(**{**pcfg.__dict__, "seed": 1}))
    c = load_file(str(tmp_path / "c" / WEIGHTS_FILE))
    assert not all(torch.equal(a[k], c[k]) for k in a)
    with pytest.raises(ValueError):  # resuming with other settings is refused
        run(src, tmp_path / "b", PretrainConfig(**{**pcfg.__dict__, "mode": "mask"}), resume=True)
    enc = load_encoder(tmp_path / "a")
    assert enc.cfg == TINY


# ---------------------------------------------------------------------------------------------------- sources


def test_synthetic_patches_are_seeded_and_inside_the_window() -> None:
    a, b, c = SyntheticPatches(4, 7), SyntheticPatches(4, 7), SyntheticPatches(4, 8)
    assert isinstance(a, PatchSource) and len(a) == 4
    for i in range(4):
        assert all(np.array_equal(np.asarray(x.points), np.asarray(y.points)) for x, y in zip(a[i], b[i], strict=True))
        for v in a[i]:
            pts = np.asarray(v.points)
            assert (np.abs(pts[:, 0]) <= DEFAULT_WINDOW.range_x + 1e-6).all()
            assert (np.abs(pts[:, 1]) <= DEFAULT_WINDOW.range_y + 1e-6).all()
    assert any(len(a[i]) != len(c[i]) or not np.array_equal(a[i][0].points, c[i][0].points) for i in range(4))
    with pytest.raises(IndexError):
        a[4]


@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_patch_files_round_trip(tmp_path: Path, suffix: str) -> None:
    patches = [SyntheticPatches(3, 1)[i] for i in range(3)] + [[]]
    path = tmp_path / f"patches{suffix}"
    save_patches(path, patches)
    back = open_source(str(path))
    assert isinstance(back, ListSource) and len(back) == 4 and len(back[3]) == 0
    for p, q in zip(patches, back.patches, strict=True):
        for x, y in zip(p, q, strict=True):
            assert np.allclose(np.asarray(x.points), np.asarray(y.points))
            assert (x.layer, x.local_index, x.score, x.age) == (y.layer, y.local_index, y.score, y.age)
    with pytest.raises(ValueError):
        load_patches(tmp_path / "x.txt")


def test_open_source_specs() -> None:
    assert len(open_source("synthetic:5")) == 5
    assert open_source("synthetic:5:9").seed == 9  # type: ignore[attr-defined]
    for bad in ("synthetic:", "synthetic:x", "synthetic:0", "synthetic:1:2:3"):
        with pytest.raises(ValueError):
            open_source(bad)
    with pytest.raises(FileNotFoundError):
        open_source("/nonexistent/patches.json")


def test_cli_pretrain(tmp_path: Path) -> None:
    args = [
        "pretrain",
        "--data",
        "synthetic:6",
        "--out",
        str(tmp_path),
        "--epochs",
        "1",
        "--batch-size",
        "2",
        "--dim",
        "16",
        "--intra-layers",
        "1",
        "--inter-layers",
        "1",
        "--val-fraction",
        "0.34",
        "--no-progress",
    ]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    assert "identity" in r.output and (tmp_path / WEIGHTS_FILE).exists()
    r = CliRunner().invoke(app, [*args, "--eval-only", "--mode", "noise"])
    assert r.exit_code == 0, r.output
    assert "noised" in r.output and "masked" not in r.output
    r = CliRunner().invoke(app, [*args[:-1], "--mode", "blur"])
    assert_clear_error(r, "--mode must be one of")
    r = CliRunner().invoke(app, [*args[:4], str(tmp_path / "none"), "--eval-only"])
    assert_clear_error(r)


def test_epoch_batches_cover_every_patch_once_with_little_padding() -> None:
    sizes = [int(s) for s in np.random.default_rng(0).integers(1, 30, 100)]
    pcfg = PretrainConfig(batch_size=8, bucket_batches=4)
    batches = epoch_batches(sizes, pcfg, torch.Generator().manual_seed(0))
    assert sorted(i for b in batches for i in b) == list(range(100)) and max(len(b) for b in batches) <= 8
    pad = sum(len(b) * max(sizes[i] for i in b) for b in batches)
    plain = PretrainConfig(batch_size=8, bucket_batches=0)
    pad_plain = sum(len(b) * max(sizes[i] for i in b) for b in epoch_batches(sizes, plain, torch.Generator()))
    assert pad < pad_plain


def test_world_patches_from_real_osm() -> None:
    from tests.data_required import require_data

    path = require_data("osm/helsinki.osm.pbf")
    src = open_source(f"world:12:4:{path}")
    assert len(src) == 12
    patches = [src[i] for i in range(len(src))]
    layers = {v.layer for p in patches for v in p}
    assert {"sd", "hd", "local"} <= layers
    for patch in patches:
        for v in patch:
            pts = np.asarray(v.points)
            assert np.all(np.abs(pts[:, 0]) <= DEFAULT_WINDOW.range_x + 1e-6)
            assert np.all(np.abs(pts[:, 1]) <= DEFAULT_WINDOW.range_y + 1e-6)
    again = open_source(f"world:12:4:{path}")[3]
    assert [np.asarray(v.points).tolist() for v in again] == [np.asarray(v.points).tolist() for v in patches[3]]
    packed = pack_maps(patches[:4], UVEConfig())
    assert packed.vec_mask.any()
    for bad in ("world:", "world:x:path", "world:0:" + str(path), "world:3:"):
        with pytest.raises(ValueError):
            open_source(bad)
    with pytest.raises(FileNotFoundError):
        open_source("world:3:/nonexistent/map.osm.pbf")
