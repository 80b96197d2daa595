"""HPQuery (add / replace / concat at instance and point level) and BEV integration of UVE features."""

from __future__ import annotations

import pytest
import torch

from model.uve.bev import BEVPriorFusion
from model.uve.config import BEVFusionConfig, HPQueryConfig
from model.uve.hpquery import HPQuery
from model.uve.model import UVEOutput

D, E, N_INS, N_PT = 16, 24, 6, 5
LEVELS = [(True, True), (True, False), (False, True)]


def prior(counts: list[int], v: int | None = None, p: int = N_PT, seed: int = 0) -> UVEOutput:
    g = torch.Generator().manual_seed(seed)
    v = v or max(counts)
    mask = torch.tensor([[i < n for i in range(v)] for n in counts])
    keep = mask[..., None].float()
    return UVEOutput(
        instance=torch.randn(len(counts), v, D, generator=g) * keep,
        points=torch.randn(len(counts), v, p, D, generator=g) * keep[..., None],
        mask=mask,
    )


def queries(seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(N_INS, E, generator=g), torch.randn(N_PT, E, generator=g)


def hp(mode: str, levels: tuple[bool, bool] = (True, True)) -> HPQuery:
    torch.manual_seed(0)
    return HPQuery(HPQueryConfig(mode=mode, prior_dim=D, query_dim=E, num_points=N_PT, instance_level=levels[0],
                                 point_level=levels[1]))  # fmt: skip


@pytest.mark.parametrize("levels", LEVELS, ids=["both", "instance", "point"])
@pytest.mark.parametrize("mode", ["add", "replace", "concat"])
@pytest.mark.parametrize("counts", [[3, 0, 8], [2], [0]], ids=["mixed", "one", "empty"])
def test_hpquery_shapes(mode: str, levels: tuple[bool, bool], counts: list[int]) -> None:
    v = max(1, max(counts))
    f = prior(counts, v=v)
    q_ins, q_pt = queries()
    out = hp(mode, levels)(q_ins, q_pt, f)
    q = N_INS + v if mode == "concat" else N_INS
    assert out.queries.shape == (len(counts), q, N_PT, E)
    assert out.query_mask.shape == (len(counts), q) and out.prior_index.shape == (len(counts), q)
    assert out.num_learnable == N_INS and torch.isfinite(out.queries).all()


@pytest.mark.parametrize("levels", LEVELS, ids=["both", "instance", "point"])
def test_concat_keeps_learnable_queries_and_appends_priors(levels: tuple[bool, bool]) -> None:
    f = prior([3, 5])
    q_ins, q_pt = queries()
    out = hp("concat", levels)(q_ins, q_pt, f)
    learned = q_ins[:, None, :] + q_pt[None, :, :]
    assert torch.equal(out.queries[:, :N_INS], learned.expand(2, -1, -1, -1))  # values untouched
    assert out.query_mask[:, :N_INS].all() and torch.equal(out.query_mask[:, N_INS:], f.mask)
    assert out.prior_index[0].tolist() == [-1] * N_INS + [0, 1, 2, -1, -1]
    assert not torch.allclose(out.queries[:, N_INS : N_INS + 3], learned[:3].expand(2, -1, -1, -1))


def test_replace_swaps_whole_queries_of_real_priors_only() -> None:
    f = prior([2, 4])  # sample 0: priors 0, 1 real, 2, 3 padded
    q_ins, q_pt = queries()
    m = hp("replace")
    out = m(q_ins, q_pt, f)
    learned = q_ins[:, None, :] + q_pt[None, :, :]
    f_ins, f_pt = m.prior_parts(f)
    assert f_ins is not None and f_pt is not None
    expect = f_ins[0, :2, None, :] + f_pt[0, :2]
    assert torch.allclose(out.queries[0, :2], expect)
    # positional and content halves both come from the prior (in step with each other)
    half = E // 2
    assert not torch.allclose(out.queries[0, :2, :, :half], learned[:2, :, :half])
    assert not torch.allclose(out.queries[0, :2, :, half:], learned[:2, :, half:])
    assert torch.equal(out.queries[0, 2:], learned[2:])  # padded priors and extra queries stay learnable
    assert out.prior_index[0].tolist() == [0, 1, -1, -1, -1, -1] and out.query_mask.all()


def test_add_adds_projected_priors_to_matched_queries() -> None:
    f = prior([2])
    q_ins, q_pt = queries()
    m = hp("add")
    out = m(q_ins, q_pt, f)
    f_ins, f_pt = m.prior_parts(f)
    assert f_ins is not None and f_pt is not None
    learned = q_ins[:, None, :] + q_pt[None, :, :]
    assert torch.allclose(out.queries[0, :2], learned[:2] + f_ins[0, :2, None] + f_pt[0, :2])
    assert torch.equal(out.queries[0, 2:], learned[2:])


def test_more_priors_than_queries_and_other_point_count() -> None:
    f = prior([N_INS + 4], p=N_PT + 3)  # point features are resampled to N_PT
    q_ins, q_pt = queries()
    for mode in ("add", "replace"):
        assert hp(mode)(q_ins, q_pt, f).queries.shape == (1, N_INS, N_PT, E)
    assert hp("concat")(q_ins, q_pt, f).queries.shape == (1, 2 * N_INS + 4, N_PT, E)


@pytest.mark.parametrize("mode", ["add", "replace", "concat"])
def test_hpquery_gradients_reach_queries_and_priors(mode: str) -> None:
    f = prior([3])
    inst = f.instance.clone().requires_grad_()
    q_ins, q_pt = (q.clone().requires_grad_() for q in queries())
    m = hp(mode)
    m(q_ins, q_pt, UVEOutput(inst, f.points, f.mask)).queries.sum().backward()
    assert inst.grad is not None and inst.grad.abs().sum() > 0
    assert q_pt.grad is not None and all(p.grad is not None for p in m.parameters())


def test_hpquery_config_validation() -> None:
    with pytest.raises(ValueError):
        HPQueryConfig(mode="multiply")
    with pytest.raises(ValueError):
        HPQueryConfig(instance_level=False, point_level=False)
    with pytest.raises(ValueError):
        hp("concat")(torch.zeros(N_INS, E + 1), torch.zeros(N_PT, E + 1), prior([1]))


@pytest.mark.parametrize(
    ("bev_size", "grid", "counts"),
    [((200, 100), (16, 8), [5, 0]), ((50, 25), (4, 2), [9]), ((8, 4), (8, 4), [40])],
    ids=["maptrv2", "odd-size", "no-upsampling-truncated"],
)
def test_bev_fusion_shapes(bev_size: tuple[int, int], grid: tuple[int, int], counts: list[int]) -> None:
    c = 8
    cfg = BEVFusionConfig(prior_dim=D, bev_channels=c, bev_size=bev_size, grid=grid, up_channels=6)
    fusion = BEVPriorFusion(cfg)
    bev = torch.randn(len(counts), c, *bev_size, requires_grad=True)
    out = fusion(bev, prior(counts))
    assert out.shape == bev.shape and torch.isfinite(out).all()
    out.mean().backward()
    assert bev.grad is not None and all(p.grad is not None for p in fusion.parameters())


def test_bev_fusion_rejects_other_sizes() -> None:
    fusion = BEVPriorFusion(BEVFusionConfig(prior_dim=D, bev_channels=4, bev_size=(16, 8), grid=(4, 2)))
    with pytest.raises(ValueError):
        fusion(torch.zeros(1, 4, 10, 8), prior([2]))
