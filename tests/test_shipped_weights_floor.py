"""The shipped mappers against a floor on the small PriorBench build's test split (places unseen in training),
so that weights that load and give finite outputs but map nothing (random, truncated, mis-keyed) are red.

Measured on the small build (format 5, seed 0; 245 test frames of Karlsruhe east and AV2 Pittsburgh) with
realistic priors only: SD, HD-EX `outdated`, and for priordrive the local maps `priordrive-nolocal` predicts on
the test split, other trips only. The two prior-taking models fine-tuned on the format 5 full build with the HD
prior's lines joined (`MapperConfig.join_hd_prior`), the baseline on format 4 (the same sweeps and GT), its
segmentation the mean of four mirrored views (`seg_flip_mean`) and its dividers and boundaries decoded from that
raster (`seg_decode_classes`), both chosen on the full build's val split; scored 2026-12-24:

    priordrive bench build --out S --size small --seed 0
    priordrive bench export-gt --data S --split test --out G
    priordrive predict --weights priordrive-nolocal --data S --split test --npz L --threads 1
    priordrive predict --weights NAME --data S --split test --out P --threads 1 [--local-priors L]
    priordrive eval --gt G --pred P --workers 1

    baseline    mAP 26.90   (ped_crossing 26.63, divider 27.32, boundary 26.75)
    priordrive  mAP 42.64   (ped_crossing 9.29, divider 60.47, boundary 58.15; with --local-priors L)
    priordrive-nolocal mAP 38.43 (ped_crossing 9.09, divider 52.67, boundary 53.51)
    random init mAP  0.00   (the baseline's configuration, torch seed 0, every fifth frame)

The test scores every fifth test frame (49 frames, one torch thread) the same way, in process: there the
baseline scores 28.60, priordrive 44.02 and priordrive-nolocal 37.98 (docs/results.md, "Shipped weights on the small build").
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from cli.app import app
from model.evaluation.evaluator import evaluate_checked
from model.evaluation.io import load_samples
from model.evaluation.samples import check_sample
from model.mapper.checkpoint import load_mapper
from model.mapper.train import predict, weights_dataset

STRIDE = 5  # every fifth test frame
# mAP as a fraction; measured on that subset: 0.2860, 0.4402 and 0.3798 (docstring)
FLOORS = {"baseline": 0.25, "priordrive": 0.38, "priordrive-nolocal": 0.33}


@pytest.fixture(scope="module")
def test_gt(small_bench: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("gt") / "gt.json"
    r = CliRunner().invoke(
        app, ["bench", "export-gt", "--data", str(small_bench), "--split", "test", "--out", str(out)]
    )
    assert r.exit_code == 0, r.output
    return out


@pytest.fixture(scope="module")
def local_maps(small_bench: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The no-local model's maps of the test split: the local layer a realistic prior-taking model gets."""
    out = tmp_path_factory.mktemp("local") / "local-test.npz"
    args = ["predict", "--weights", "priordrive-nolocal", "--data", str(small_bench), "--split", "test"]
    r = CliRunner().invoke(app, [*args, "--npz", str(out), "--threads", "1"])
    assert r.exit_code == 0, r.output
    return out


@pytest.fixture
def one_thread() -> Iterator[None]:
    """One torch thread: on the shared 2-core machine two threads cost ~5x the CPU time here."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.mark.parametrize("name", sorted(FLOORS))
def test_shipped_weights_score_above_their_floor(
    name: str, small_bench: Path, test_gt: Path, one_thread: None, request: pytest.FixtureRequest
) -> None:
    model, meta = load_mapper(name)
    local = [request.getfixturevalue("local_maps")] if "local" in model.cfg.priors else []
    ds = weights_dataset(small_bench, "test", model.cfg.priors, meta, local, join_hd_lines=model.cfg.join_hd_prior)
    assert len(ds) == 245  # the small build's test split (docs/priorbench.md, "small build: 671 frames")
    with torch.inference_mode():
        pred = predict(model, torch.utils.data.Subset(ds, range(0, len(ds), STRIDE)), batch_size=8)
    tokens = {s.token for s in pred}
    gt = [g for g in load_samples(test_gt, is_pred=False) if g.token in tokens]
    assert len(gt) == len(pred) == len(range(0, len(ds), STRIDE))
    result = evaluate_checked(gt, [check_sample(s, True, i) for i, s in enumerate(pred)])
    assert result.map >= FLOORS[name], (name, result.map, result.ap)
