"""Vectorized segmentation (model/mapper/vectorize.py) on rasters drawn by the training loss's own rasterizer,
and the mapper's two-stage proposal rows built from it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from shapely import LineString

from model.conventions import LABEL_IDS
from model.mapper.bev import pillarize
from model.mapper.config import MapperConfig
from model.mapper.criterion import criterion, seg_targets, targets_from_gt
from model.mapper.model import Mapper, build_mapper, to_metres
from model.mapper.predictor import FrameInput, Predictor
from model.mapper.vectorize import VectorizeConfig, vectorize

CFG = MapperConfig(num_queries=4, topk=8, dim=16, heads=2, decoder_layers=2, ffn_dim=32, bev_channels=(8, 16))
DIV, BND, PED = LABEL_IDS["divider"], LABEL_IDS["boundary"], LABEL_IDS["ped_crossing"]


def dense(points: list[tuple[float, float]], n: int = 40) -> np.ndarray:
    line = LineString(points)
    return np.array([line.interpolate(t, normalized=True).coords[0] for t in np.linspace(0, 1, n)])


def raster(lines: list[np.ndarray], labels: list[int]) -> np.ndarray:
    """(K, h, w) probabilities: 0.95 on the cells the seg loss marks for these elements, 0.02 elsewhere."""
    orders = np.stack([[ln, ln[::-1]] for ln in lines])  # (G, 2, P, 2)
    tg = targets_from_gt(np.array(labels), orders, np.ones((len(lines), 2), bool), CFG)
    seg = seg_targets([tg], CFG, CFG.bev_hw)[0].numpy()
    return np.where(seg > 0, 0.95, 0.02)


def run(prob: np.ndarray) -> list:
    return vectorize(prob, CFG.range_x, CFG.range_y, CFG.num_points)


def hausdorff(a: np.ndarray, b: np.ndarray) -> float:
    return float(LineString(a).hausdorff_distance(LineString(b)))


def test_straight_line_is_one_element_on_it() -> None:
    gt = dense([(-25.0, 3.0), (25.0, 3.0)])
    (el,) = run(raster([gt], [DIV]))
    assert el.label == DIV and el.points.shape == (CFG.num_points, 2)
    assert hausdorff(el.points, gt) < 2.0  # the skeleton stops about a cell short of each end
    assert np.abs(el.points[:, 1] - 3.0).max() < 0.6
    assert 0.9 < el.score <= 0.95


def test_crossing_lines_are_joined_straight_through_the_junction() -> None:
    # (lines crossing at a shallow angle share a stretch of raster: they come back as three pieces)
    a, b = dense([(-25.0, -1.0), (25.0, 1.0)]), dense([(5.0, -14.0), (3.0, 14.0)])
    els = run(raster([a, b], [BND, BND]))
    assert len(els) == 2
    for el in els:  # each output follows one of the two lines end to end, not a bend at the crossing
        assert min(hausdorff(el.points, a), hausdorff(el.points, b)) < 2.5


def test_t_junction_keeps_the_through_line() -> None:
    through, stem = dense([(-25.0, 0.0), (25.0, 0.0)]), dense([(0.0, 0.0), (0.0, 12.0)])
    els = sorted(run(raster([through, stem], [BND, BND])), key=lambda e: -LineString(e.points).length)
    assert len(els) == 2
    assert hausdorff(els[0].points, through) < 2.5
    assert hausdorff(els[1].points, stem) < 2.5


def test_ring_comes_back_closed() -> None:
    ring = dense([(-10.0, -8.0), (10.0, -8.0), (10.0, 8.0), (-10.0, 8.0), (-10.0, -8.0)], 80)
    (el,) = run(raster([ring], [BND]))
    assert np.allclose(el.points[0], el.points[-1])
    assert hausdorff(el.points, ring) < 1.5


def test_ped_crossing_is_its_rectangle() -> None:
    outline = dense([(4.0, -6.0), (8.0, -6.0), (8.0, 6.0), (4.0, 6.0), (4.0, -6.0)], 60)
    (el,) = run(raster([outline], [PED]))
    assert el.label == PED and np.allclose(el.points[0], el.points[-1])
    assert hausdorff(el.points, outline) < 1.5


def test_nothing_above_threshold_gives_nothing_and_noise_is_dropped() -> None:
    assert run(np.full((3, *CFG.bev_hw), 0.1)) == []
    speck = np.full((3, *CFG.bev_hw), 0.02)
    speck[DIV, 10, 10] = 0.9  # one cell: shorter than min_length_m
    assert run(speck) == []
    assert vectorize(speck, CFG.range_x, CFG.range_y, 20, VectorizeConfig(min_length_m=0.0, upsample=1)) == []


def proposal_model() -> Mapper:
    """A mapper whose segmentation says "divider" everywhere: its skeleton is the window's centre line."""
    torch.manual_seed(0)
    cfg = dataclasses.replace(CFG, proposals=3)
    model = build_mapper(cfg)
    last = model.seg_head[-1] if isinstance(model.seg_head, torch.nn.Sequential) else model.seg_head
    assert isinstance(last, torch.nn.Conv2d) and last.bias is not None
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor([-9.0, 9.0, -9.0]))
    return model


