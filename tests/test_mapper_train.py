"""Mapper training and prediction on a real (small) PriorBench build: the batch adapter, one short training
run with validation, determinism and resume, predict -> evaluator, and the CLI's bad-input errors."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from cli.app import app
from model.evaluation.evaluator import evaluate_checked
from model.evaluation.io import load_samples
from model.mapper.checkpoint import load_mapper, save_mapper
from model.mapper.config import MapperConfig
from model.mapper.data import priors_of, sweeps_of, targets_of
from model.mapper.experiments import Experiment, TrainConfig
from model.mapper.model import build_mapper
from model.mapper.train import dataset_for, epoch_order, pick_threads, predict, train, val_subset
from model.priorbench.torch_data import collate
from model.uve.config import UVEConfig
from model.weights import weights_dir
from tests.cli_checks import assert_clear_error

TINY = MapperConfig(
    name="tiny", bev_channels=(8, 16), dim=16, heads=2, decoder_layers=1, ffn_dim=32, num_queries=8,
    sample_points=2, uve=UVEConfig(dim=16, heads=2, intra_layers=1, inter_layers=1, max_vectors=32),
    max_prior_vectors=24, w_seg=0.5,
)  # fmt: skip
SCHEDULE = TrainConfig(epochs=2, batch_size=4, max_frames=8, val_every=1, val_frames=4, warmup_steps=2)


def tiny(priors: tuple[str, ...] = ()) -> Experiment:
    return Experiment("tiny", dataclasses.replace(TINY, priors=priors), SCHEDULE)


def test_batch_adapter(small_bench: Path) -> None:
    exp = tiny(("sd", "hd", "local"))
    ds = dataset_for(exp, small_bench, "test")
    batch = collate([ds[i] for i in range(4)])
    sweeps = sweeps_of(batch)
    assert len(sweeps) == 4 and all(s.shape[1] == 5 and len(s) > 1000 for s in sweeps)
    tg = targets_of(batch, exp.model)
    assert all(len(t.labels) == t.orders.shape[0] == t.order_mask.shape[0] for t in tg)
    assert any(len(t.labels) for t in tg)
    for t in tg:  # GT lies in the window: [0, 1] up to the clipping tolerance
        real = t.orders[t.order_mask]
        assert real.numel() == 0 or (float(real.min()) > -1e-3 and float(real.max()) < 1 + 1e-3)
    pb = priors_of(batch, exp.model)
    assert pb.xy.shape[1] <= exp.model.max_prior_vectors and pb.xy.shape[2:] == (exp.model.uve.num_points, 2)
    assert bool(pb.vec_mask.any()) and float(pb.xy[pb.vec_mask].abs().max()) <= 1.0 + 1e-3
    dirs = pb.dirs[pb.vec_mask].norm(dim=-1)
    assert bool(((dirs - 1).abs() < 1e-4).logical_or(dirs == 0).all())
    local = pb.source >= 2
    assert bool((pb.score_valid == (local & pb.vec_mask)).all())


def test_train_resume_predict_and_cli(small_bench: Path, tmp_path: Path) -> None:
    exp = tiny(("sd", "hd", "local"))
    torch.set_num_threads(1)
    full = train(exp, small_bench, tmp_path / "a", seed=3, progress=False)
    assert [h["epoch"] for h in full["history"]] == [1, 2]
    assert all("val_mAP" in h for h in full["history"])  # checked against the CLI's pipeline below
    log = [json.loads(line) for line in (tmp_path / "a" / "log.jsonl").read_text().splitlines()]
    assert len(log) == 2 and all(torch.isfinite(torch.tensor(r["loss_total"])) for r in log)
    # one epoch, then resume to two: the same weights as the uninterrupted run
    train(exp, small_bench, tmp_path / "b", seed=3, progress=False, stop_after=1)
    train(exp, small_bench, tmp_path / "b", seed=3, resume=True, progress=False)
    a, _ = load_mapper(tmp_path / "a")
    b, _ = load_mapper(tmp_path / "b")
    for (name, pa), pb in zip(a.state_dict().items(), b.state_dict().values(), strict=True):
        assert torch.allclose(pa, pb, atol=1e-6), name
    with pytest.raises(ValueError, match="another configuration"):
        train(exp, small_bench, tmp_path / "b", seed=4, resume=True, progress=False)
    # fine-tuning: a wider model starts from every tensor of the checkpoint that fits, and says so
    wide = dataclasses.replace(exp, model=dataclasses.replace(exp.model, seg_hidden=8))
    st = train(wide, small_bench, tmp_path / "ft", seed=3, progress=False, stop_after=1, init=tmp_path / "a")
    assert st["init"]["loaded"] > 0 and st["init"]["kept"] == 4  # the wider segmentation head's 2 convs
    with pytest.raises(ValueError, match="another configuration"):  # resuming without the same init
        train(wide, small_bench, tmp_path / "ft", seed=3, resume=True, progress=False)
    with pytest.raises(FileNotFoundError, match="--init"):
        train(wide, small_bench, tmp_path / "ft2", seed=3, progress=False, init=tmp_path / "nothing")

    runner = CliRunner()
    pred = tmp_path / "pred.json"
    args = ["predict", "--weights", str(tmp_path / "a"), "--data", str(small_bench), "--split", "val",
            "--out", str(pred), "--threads", "1"]  # fmt: skip
    r = runner.invoke(app, args)  # a local layer and no local-prior file: the stand-in is never taken silently
    assert r.exit_code == 2 and "--local-priors" in r.output and "Traceback" not in r.output, r.output
    r = runner.invoke(app, [*args, "--standin-local", "--hd-mode", "recent"])
    assert r.exit_code == 2 and "--hd-mode" in r.output and "Traceback" not in r.output, r.output
    r = runner.invoke(app, [*args, "--standin-local", "--hd-mode", "outdated", "--other-trips-only"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, [*args, "--standin-local"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, [*args, "--standin-local", "--decode", "raster"])
    assert r.exit_code == 2 and "--decode" in r.output and "Traceback" not in r.output, r.output
    r = runner.invoke(app, [*args, "--standin-local", "--seg-classes", "centerline"])
    assert r.exit_code == 2 and "--seg-classes" in r.output and "Traceback" not in r.output, r.output
    r = runner.invoke(app, [*args, "--standin-local", "--seg-threshold", "0.7"])
    assert r.exit_code == 2 and "--seg-threshold needs" in r.output and "Traceback" not in r.output, r.output
    r = runner.invoke(app, [*args, "--standin-local", "--seg-classes", "divider", "--seg-threshold", "1.5"])
    assert r.exit_code == 2 and "--seg-threshold" in r.output and "Traceback" not in r.output, r.output
    seg_pred = tmp_path / "seg.json"
    r = runner.invoke(app, [*args[:-4], "--out", str(seg_pred), "--threads", "1", "--standin-local", "--decode",
                            "segmentation", "--seg-flip-mean"])  # fmt: skip
    assert r.exit_code == 0, r.output
    assert len(load_samples(seg_pred, is_pred=True)) == len(load_samples(pred, is_pred=True))
    samples = load_samples(pred, is_pred=True)
    assert len(samples) == json.loads((small_bench / "manifest.json").read_text())["splits"]["val"]["frames"]
    gt = tmp_path / "gt.json"
    r = runner.invoke(app, ["bench", "export-gt", "--data", str(small_bench), "--split", "val", "--out", str(gt)])
    assert r.exit_code == 0, r.output
    res = tmp_path / "res.json"
    r = runner.invoke(app, ["eval", "--gt", str(gt), "--pred", str(pred), "--out", str(res), "--workers", "1"])
    assert r.exit_code == 0, r.output
    gt_samples = load_samples(gt, is_pred=False)
    cli_map = json.loads(res.read_text())["mAP"]
    assert cli_map == pytest.approx(evaluate_checked(gt_samples, samples).map, abs=1e-9)
    # training's validation (first val_frames val frames, in process) and predict -> export-gt -> eval agree
    first = {s.token for s in samples[: SCHEDULE.val_frames]}
    sub = evaluate_checked([g for g in gt_samples if g.token in first], [s for s in samples if s.token in first])
    assert full["history"][-1]["val_mAP"] == pytest.approx(100 * sub.map, abs=0.005)
    r = runner.invoke(app, ["predict", "--weights", str(tmp_path / "a"), "--data", str(small_bench), "--split", "val",
                            "--out", str(pred), "--no-priors"])  # fmt: skip
    assert r.exit_code == 0, r.output
    # the loop: a trained mapper's predictions of every frame become the local priors
    npz = tmp_path / "local.npz"
    r = runner.invoke(app, ["predict", "--weights", str(tmp_path / "a"), "--data", str(small_bench), "--split", "all",
                            "--npz", str(npz), "--no-priors"])  # fmt: skip
    assert r.exit_code == 0, r.output
    ds = dataset_for(exp, small_bench, "test", [npz])
    stand_in = dataset_for(exp, small_bench, "test")
    item = next(ds[i] for i in range(len(ds)) if len(ds.reader.frame(int(ds.ids[i])).local_keys))
    fid = int(item.frame_id)
    pts, _, scores = ds.reader.predicted(fid)
    assert 0 < len(scores) <= exp.model.topk
    assert not torch.equal(torch.as_tensor(pts[:1]), torch.as_tensor(stand_in.reader.predicted(fid)[0][:1]))
    drop = dataclasses.replace(exp, train=dataclasses.replace(exp.train, hd_drop_p=0.5))  # HD withheld from half
    st = train(drop, small_bench, tmp_path / "c", seed=3, progress=False, stop_after=1, local_predictions=[npz])
    assert torch.isfinite(torch.tensor(st["history"][-1]["loss_total"]))
    with pytest.raises(ValueError, match="another configuration"):  # resuming with other local priors
        train(drop, small_bench, tmp_path / "c", seed=3, resume=True, progress=False)
    with pytest.raises(ValueError, match="hd_drop_p"):  # a model without an HD layer has nothing to withhold
        train(dataclasses.replace(tiny(), train=drop.train), small_bench, tmp_path / "d", progress=False)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["train", "--config", "nope", "--data", "X", "--out", "Y"], "unknown experiment"),
        (["train", "--config", "baseline", "--data", "/nonexistent", "--out", "Y"], "not a PriorBench dataset"),
        (
            ["predict", "--weights", "/nonexistent", "--data", "X", "--split", "val", "--out", "p.json"],
            "no mapper checkpoint",
        ),
    ],
)
def test_cli_bad_input(args: list[str], message: str) -> None:
    r = CliRunner().invoke(app, args)
    assert_clear_error(r, message)


def test_predict_rejects_foreign_priors(small_bench: Path, tmp_path: Path) -> None:
    exp = dataclasses.replace(tiny(), train=dataclasses.replace(SCHEDULE, epochs=1, val_every=5, max_frames=4))
    train(exp, small_bench, tmp_path / "base", seed=0, progress=False)
    runner = CliRunner()
    base = [
        "predict",
        "--weights",
        str(tmp_path / "base"),
        "--data",
        str(small_bench),
        "--out",
        str(tmp_path / "p.json"),
    ]
    r = runner.invoke(app, [*base, "--split", "val", "--priors", "sd"])
    assert_clear_error(r, "not among this model's prior layers")
    r = runner.invoke(app, [*base, "--split", "nosuch"])
    assert_clear_error(r, "nosuch")


def test_model_and_dataset_windows_must_agree(small_bench: Path, tmp_path: Path) -> None:
    big = dataclasses.replace(TINY, range_x=60.0, range_y=30.0)
    with pytest.raises(ValueError, match="window"):
        train(Experiment("big", big, SCHEDULE), small_bench, tmp_path / "t", seed=0, progress=False)
    save_mapper(tmp_path / "big", build_mapper(big), {"seed": 0})
    r = CliRunner().invoke(app, ["predict", "--weights", str(tmp_path / "big"), "--data", str(small_bench),
                                 "--split", "val", "--out", str(tmp_path / "p.json")])  # fmt: skip
    assert r.exit_code == 2 and "120 x 60 m" in r.output and "Traceback" not in r.output, r.output


def test_world_balanced_epoch_order(small_bench: Path) -> None:
    ds = dataset_for(tiny(), small_bench, "train")
    trips = ds.reader.manifest["trips"]
    world = [trips[ds.reader.meta(int(f))[2]]["world"] for f in ds.ids]
    counts = {w: world.count(w) for w in set(world)}
    assert len(counts) >= 2 and max(counts.values()) > 1.5 * min(counts.values())  # unbalanced to start with
    n = 4000
    order = epoch_order(ds, n, torch.Generator().manual_seed(3), balance=True)
    assert order == epoch_order(ds, n, torch.Generator().manual_seed(3), balance=True)
    drawn = [world[i] for i in order]
    for w in counts:  # every world about equally often, whatever its frame count
        assert abs(drawn.count(w) / n - 1 / len(counts)) < 0.05
    plain = epoch_order(ds, len(ds), torch.Generator().manual_seed(3), balance=False)
    assert sorted(plain) == list(range(len(ds)))  # a permutation without balancing


@pytest.mark.parametrize("name", ["baseline", "priordrive"])
def test_shipped_weights_load_and_predict(name: str, small_bench: Path) -> None:
    model, meta = load_mapper(name)  # from weights/, no network
    card = (weights_dir() / name / "MODEL_CARD.md").read_text()
    seed = meta["seed"]
    assert re.search(rf"--out\s+runs/\S+-s{seed}\s+--seed\s+{seed}\b", card)  # the card's training run is this one
    exp = Experiment(name, model.cfg, SCHEDULE)
    ds = dataset_for(exp, small_bench, "test")
    out = predict(model, torch.utils.data.Subset(ds, range(4)), batch_size=2)
    assert len(out) == 4 and all(np.isfinite(np.asarray(s.scores)).all() for s in out)
    assert all(len(s.labels) <= model.cfg.topk for s in out)


def test_pick_threads_backs_off_when_others_run() -> None:
    assert pick_threads(2, cores=2, load=2.2) == 2  # only this process: keep both cores
    assert pick_threads(2, cores=2, load=4.0) == 1  # two more runnable tasks elsewhere: one thread
    assert pick_threads(1, cores=2, load=1.3) == 2  # back to both when the others are gone
    assert pick_threads(1, cores=2, load=2.0) == 1


def test_val_subset_spreads_over_the_split() -> None:
    assert val_subset(10, 300, True) == list(range(10))
    assert val_subset(1000, 4, False) == [0, 1, 2, 3]
    spread = val_subset(1000, 4, True)
    assert spread == [0, 333, 666, 999]
