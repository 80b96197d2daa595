"""The crowd consensus algorithm (model/priors/consensus.py): clusters, fusion, provenance, and one vehicle that
cannot move it however many maps it uploads."""

from __future__ import annotations

import numpy as np

from model.priors.consensus import ConsensusConfig, Observation, chamfer, consensus

DAY = 86_400.0
T0 = 1.8e9
NOW = T0 + 40 * DAY  # the consolidating server's clock


def _line(y: float, rng: np.random.Generator, noise: float = 0.1) -> np.ndarray:
    x = np.linspace(-20.0, 20.0, 20)
    return np.stack([x, np.full_like(x, y)], axis=1) + rng.normal(0, noise, (20, 2))


def _honest(rng: np.random.Generator, vehicles: int = 3) -> list[Observation]:
    obs = []
    for v in range(vehicles):
        for k in range(2):  # two passes each
            obs.append(Observation("divider", _line(0.0, rng), 0.8, T0 + (v * 2 + k) * DAY, f"v{v}"))
            obs.append(Observation("boundary", _line(6.0, rng)[::-1].copy(), 0.9, T0 + v * DAY, f"v{v}"))
    return obs


def test_chamfer_is_zero_on_itself_and_symmetric_in_direction() -> None:
    a = _line(0.0, np.random.default_rng(0), 0.0)
    b = np.stack([a + [0.0, 2.0], a[::-1]])
    d = chamfer(a, b)
    assert np.isclose(d[1], 0.0) and 1.9 < d[0] <= 2.0


def test_fused_geometry_and_provenance() -> None:
    rng = np.random.default_rng(1)
    out = consensus(_honest(rng))
    by = {e.cls: e for e in out}
    assert sorted(by) == ["boundary", "divider"]
    div = by["divider"]
    assert div.observations == 6 and div.vehicles == 3
    assert div.first_seen == T0 and div.last_seen == T0 + 5 * DAY and np.isclose(div.mean_score, 0.8)
    assert np.abs(div.points[:, 1]).max() < 0.2  # the noise averaged out
    # reversed observations are aligned before averaging, not averaged into a point
    assert np.ptp(by["boundary"].points[:, 0]) > 35 and np.abs(by["boundary"].points[:, 1] - 6).max() < 0.2


def test_one_vehicle_alone_adds_nothing() -> None:
    rng = np.random.default_rng(2)
    lone = [Observation("divider", _line(0.0, rng), 1.0, T0 + i, "solo") for i in range(50)]
    assert consensus(lone, ConsensusConfig(min_vehicles=2)) == []
    assert len(consensus(lone, ConsensusConfig(min_vehicles=1))) == 1


def test_a_poisoning_vehicle_does_not_move_the_consensus() -> None:
    rng = np.random.default_rng(3)
    honest = _honest(rng)
    clean = {e.cls: e.points for e in consensus(honest, now=NOW)}
    # 100 maps, shifted 3 m sideways, newer and more confident than anyone's
    poison = [Observation("divider", _line(3.0, rng, 0.02), 1.0, T0 + 30 * DAY + i, "evil") for i in range(100)]
    out = {e.cls: e for e in consensus(honest + poison, now=NOW)}
    assert sorted(out) == ["boundary", "divider"] and out["divider"].vehicles == 3
    for cls, pts in clean.items():
        assert np.allclose(out[cls].points, pts, atol=1e-9), cls
    # shifted within the match distance it joins the cluster, but capped at one vehicle's weight (1.0) beside
    # three honest vehicles (about 0.65 each: two passes of score 0.8, five weeks old) it moves it by about
    # 1 / (1 + 3 x 0.65) of its shift, not by 100 / 106
    near = [Observation("divider", _line(1.0, rng, 0.02), 1.0, T0 + 5 * DAY, "evil") for _ in range(100)]
    moved = {e.cls: e for e in consensus(honest + near, now=NOW)}["divider"]
    shift = float(np.mean(moved.points[:, 1] - clean["divider"][:, 1]))
    assert 0.2 < shift < 0.4 and moved.vehicles == 4 and moved.observations == 106