def sweep(n: int = 400) -> torch.Tensor:
    g = torch.Generator().manual_seed(1)
    xy = (torch.rand(n, 2, generator=g) * 2 - 1) * torch.tensor([CFG.range_x, CFG.range_y])
    return torch.cat([xy, torch.zeros(n, 1), torch.rand(n, 1, generator=g), torch.zeros(n, 1)], 1)


def test_proposal_rows_start_on_the_vectorized_segmentation_and_every_parameter_learns() -> None:
    model = proposal_model()
    cfg = model.cfg
    out = model([sweep(), sweep(200)])
    q = cfg.num_queries + cfg.proposals
    assert out.logits[-1].shape == (2, q, cfg.num_classes) and out.query_mask.shape == (2, q)
    assert out.query_mask[:, : cfg.num_queries].all()
    assert out.query_mask[:, cfg.num_queries :].sum(1).tolist() == [1, 1]  # one centre line per frame
    row = to_metres(out.points[0][0, cfg.num_queries].detach(), cfg)  # first layer's output: one refinement step off
    assert float(row[:, 1].abs().max()) < 3.0 and float(row[:, 0].max() - row[:, 0].min()) > 30.0
    gt = np.stack([np.linspace(-20, 20, cfg.num_points), np.full(cfg.num_points, 1.0)], 1)
    tg = targets_from_gt(np.array([DIV]), np.stack([[gt, gt[::-1]]]), np.ones((1, 2), bool), cfg)
    losses = criterion(out, [tg, tg], cfg)
    losses["total"].backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert missing == []
    with torch.no_grad():
        assert model.eval()([sweep()]).seg is None  # inference: the rows, not the raster


def test_proposals_need_the_segmentation_head() -> None:
    with pytest.raises(ValueError, match="w_seg"):
        MapperConfig(proposals=10, w_seg=0.0)


def test_segmentation_decode_is_the_vectorized_raster() -> None:
    model = proposal_model().eval()
    (pred,) = Predictor(model, {}, "seg", decode="segmentation").predict([FrameInput(sweep().numpy())])
    assert pred.labels.tolist() == [DIV] and pred.points.shape == (1, model.cfg.num_points, 2)
    assert float(np.abs(pred.points[0, :, 1]).max()) < 1.0  # the window's centre line
    with pytest.raises(ValueError, match="decode"):
        Predictor(model, {}, "seg", decode="raster")
    plain = build_mapper(dataclasses.replace(CFG, w_seg=0.0)).eval()
    with pytest.raises(ValueError, match="no segmentation head"):
        Predictor(plain, {}, "plain", decode="segmentation").predict([FrameInput(sweep().numpy())])


