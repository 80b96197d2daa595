"""Mapper smoke tests on a tiny configuration: shapes, gradients, matching edge cases, overfitting,
checkpoint round trip, every HPQuery mode and the MLP prior encoder (timm-style parametrized)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from model.conventions import LAYER_HD, LAYER_IDS, LAYER_LOCAL, LAYER_SD
from model.mapper.bev import pillarize
from model.mapper.checkpoint import load_mapper, save_mapper
from model.mapper.config import MapperConfig
from model.mapper.criterion import Targets, best_orders, criterion, match, order_distance, seg_targets, targets_from_gt
from model.mapper.data import augment, draw_augmentation, withhold_layer
from model.mapper.experiments import TrainConfig
from model.mapper.model import build_mapper, postprocess, to_metres, to_unit
from model.priorbench.torch_data import Batch
from model.priors.packing import PaddedPriors, to_prior_batch
from model.uve.config import UVEConfig
from model.uve.packing import PriorVector, pack_maps
from model.worlds.gt import PAD_VALUE, target_orders

TINY_UVE = UVEConfig(dim=16, heads=2, intra_layers=1, inter_layers=1, max_vectors=16)


def tiny(**kw: object) -> MapperConfig:
    base: dict[str, object] = dict(
        range_x=8.0, range_y=4.0, cell_m=0.5, bev_channels=(8, 16), out_stride=2, dim=16, heads=2,
        decoder_layers=2, ffn_dim=32, num_queries=6, num_points=5, sample_points=2, topk=10, dropout=0.0,
        uve=TINY_UVE, max_prior_vectors=16,
    )  # fmt: skip
    base.update(kw)
    return MapperConfig(**base)  # type: ignore[arg-type]


def sweep(cfg: MapperConfig, n: int, seed: int) -> torch.Tensor:
    """(n, 5) x, y, z, intensity, lag (0 ... 0.4 s in 0.1 s steps), as an accumulated PriorBench frame."""
    g = torch.Generator().manual_seed(seed)
    xy = (torch.rand(n, 2, generator=g) * 2 - 1) * torch.tensor([cfg.range_x, cfg.range_y]) * 1.2
    lag = torch.randint(0, 5, (n, 1), generator=g).float() * 0.1
    return torch.cat([xy, torch.randn(n, 1, generator=g) * 0.05, torch.rand(n, 1, generator=g), lag], 1)


def line_targets(cfg: MapperConfig, lines_m: list[np.ndarray], labels: list[int]) -> Targets:
    if not lines_m:
        return targets_from_gt(np.zeros(0), np.zeros((0, 2, cfg.num_points, 2)), np.zeros((0, 2), bool), cfg)
    pts = np.stack(lines_m)  # (G, P, 2)
    orders = np.stack([pts, pts[:, ::-1]], axis=1)  # (G, 2, P, 2)
    return targets_from_gt(np.array(labels), orders, np.ones((len(labels), 2), bool), cfg)


def straight(cfg: MapperConfig, y: float) -> np.ndarray:
    return np.stack([np.linspace(-6, 6, cfg.num_points), np.full(cfg.num_points, y)], axis=1)


def priors_for(cfg: MapperConfig, b: int, counts: list[int]) -> object:
    rng = np.random.default_rng(0)
    maps = [
        [PriorVector(rng.uniform(-4, 4, (7, 2)), ["divider", "centerline", "boundary"][i % 3],
                     layer=["hd", "sd", "local"][i % 3], score=0.5 if i % 3 == 2 else None) for i in range(n)]
        for n in counts[:b]
    ]  # fmt: skip
    return pack_maps(maps, cfg.uve)


MODES = [
    dict(),
    dict(priors=("sd", "hd", "local"), hpquery="concat"),
    dict(priors=("sd", "hd", "local"), hpquery="add"),
    dict(priors=("sd", "hd", "local"), hpquery="replace"),
    dict(priors=("sd", "hd", "local"), hpquery="concat", prior_encoder="mlp"),
    dict(aux_queries=8, aux_repeat=2),
    dict(priors=("sd", "hd", "local"), hpquery="concat", aux_queries=8, aux_repeat=3),
    dict(fine_bev=True, seg_hidden=8),
]


@pytest.mark.parametrize(
    "kw", MODES, ids=["baseline", "concat", "add", "replace", "mlp", "o2m", "concat-o2m", "fine-bev"]
)
def test_forward_backward_every_parameter(kw: dict[str, object]) -> None:
    torch.manual_seed(0)
    cfg = tiny(**kw)
    model = build_mapper(cfg)
    priors = priors_for(cfg, 2, [4, 0]) if cfg.uses_priors else None  # one sample without any prior
    out = model([sweep(cfg, 500, 0), sweep(cfg, 300, 1)], priors)  # type: ignore[arg-type]
    q = cfg.num_queries + (4 if cfg.uses_priors and cfg.hpquery == "concat" else 0)
    assert out.logits[-1].shape == (2, q, cfg.num_classes)
    assert out.points[-1].shape == (2, q, cfg.num_points, 2)
    assert len(out.logits) == cfg.decoder_layers
    tg = [line_targets(cfg, [straight(cfg, 1.0), straight(cfg, -2.0)], [1, 2]), line_targets(cfg, [], [])]
    losses = criterion(out, tg, cfg)
    assert all(torch.isfinite(v) for v in losses.values())
    losses["total"].backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    # A "replace"/"add" mapper has no concat rows; the sample without priors still trains every other part.
    assert missing == [], missing


def test_one_to_many_group_trains_only() -> None:
    torch.manual_seed(0)
    cfg = tiny(aux_queries=8, aux_repeat=2)
    model = build_mapper(cfg)
    out = model([sweep(cfg, 300, 0)])
    assert out.aux is not None and out.aux.logits[-1].shape == (1, 8, cfg.num_classes) and out.aux.seg is None
    tg = [line_targets(cfg, [straight(cfg, 1.0), straight(cfg, -2.0), straight(cfg, 3.0)], [1, 2, 1])]
    parts = criterion(out, tg, cfg)
    main = cfg.w_cls * parts["cls"] + cfg.w_pts * parts["pts"] + cfg.w_dir * parts["dir"] + cfg.w_seg * parts["seg"]
    aux = cfg.w_cls * parts["aux_cls"] + cfg.w_pts * parts["aux_pts"] + cfg.w_dir * parts["aux_dir"]
    assert float(parts["total"].detach()) == pytest.approx(float((main + cfg.w_aux * aux).detach()), rel=1e-5)
    # 3 GT x 2 repeats = 6 matched aux queries per layer: the point loss is normalised by those 6 elements
    assert float(parts["aux_pts"].detach()) > 0
    with torch.no_grad():
        assert model.eval()([sweep(cfg, 300, 0)]).aux is None  # inference decodes the main group only


def test_points_stay_in_window_and_postprocess_in_metres() -> None:
    cfg = tiny()
    model = build_mapper(cfg).eval()
    with torch.no_grad():
        out = model([sweep(cfg, 400, 2)])
    assert float(out.points[-1].min()) >= 0 and float(out.points[-1].max()) <= 1
    det = postprocess(out, cfg)[0]
    assert len(det.scores) == cfg.topk and bool((det.scores[:-1] >= det.scores[1:]).all())
    assert det.points.shape == (cfg.topk, cfg.num_points, 2)
    assert float(det.points[..., 0].abs().max()) <= cfg.range_x + 1e-4
    m = torch.tensor([[cfg.range_x, -cfg.range_y], [0.0, 0.0]])
    assert torch.allclose(to_metres(to_unit(m, cfg), cfg), m)


def test_precomputed_bev_and_missing_priors() -> None:
    cfg = tiny()
    model = build_mapper(cfg)
    h, w = cfg.bev_hw
    out = model(bev=torch.randn(3, cfg.dim, h, w))
    assert out.logits[-1].shape[0] == 3
    with pytest.raises(ValueError):
        model()
    pcfg = tiny(priors=("hd",))
    with pytest.raises(ValueError, match="PriorBatch"):
        build_mapper(pcfg)([sweep(pcfg, 10, 0)])


def test_matcher_edge_cases() -> None:
    cfg = tiny()
    logits = torch.randn(cfg.num_queries, cfg.num_classes)
    points = torch.rand(cfg.num_queries, cfg.num_points, 2)
    valid = torch.ones(cfg.num_queries, dtype=torch.bool)
    qi, gi = match(logits, points, valid, line_targets(cfg, [], []), cfg)
    assert len(qi) == len(gi) == 0
    many = [straight(cfg, y) for y in np.linspace(-3.5, 3.5, cfg.num_queries + 3)]  # more GT than queries
    qi, gi = match(logits, points, valid, line_targets(cfg, many, [1] * len(many)), cfg)
    assert len(qi) == cfg.num_queries and len(set(qi.tolist())) == cfg.num_queries
    assert len(set(gi.tolist())) == cfg.num_queries
    valid[:4] = False  # invalid queries are never matched
    qi, _ = match(logits, points, valid, line_targets(cfg, many[:2], [1, 1]), cfg)
    assert set(qi.tolist()) <= set(range(4, cfg.num_queries))
    # the matcher prefers the query whose points lie on the GT, in either direction
    pts = points.clone()
    pts[5] = to_unit(torch.as_tensor(straight(cfg, 1.0)[::-1].copy(), dtype=torch.float32), cfg)
    qi, gi = match(
        torch.zeros_like(logits), pts, torch.ones_like(valid), line_targets(cfg, [straight(cfg, 1.0)], [1]), cfg
    )
    assert qi.tolist() == [5] and gi.tolist() == [0]


def test_loss_decreases_on_overfit_batch() -> None:
    torch.manual_seed(0)
    cfg = tiny(priors=("hd",), w_seg=0.5)
    model = build_mapper(cfg)
    sweeps = [sweep(cfg, 400, 3), sweep(cfg, 400, 4)]
    priors = priors_for(cfg, 2, [3, 2])
    tg = [line_targets(cfg, [straight(cfg, 1.0), straight(cfg, -2.5)], [1, 2]),
          line_targets(cfg, [straight(cfg, 0.0)], [0])]  # fmt: skip
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    first = last = 0.0
    for step in range(60):
        loss = criterion(model(sweeps, priors), tg, cfg)["total"]  # type: ignore[arg-type]
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = loss.item() if step == 0 else first
        last = loss.item()
    assert last < 0.5 * first, (first, last)


def test_checkpoint_round_trip(tmp_path: Path) -> None:
    torch.manual_seed(1)
    cfg = tiny(priors=("sd", "hd"), hpquery="concat")
    model = build_mapper(cfg).eval()
    priors = priors_for(cfg, 1, [5])
    sw = [sweep(cfg, 300, 5)]
    with torch.no_grad():
        a = model(sw, priors)  # type: ignore[arg-type]
    save_mapper(tmp_path / "ck", model, {"note": "test"})
    back, meta = load_mapper(tmp_path / "ck")
    with torch.no_grad():
        b = back(sw, priors)  # type: ignore[arg-type]
    assert meta == {"note": "test"} and back.cfg == model.cfg
    assert torch.equal(a.logits[-1], b.logits[-1]) and torch.equal(a.points[-1], b.points[-1])
    with pytest.raises(FileNotFoundError, match="no mapper checkpoint"):
        load_mapper(tmp_path / "nothing")


@pytest.mark.parametrize("mode", ["add", "replace", "concat"])
def test_hpquery_modes_train_without_nan(mode: str) -> None:
    torch.manual_seed(2)
    cfg = tiny(priors=("sd", "hd", "local"), hpquery=mode)
    model = build_mapper(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    priors = priors_for(cfg, 2, [9, 1])
    tg = [line_targets(cfg, [straight(cfg, 1.0)], [1]), line_targets(cfg, [straight(cfg, -1.0)], [2])]
    for _ in range(4):
        loss = criterion(model([sweep(cfg, 200, 6), sweep(cfg, 200, 7)], priors), tg, cfg)["total"]  # type: ignore[arg-type]
        opt.zero_grad()
        loss.backward()
        opt.step()
        assert torch.isfinite(loss)
    assert all(torch.isfinite(p).all() for p in model.parameters())


def test_seg_targets_mark_the_line() -> None:
    cfg = tiny()
    t = line_targets(cfg, [straight(cfg, 0.0)], [1])
    seg = seg_targets([t], cfg, cfg.bev_hw)
    h, w = cfg.bev_hw
    assert seg.shape == (1, cfg.num_classes, h, w)
    assert seg[0, 1, :, w // 2].sum() > 0 and seg[0, 0].sum() == 0 and seg[0, 1, :, 0].sum() == 0


def test_config_rejects_bad_values() -> None:
    for kw in (dict(hpquery="mix"), dict(prior_encoder="cnn"), dict(priors=("osm",)), dict(dim=30, heads=4),
               dict(aux_queries=8), dict(aux_repeat=2), dict(aux_queries=-1, aux_repeat=-1),
               dict(fine_bev=True, out_stride=1)):  # fmt: skip
        with pytest.raises(ValueError):
            tiny(**kw)
    assert MapperConfig.from_dict(tiny(priors=("sd",)).to_dict()) == tiny(priors=("sd",))


def test_fine_bev_starts_as_the_upsampled_coarse_model() -> None:
    """A fine_bev model given a coarse checkpoint's tensors (``train --init``) puts out the coarse FPN output
    upsampled 2x (its extra lateral starts at zero) and samples the BEV at the same offsets in metres."""
    torch.manual_seed(0)
    coarse, fine = build_mapper(tiny()), build_mapper(tiny(fine_bev=True))
    fine.load_state_dict(coarse.state_dict(), strict=False)
    coarse.eval(), fine.eval()
    cfg = coarse.cfg
    assert fine.cfg.bev_hw == (2 * coarse.cfg.bev_hw[0], 2 * coarse.cfg.bev_hw[1])
    scales = [m.offset_scale for model in (coarse, fine) for m in model.modules() if hasattr(m, "offset_scale")]
    assert len(set(scales)) == 1 and len(scales) == 2 * cfg.decoder_layers
    pillars = pillarize([sweep(cfg, 500, 0)], cfg)
    seen: list[torch.Tensor] = []
    coarse.bev.out.register_forward_pre_hook(lambda _m, args: seen.append(args[0]))
    with torch.no_grad():
        coarse.bev(pillars)  # (1, C, h, w) FPN output before the last conv, in seen
        up = torch.nn.functional.interpolate(seen[0], scale_factor=2, mode="bilinear", align_corners=False)
        assert torch.allclose(fine.bev(pillars), coarse.bev.out(up), atol=1e-6)


@pytest.mark.parametrize("mode", ["concat", "add", "replace"])
def test_prior_rows_start_at_their_priors(mode: str) -> None:
    torch.manual_seed(0)
    cfg = tiny(priors=("sd", "hd", "local"), hpquery=mode, num_points=TINY_UVE.num_points)
    model = build_mapper(cfg).eval()
    priors = priors_for(cfg, 2, [4, 0])
    sweeps = [sweep(cfg, 500, 0), sweep(cfg, 300, 1)]
    out = model(sweeps, priors)  # type: ignore[arg-type]
    # Refinement heads start at the identity, so layer 0's points are the reference points.
    first = 0 if mode != "concat" else cfg.num_queries
    metres = to_metres(out.points[0][0, first : first + 4], cfg)  # (4, P, 2)
    expect = priors.xy[0, :4] * torch.tensor([TINY_UVE.range_x, TINY_UVE.range_y])  # type: ignore[attr-defined]
    lim = torch.tensor([cfg.range_x, cfg.range_y])
    assert torch.allclose(metres, expect.clamp(-lim, lim), atol=1e-3)
    # the rows without a prior (the second sample has none) keep the learned head's reference points
    assert not torch.allclose(out.points[0][1, first : first + 1], out.points[0][0, first : first + 1])
    off = build_mapper(cfg.__class__(**{**cfg.to_dict(), "uve": cfg.uve, "prior_reference": False}))
    off.load_state_dict(model.state_dict())
    metres_off = to_metres(off.eval()(sweeps, priors).points[0][0, first : first + 4], cfg)  # type: ignore[arg-type]
    assert not torch.allclose(metres_off, expect.clamp(-lim, lim), atol=1e-1)


def _random_targets(cfg: MapperConfig, rng: np.random.Generator, n: int) -> Targets:
    """Random GT: wavy lines and closed quads (crossings) inside the window, some touching its edges."""
    lines, labels = [], []
    t = np.linspace(0, 1, cfg.num_points)
    for k in range(n):
        if k % 3 == 0:
            c = rng.uniform([-cfg.range_x, -cfg.range_y], [cfg.range_x, cfg.range_y])
            quad = c + rng.uniform(-4, 4, (4, 2))
            ring = np.concatenate([quad, quad[:1]])
            s = np.linspace(0, 4, cfg.num_points)
            pts = np.stack([np.interp(s, np.arange(5), ring[:, j]) for j in (0, 1)], 1)
            labels.append(0)
        else:
            x = -cfg.range_x + t * rng.uniform(5, 2 * cfg.range_x)
            pts = np.stack([x, rng.uniform(-cfg.range_y, cfg.range_y) + 2 * np.sin(5 * t)], 1)
            labels.append(1 + k % 2)
        lines.append(np.clip(pts, [-cfg.range_x, -cfg.range_y], [cfg.range_x, cfg.range_y]))
    closed = np.array(labels) == 0
    orders, mask = target_orders(np.array(lines).reshape(n, cfg.num_points, 2), closed)
    return targets_from_gt(np.array(labels), orders, mask, cfg)


def test_seg_targets_equal_the_all_cells_raster() -> None:
    cfg = tiny()
    rng = np.random.default_rng(3)
    h, w = cfg.bev_hw
    scale = torch.tensor([2 * cfg.range_x, 2 * cfg.range_y])
    cu, cv = (torch.arange(h) + 0.5) / h, (torch.arange(w) + 0.5) / w
    c = torch.stack(torch.meshgrid(cu, cv, indexing="ij"), -1).view(-1, 2) * scale  # every cell centre
    half = cfg.seg_line_width_m / 2 + cfg.range_x / h
    for n in (0, 1, 7, 25):
        t = _random_targets(cfg, rng, n)
        got = seg_targets([t], cfg, (h, w))[0]
        want = torch.zeros_like(got).view(cfg.num_classes, -1)
        for g in range(n):
            p = t.orders[g, 0] * scale
            a, ab = p[:-1], p[1:] - p[:-1]
            tp = (((c[:, None] - a) * ab).sum(-1) / (ab * ab).sum(-1).clamp(min=1e-9)).clamp(0, 1)
            near = ((c[:, None] - (a + tp[..., None] * ab)).norm(dim=-1) <= half).any(1)
            want[int(t.labels[g])] = torch.maximum(want[int(t.labels[g])], near.float())
        assert torch.equal(got.view(cfg.num_classes, -1), want), n


def test_order_distance_equals_the_all_orders_minimum() -> None:
    cfg = tiny()
    rng = np.random.default_rng(4)
    t = _random_targets(cfg, rng, 9)
    pred = torch.rand(cfg.num_queries, cfg.num_points, 2)
    full = (pred[:, None, None] - t.orders[None]).abs().sum(-1).mean(-1)  # (Q, G, O)
    want = full.masked_fill(~t.order_mask[None], float("inf")).min(-1).values
    assert torch.allclose(order_distance(pred, t), want, rtol=0, atol=1e-6)
    matched = torch.rand(9, cfg.num_points, 2)  # one prediction per GT
    per = (matched[:, None] - t.orders).abs().sum(-1).mean(-1)  # (G, O)
    assert torch.equal(best_orders(matched, t.orders, t.order_mask),
                       per.masked_fill(~t.order_mask, float("inf")).argmin(-1))  # fmt: skip


def test_large_window_experiments_build_with_the_pretrained_uve() -> None:
    from model.mapper.experiments import get

    for name in ("baseline-large-short", "priordrive-large-short"):
        cfg = get(name).model
        assert (cfg.range_x, cfg.range_y, cfg.cell_m) == (60.0, 30.0, 0.5) and cfg.bev_hw == (120, 60)
        model = build_mapper(cfg)  # priordrive-large loads weights/uve, pre-trained on 60 x 30 m patches
        out = model([sweep(cfg, 500, 1)], priors_for(cfg, 1, [4]) if cfg.uses_priors else None)
        assert out.logits[-1].shape[1] >= cfg.num_queries and torch.isfinite(out.points[-1]).all()


def _batch(sweep: torch.Tensor, gt_points: torch.Tensor, gt_orders: torch.Tensor, prior_points: torch.Tensor,
           prior_mask: torch.Tensor) -> Batch:  # fmt: skip
    b, m = prior_mask.shape
    ids = torch.zeros(b, m, dtype=torch.long)
    priors = PaddedPriors(prior_points, ids, ids, ids, torch.zeros(b, m), torch.zeros(b, m), prior_mask, prior_mask)
    g = gt_points.shape[1]
    return Batch(["a", "b"][:b], ["t"] * b, torch.zeros(b, dtype=torch.long), torch.zeros(b, dtype=torch.long),
                 torch.zeros(b, 3, dtype=torch.float64), sweep, torch.ones(sweep.shape[:2], dtype=torch.bool),
                 gt_points, torch.zeros(b, g, dtype=torch.long), gt_orders, torch.ones(gt_orders.shape[:3], dtype=torch.bool),
                 torch.ones(b, g, dtype=torch.bool), [[] for _ in range(b)], priors)  # fmt: skip


def test_augment_mirrors_everything_and_moves_only_the_priors() -> None:
    g = torch.Generator().manual_seed(0)
    mask = torch.tensor([[True, True, False, False], [True, False, False, False]])
    batch = _batch(torch.randn(2, 7, 5, generator=g), torch.randn(2, 3, 4, 2, generator=g),
                   torch.randn(2, 3, 6, 4, 2, generator=g), torch.randn(2, 4, 4, 2, generator=g), mask)  # fmt: skip

    def fields(b: Batch) -> dict[str, torch.Tensor]:
        return {"sweep": b.sweep.clone(), "gt_points": b.gt_points.clone(), "gt_orders": b.gt_orders.clone(),
                "prior_points": b.priors.points.clone()}  # fmt: skip

    orig = fields(batch)
    fy, fx = torch.tensor([True, False]), torch.tensor([True, True])
    none = torch.zeros(2, 2), torch.zeros(2)
    augment(batch, fy, fx, *none)
    assert torch.equal(batch.sweep[0, :, :2], -orig["sweep"][0, :, :2])  # both axes mirrored
    assert torch.equal(batch.sweep[1, :, 0], -orig["sweep"][1, :, 0])
    assert torch.equal(batch.sweep[1, :, 1], orig["sweep"][1, :, 1])
    assert torch.equal(batch.sweep[..., 2:], orig["sweep"][..., 2:])  # z, intensity, lag untouched
    augment(batch, fy, fx, *none)
    now = fields(batch)
    assert all(torch.equal(now[k], orig[k]) for k in orig)  # a mirror twice is the identity
    shift, rot = torch.tensor([[1.0, -2.0], [0.0, 0.0]]), torch.tensor([math.pi / 2, 0.0])
    augment(batch, torch.zeros(2, dtype=torch.bool), torch.zeros(2, dtype=torch.bool), shift, rot)
    x, y = orig["prior_points"][0, 0].unbind(-1)
    pp = batch.priors.points
    assert torch.allclose(pp[0, 0], torch.stack([-y + 1.0, x - 2.0], -1), atol=1e-6)
    assert torch.equal(pp[0, 2:], orig["prior_points"][0, 2:])  # padding stays
    assert torch.equal(pp[1], orig["prior_points"][1]) and torch.equal(batch.sweep, orig["sweep"])
    assert torch.equal(batch.gt_orders, orig["gt_orders"])
    a = draw_augmentation(4, 0.5, 0.3, 1.0, torch.Generator().manual_seed(5))
    b = draw_augmentation(4, 0.5, 0.3, 1.0, torch.Generator().manual_seed(5))
    assert all(torch.equal(u, v) for u, v in zip(a, b, strict=True))


def test_pillarize_lag_channel_and_the_six_feature_config() -> None:
    cfg = tiny()
    assert cfg.lag_feature and cfg.pillar_features == 7
    h, w = cfg.grid_hw
    # Two points in one cell (lags 0.1 and 0.3), one in another (lag 0): the mean lag per cell.
    pts = torch.tensor([[0.1, 0.1, 0.0, 0.5, 0.1], [0.2, 0.2, 0.0, 0.5, 0.3], [-3.1, 2.1, 0.0, 0.5, 0.0]])
    grid = pillarize([pts], cfg)
    assert grid.shape == (1, 7, h, w)
    ix, iy = int((0.1 + cfg.range_x) / cfg.cell_m), int((0.1 + cfg.range_y) / cfg.cell_m)
    assert grid[0, 6, ix, iy].item() == pytest.approx(0.2)
    assert grid[0, 6].sum().item() == pytest.approx(0.2)  # the lag-0 cell adds nothing, empty cells are 0
    # A 4-column sweep (format-1 data) reads lag 0; the other six features do not see the lag column.
    four = pillarize([pts[:, :4]], cfg)
    assert torch.equal(four[:, :6], grid[:, :6]) and four[0, 6].abs().sum() == 0
    old = tiny(lag_feature=False)
    assert old.pillar_features == 6 and torch.equal(pillarize([pts], old), grid[:, :6])
    # A config saved before the lag channel existed loads with six features (and the encoder stem to match).
    saved = {k: v for k, v in old.to_dict().items() if k != "lag_feature"}
    assert MapperConfig.from_dict(saved).pillar_features == 6
    assert build_mapper(MapperConfig.from_dict(saved)).bev.stem[0].in_channels == 6
    assert build_mapper(cfg).bev.stem[0].in_channels == 7


# both shipped mappers were trained on accumulated sweeps with the lag channel
@pytest.mark.parametrize(("name", "features"), [("baseline", 7), ("priordrive", 7)])
def test_shipped_weights_load_and_run_on_accumulated_sweeps(name: str, features: int) -> None:
    model, _ = load_mapper(name)
    assert model.cfg.pillar_features == features
    priors = priors_for(model.cfg, 1, [3]) if model.cfg.uses_priors else None
    with torch.no_grad():
        out = model([sweep(model.cfg, 2000, 0)], priors)
    assert torch.isfinite(out.points[-1]).all() and out.logits[-1].shape[1] >= model.cfg.num_queries


def test_augment_turns_the_whole_frame_and_keeps_padding() -> None:
    g = torch.Generator().manual_seed(1)
    mask = torch.tensor([[True, False]])
    batch = _batch(torch.randn(1, 6, 5, generator=g), torch.randn(1, 2, 4, 2, generator=g),
                   torch.randn(1, 2, 3, 4, 2, generator=g), torch.randn(1, 2, 4, 2, generator=g), mask)  # fmt: skip
    batch.gt_order_mask[0, 1, 2] = False
    batch.gt_orders[0, 1, 2] = PAD_VALUE
    before = batch.sweep.clone(), batch.gt_orders.clone(), batch.priors.points.clone()
    no = torch.zeros(1, dtype=torch.bool)
    augment(batch, no, no, torch.zeros(1, 2), torch.zeros(1), torch.tensor([math.pi / 2]))
    x, y = before[0][0, :, 0], before[0][0, :, 1]
    assert torch.allclose(batch.sweep[0, :, :2], torch.stack([-y, x], -1), atol=1e-6)
    assert torch.equal(batch.sweep[..., 2:], before[0][..., 2:])
    ox, oy = before[1][0, 0, 0].unbind(-1)
    assert torch.allclose(batch.gt_orders[0, 0, 0], torch.stack([-oy, ox], -1), atol=1e-6)
    assert torch.equal(batch.gt_orders[0, 1, 2], before[1][0, 1, 2])  # an unused order keeps its padding
    px, py = before[2][0, 0].unbind(-1)
    assert torch.allclose(batch.priors.points[0, 0], torch.stack([-py, px], -1), atol=1e-6)
    assert torch.equal(batch.priors.points[0, 1], before[2][0, 1])  # padded prior rows stay
    # No frame rotation asked: nothing more drawn, so earlier runs keep their augmentation stream.
    a = draw_augmentation(3, 0.5, 0.3, 1.0, torch.Generator().manual_seed(2))
    b = draw_augmentation(3, 0.5, 0.3, 1.0, torch.Generator().manual_seed(2), 5.0)
    assert all(torch.equal(u, v) for u, v in zip(a[:4], b[:4], strict=True)) and not a[4].any() and b[4].any()


def test_withhold_layer_drops_one_layer_of_the_chosen_frames_and_moves_the_rest_up() -> None:
    sd, hd, local = (LAYER_IDS[n] for n in (LAYER_SD, LAYER_HD, LAYER_LOCAL))
    g = torch.Generator().manual_seed(3)
    mask = torch.tensor([[True, True, True, True, True], [True, True, False, False, False]])
    batch = _batch(torch.randn(2, 4, 5, generator=g), torch.randn(2, 1, 4, 2, generator=g),
                   torch.randn(2, 1, 2, 4, 2, generator=g), torch.randn(2, 5, 4, 2, generator=g), mask)  # fmt: skip
    layer = torch.tensor([[hd, hd, sd, local, local], [hd, local, -1, -1, -1]])
    batch.priors = dataclasses.replace(batch.priors, layer=layer, local_index=torch.tensor([[-1, -1, -1, 0, 1]] * 2))
    before = batch.priors
    withhold_layer(batch, hd, torch.tensor([True, False]))
    after = batch.priors
    assert after.mask[0].tolist() == [True, True, True, False, False]
    assert after.layer[0, :3].tolist() == [sd, local, local] and after.local_index[0, :3].tolist() == [-1, 0, 1]
    assert torch.equal(after.points[0, :3], before.points[0, 2:])  # the rest moved up, in their order
    assert all(torch.equal(getattr(after, f)[1], getattr(before, f)[1]) for f in ("points", "layer", "mask"))
    capped = to_prior_batch(after, UVEConfig(dropout=0.0), 2)  # the cap of 2 now takes SD and a local map
    assert capped.vec_mask[0].all() and capped.source[0].tolist() == [0, 2]
    with pytest.raises(ValueError, match="hd_drop_p"):
        TrainConfig(hd_drop_p=1.0)
