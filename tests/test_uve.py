"""UVE encoder and packing: shapes, padding invariance, intra-vector isolation, gradients, NaN safety, seeds."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from model.conventions import CLASS_IDS, LAYER_HD, LAYER_LOCAL, LAYER_SD
from model.uve.config import UVEConfig, source_id
from model.uve.model import UVE, build_uve
from model.uve.packing import PriorBatch, PriorVector, collate_maps, pack_map, pack_maps
from model.uve.reference import dense_forward, matmul_flops

TINY = UVEConfig(dim=32, heads=4, intra_layers=1, inter_layers=1, max_vectors=16, num_points=8, pos_bands=8,
                 dir_bands=4)  # fmt: skip
CLASSES = list(CLASS_IDS)


def random_map(rng: np.random.Generator, n: int, max_raw_points: int = 30) -> list[PriorVector]:
    """``n`` random polylines with 1..max_raw_points raw points, every class / source, some score and age."""
    out = []
    for i in range(n):
        k = int(rng.integers(1, max_raw_points + 1))
        pts = rng.uniform(-20, 20, 2) + np.cumsum(rng.normal(0, 2, (k, 2)), axis=0)
        layer = (LAYER_SD, LAYER_HD, LAYER_LOCAL)[i % 3]
        out.append(
            PriorVector(
                pts,
                CLASSES[i % len(CLASSES)],
                layer=layer,
                local_index=i % 5,
                score=0.7 if layer == LAYER_LOCAL else None,
                age=float(i) if i % 2 else None,
            )
        )
    return out


def batch_of(cfg: UVEConfig, counts: list[int], seed: int = 0, pad_to: int | None = None) -> PriorBatch:
    rng = np.random.default_rng(seed)
    return pack_maps([random_map(rng, n) for n in counts], cfg, pad_to=pad_to)


def model_of(cfg: UVEConfig, seed: int = 0, train: bool = False) -> UVE:
    torch.manual_seed(seed)
    return build_uve(cfg).train(train)


# ---------------------------------------------------------------------------------------------------- packing


def test_pack_resamples_normalises_and_adds_directions() -> None:
    cfg = TINY
    line = PriorVector([[0.0, 0.0], [30.0, 0.0], [30.0, 15.0]], "divider")
    ring = PriorVector(
        np.array([[0, 0], [4, 0], [4, 2], [0, 2], [0, 0]]), "ped_crossing", layer=LAYER_LOCAL, local_index=3
    )
    m = pack_map([line, ring], cfg)
    assert m.xy.shape == (2, cfg.num_points, 2)
    assert torch.allclose(m.xy[0, 0], torch.tensor([0.0, 0.0])) and torch.allclose(
        m.xy[0, -1], torch.tensor([1.0, 1.0])
    )
    assert torch.allclose(m.xy[1, 0], m.xy[1, -1])  # ring stays closed
    assert torch.allclose(m.dirs.norm(dim=-1), torch.ones(2, cfg.num_points), atol=1e-6)
    assert torch.equal(m.dirs[:, -1], m.dirs[:, -2])  # last point repeats the previous direction
    assert m.cls.tolist() == [CLASS_IDS["divider"], CLASS_IDS["ped_crossing"]]
    assert m.source.tolist() == [source_id(LAYER_HD), source_id(LAYER_LOCAL, 3)]


def test_pack_truncates_and_validates() -> None:
    rng = np.random.default_rng(0)
    m = pack_map(random_map(rng, TINY.max_vectors + 5), TINY)
    assert m.num_vectors == TINY.max_vectors
    with pytest.raises(ValueError):
        pack_map([PriorVector(np.zeros((0, 2)), "divider")], TINY)
    with pytest.raises(ValueError):
        pack_map([PriorVector(np.array([[0, 0], [np.nan, 1]]), "divider")], TINY)
    with pytest.raises(ValueError):
        pack_map([PriorVector([[0, 0], [1, 1]], "lamp_post")], TINY)
    with pytest.raises(ValueError):
        source_id(LAYER_LOCAL, 99)


# ---------------------------------------------------------------------------------------------------- encoder


@pytest.mark.parametrize(("counts", "num_points"), [([3, 0, 5], 8), ([1], 4), ([7, 7], 11), ([0], 8), ([16, 2], 8)])
def test_shapes(counts: list[int], num_points: int) -> None:
    cfg = UVEConfig(**{**TINY.to_dict(), "num_points": num_points})
    batch = batch_of(cfg, counts)
    out = model_of(cfg)(batch)
    v = max(1, max(counts))
    assert out.instance.shape == (len(counts), v, cfg.dim)
    assert out.points.shape == (len(counts), v, num_points, cfg.dim)
    assert out.mask.tolist() == [[i < n for i in range(v)] for n in counts]
    assert torch.isfinite(out.points).all()


def test_default_config_shapes() -> None:
    cfg = UVEConfig()
    out = model_of(cfg)(batch_of(cfg, [5, 2]))
    assert out.instance.shape == (2, 5, 64) and out.points.shape == (2, 5, 20, 64)


def test_padding_invariance() -> None:
    model = model_of(TINY)
    small = batch_of(TINY, [4])
    padded = batch_of(TINY, [4], pad_to=12)
    with torch.no_grad():
        a, b = model(small), model(padded)
    assert torch.allclose(a.points, b.points[:, :4], atol=1e-5)
    assert torch.allclose(a.instance, b.instance[:, :4], atol=1e-5)
    assert (b.points[:, 4:] == 0).all() and (b.instance[:, 4:] == 0).all()


def test_other_samples_change_nothing() -> None:
    model = model_of(TINY)
    rng = np.random.default_rng(1)
    m1, m2 = random_map(rng, 3), random_map(rng, 9)
    with torch.no_grad():
        alone = model(pack_maps([m1], TINY))
        together = model(pack_maps([m1, m2], TINY))
    assert torch.allclose(alone.points[0], together.points[0, :3], atol=1e-5)


def test_intra_layers_isolate_vectors() -> None:
    model = model_of(TINY)
    batch = batch_of(TINY, [5])
    moved = batch.replace(xy=batch.xy.clone())
    moved.xy[0, 0] += 0.3  # change vector A only
    with torch.no_grad():
        intra = model.encode_intra(model.embed(batch))
        intra_moved = model.encode_intra(model.embed(moved))
        full, full_moved = model(batch), model(moved)
    assert not torch.allclose(intra[0, 0], intra_moved[0, 0])
    assert torch.equal(intra[0, 1:], intra_moved[0, 1:])  # B, C, ... untouched, bit for bit
    assert not torch.allclose(full.points[0, 1:], full_moved.points[0, 1:])  # the inter layers do mix


@pytest.mark.parametrize("explicit", [False, True], ids=["sdpa", "explicit"])
def test_matches_dense_reference(explicit: bool) -> None:
    model = model_of(TINY)
    batch = batch_of(TINY, [6, 0, 2, 16])
    with torch.no_grad():
        a, b = model(batch), dense_forward(model, batch, explicit=explicit)
    assert torch.allclose(a.points, b.points, atol=1e-5) and torch.allclose(a.instance, b.instance, atol=1e-5)


def test_matmul_flops_match_the_formula() -> None:
    """The counted work equals the closed form: per block 2 T (4 D^2 + 2 D F) for the linears, attention
    4 L^2 D per sequence of L tokens (QK^T and AV); intra sequences are P+1 long, inter ones T = V (P+1)."""
    cfg = UVEConfig(dim=32, heads=4, num_points=6, max_vectors=16)
    model = model_of(cfg)
    v, n = 5, cfg.num_points + 1
    batch = batch_of(cfg, [v])
    t, d, f = v * n, cfg.dim, cfg.ffn_mult * cfg.dim
    bands = cfg.pos_bands + cfg.dir_bands
    # per point: (x, y) @ B (2, bands) for position and direction, then point_proj (2 bands -> D); per vector: meta
    embed = 2 * v * cfg.num_points * (2 * bands + 2 * bands * d) + 2 * v * 4 * d
    linears = (cfg.intra_layers + cfg.inter_layers) * 2 * t * (4 * d * d + 2 * d * f)
    intra_att = 4 * v * n * n * d
    inter_att = 4 * t * t * d
    efficient = embed + linears + cfg.intra_layers * intra_att + cfg.inter_layers * inter_att
    dense = embed + linears + (cfg.intra_layers + cfg.inter_layers) * inter_att
    assert matmul_flops(model, batch) == efficient
    assert matmul_flops(model, batch, dense=True) == dense


def test_every_parameter_gets_a_gradient() -> None:
    model = model_of(TINY, train=True)
    batch = batch_of(TINY, [6, 3])
    flag = torch.zeros_like(batch.point_flag)
    flag[0, 1, 2:4] = True
    out = model(batch.replace(point_flag=flag))
    (out.points.square().mean() + out.instance.square().mean()).backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


@pytest.mark.parametrize(
    "vectors",
    [
        [],
        [PriorVector([[1.0, 2.0]], "divider")],
        [PriorVector([[1.0, 2.0]] * 7, "boundary"), PriorVector([[3.0, 3.0], [3.0, 3.0]], "centerline")],
    ],
    ids=["empty", "one-point", "zero-length"],
)
def test_no_nan_for_empty_or_degenerate_maps(vectors: list[PriorVector]) -> None:
    model = model_of(TINY, train=True)
    for batch in (pack_maps([vectors], TINY), pack_maps([vectors, []], TINY)):
        out = model(batch)
        assert torch.isfinite(out.points).all() and torch.isfinite(out.instance).all()
        (out.points.sum() + out.instance.sum()).backward()
        assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)
        model.zero_grad()


def test_zero_vector_slots() -> None:
    batch = collate_maps([pack_map([], TINY)])
    empty = batch.replace(**{k: getattr(batch, k)[:, :0] for k in ("xy", "dirs", "cls", "source", "score",
                                                                 "score_valid", "age", "age_valid", "vec_mask",
                                                                 "point_flag")})  # fmt: skip
    out = model_of(TINY)(empty)
    assert out.instance.shape == (1, 0, TINY.dim) and out.points.shape == (1, 0, TINY.num_points, TINY.dim)


def test_seed_determinism() -> None:
    batch = batch_of(TINY, [5, 2])
    a, b, c = model_of(TINY, seed=3), model_of(TINY, seed=3), model_of(TINY, seed=4)
    with torch.no_grad():
        assert torch.equal(a(batch).points, b(batch).points)
        assert not torch.allclose(a(batch).points, c(batch).points)


def test_rejects_too_many_slots() -> None:
    batch = batch_of(TINY, [2], pad_to=TINY.max_vectors + 1)
    with pytest.raises(ValueError):
        model_of(TINY)(batch)