def test_seg_decode_classes_take_those_classes_from_the_raster_and_the_rest_from_the_rows() -> None:
    model = proposal_model().eval()
    frame = [FrameInput(sweep().numpy())]
    rows = Predictor(model, {}, "rows").predict(frame)[0]
    raster = Predictor(model, {}, "seg", decode="segmentation").predict(frame)[0]
    mixed = Predictor(model, {}, "mixed")
    mixed.set_seg_classes(["divider"])
    (pred,) = mixed.predict(frame)
    assert model.cfg.seg_decode_classes == ("divider",)
    div = pred.labels == DIV
    np.testing.assert_allclose(pred.points[div], raster.points[raster.labels == DIV], atol=1e-6)
    np.testing.assert_allclose(pred.scores[div], raster.scores[raster.labels == DIV], atol=1e-6)
    others = rows.scores[rows.labels != DIV]
    kept = np.sort(others)[::-1][: model.cfg.topk - int(div.sum())]  # the rest of the top-k: the rows' best others
    np.testing.assert_allclose(np.sort(pred.scores[~div])[::-1], kept, atol=1e-6)
    assert len(pred.labels) <= model.cfg.topk
    assert (rows.labels == DIV).any()  # the rows had dividers of their own, all replaced
    mixed.set_seg_classes([])
    np.testing.assert_allclose(mixed.predict(frame)[0].points, rows.points, atol=1e-6)
    with pytest.raises(ValueError, match="seg_decode_classes"):
        mixed.set_seg_classes(["centerline"])
    with pytest.raises(ValueError, match="seg_decode_classes"):
        MapperConfig(seg_decode_classes=("divider",), w_seg=0.0)
    saved = MapperConfig.from_dict({**model.cfg.to_dict(), "seg_decode_classes": ["divider"]})
    assert saved.seg_decode_classes == ("divider",) and saved.seg_decode_threshold is None
    mixed.set_seg_classes(["divider"], 0.7)
    assert model.cfg.seg_decode_threshold == 0.7
    mixed.set_seg_classes(["divider"])  # the threshold stays the weights' own unless given
    assert model.cfg.seg_decode_threshold == 0.7
    with pytest.raises(ValueError, match="seg_decode_threshold"):
        mixed.set_seg_classes(["divider"], 1.5)


def test_flip_mean_segmentation_is_mirror_equivariant_and_inference_only() -> None:
    torch.manual_seed(0)
    model = build_mapper(dataclasses.replace(CFG, seg_hidden=8, seg_flip_mean=True)).eval()
    frames = [sweep(), sweep(300)]
    pillars = pillarize(frames, model.cfg)  # (B, F, H, W)
    with torch.no_grad():
        seg = model.flip_mean_seg(pillars, model.bev(pillars))  # (B, K, h, w)
        assert model.seg_head is not None
        one = model.seg_head(model.bev(pillars))
        assert seg.shape == one.shape and not torch.allclose(seg, one, atol=1e-4)  # an untrained head is no mirror
        for d in ((2,), (3,), (2, 3)):  # a mirrored frame's mean is the mean mirrored
            mirrored = model.flip_mean_seg(pillars.flip(d), model.bev(pillars.flip(d)))
            torch.testing.assert_close(mirrored, seg.flip(d), atol=1e-4, rtol=1e-4)
        # the model's forward uses it, in the raster decode and the segmentation decode alike
        raster = Predictor(model, {}, "fm", decode="segmentation").predict([FrameInput(s.numpy()) for s in frames])
        plain = Predictor(model, {}, "one", decode="segmentation")
        plain.set_seg_flip_mean(False)
        assert model.cfg.seg_flip_mean is False
        single = plain.predict([FrameInput(s.numpy()) for s in frames])
        plain.set_seg_flip_mean(True)
        again = plain.predict([FrameInput(s.numpy()) for s in frames])
    assert [len(p.labels) for p in raster] == [len(p.labels) for p in again]
    np.testing.assert_allclose(raster[0].scores, again[0].scores, atol=1e-6)
    assert any(
        len(a.scores) != len(b.scores) or not np.allclose(a.scores, b.scores)
        for a, b in zip(raster, single, strict=True)
    )
    model.train()  # training segments the grid alone: the loss sees the frame it was given
    assert not model.uses_flip_mean
    with pytest.raises(ValueError, match="seg_flip_mean"):
        MapperConfig(seg_flip_mean=True, w_seg=0.0)
    saved = MapperConfig.from_dict({k: v for k, v in model.cfg.to_dict().items() if k != "seg_flip_mean"})
    assert saved.seg_flip_mean is False  # configs written before the field load as the grid alone
