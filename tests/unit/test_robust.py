"""Lying neighbours: the injected lies, the link rules, and C-ADMM on the quadratic under attack."""

from __future__ import annotations

import numpy as np
import pytest
import quadratic
import torch
from quadratic import problem

from ddnerf.algorithms import CADMMConfig
from ddnerf.algorithms import robust as rb
from ddnerf.comm import LoopbackHub
from ddnerf.comm.topology import TopologyConfig, build_graph
from ddnerf.faults import BYZANTINE, FaultConfig, Faults, byzantine_message

SETTINGS = rb.RobustSettings(tau=3.0, window=4, settle=2, warmup=2)


def test_each_lie_by_hand():
    theta, ref = torch.tensor([3.0, 4.0]), torch.tensor([1.0, 1.0])
    gen = torch.Generator().manual_seed(0)
    assert byzantine_message("scale", theta, ref, 10.0, gen).tolist() == [30.0, 40.0]
    noise = byzantine_message("random", theta, ref, 10.0, gen)
    assert float(noise.norm()) == pytest.approx(5.0) and not torch.equal(noise, theta)
    assert byzantine_message("stale", theta, ref, 10.0, gen).tolist() == [1.0, 1.0]
    assert byzantine_message("sign", theta, ref, 10.0, gen).tolist() == [-1.0, -2.0]


def test_the_liar_lies_from_its_round_on_and_replays_that_round():
    faults = Faults(FaultConfig(rank=1, byzantine="stale", byzantine_round=2), rank=1)
    faults.arm(resumed=False)
    sent = [faults.outgoing(k, 0, torch.full((3,), float(k))) for k in range(5)]
    assert [t[0].item() for t in sent] == [0.0, 1.0, 2.0, 2.0, 2.0]
    honest = Faults(FaultConfig(rank=1, byzantine="scale", byzantine_round=0), rank=0)
    honest.arm(resumed=False)
    assert honest.outgoing(3, 1, torch.ones(2)).tolist() == [1.0, 1.0]


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"byzantine": "flip", "byzantine_round": 1}, "fault.byzantine='flip' is unknown"),
        ({"byzantine": "scale"}, "set both or neither"),
        ({"byzantine_round": 3}, "set both or neither"),
        ({"byzantine": "scale", "byzantine_round": -1}, "fault.byzantine_round=-1"),
        ({"byzantine_factor": 1.0}, "fault.byzantine_factor=1.0"),
    ],
)
def test_bad_byzantine_settings_are_refused_naming_the_field(fields, message):
    with pytest.raises(ValueError, match=message):
        FaultConfig(**fields)


def test_bad_robust_settings_are_refused_naming_the_field():
    with pytest.raises(ValueError, match="algorithm.robust='median' is unknown"):
        CADMMConfig(robust="median")
    with pytest.raises(ValueError, match="tau=1"):
        rb.RobustSettings(tau=1.0)
    with pytest.raises(ValueError, match="settle=20"):
        rb.RobustSettings(window=20, settle=20)
    assert rb.resolve("auto") == "drop"


def test_drop_uses_warmup_then_refuses_an_outlier_and_keeps_its_history():
    a = torch.zeros(2)
    history = []
    for d in (1.0, 2.0):  # warm-up: used unjudged
        used, history = rb.judge("drop", history, a, torch.tensor([d, 0.0]), SETTINGS)
        assert used is not None
    assert history == [1.0, 2.0]
    used, after = rb.judge("drop", history, a, torch.tensor([4.6, 0.0]), SETTINGS)  # > 3·1.5
    assert used is None and after == history
    used, after = rb.judge("drop", history, a, torch.tensor([4.0, 0.0]), SETTINGS)
    assert used is not None and after == [1.0, 2.0, 4.0]
    for d in (1.0, 1.0, 1.0):  # the window keeps the last 4
        _, after = rb.judge("drop", after, a, torch.tensor([d, 0.0]), SETTINGS)
    assert after == [4.0, 1.0, 1.0, 1.0]


def test_past_its_peak_a_link_refuses_a_rise_above_the_peak():
    """A slow liar stays under 3x the median but climbs over the link's peak; a link whose
    distances still grow (peak among the last ``settle``) is judged by the median alone."""
    settings = rb.RobustSettings(tau=3.0, window=6, settle=2, warmup=2)
    a = torch.zeros(2)
    past_peak = [1.0, 2.0, 1.5, 1.2, 1.1]  # peak 2.0, older than the last 2
    assert rb.threshold(past_peak, settings) == 2.0
    used, after = rb.judge("drop", past_peak, a, torch.tensor([2.1, 0.0]), settings)
    assert used is None and after == past_peak  # a refused distance never raises the peak
    used, _ = rb.judge("drop", past_peak, a, torch.tensor([1.9, 0.0]), settings)
    assert used is not None
    growing = [1.0, 1.2, 1.5, 2.0]
    assert rb.threshold(growing, settings) == pytest.approx(3.0 * 1.35)
    used, _ = rb.judge("drop", growing, a, torch.tensor([2.5, 0.0]), settings)
    assert used is not None


def test_clip_pulls_an_outlier_to_the_threshold():
    a, b = torch.tensor([1.0, 1.0]), torch.tensor([1.0, 31.0])  # d = 30; limit 3·2 = 6
    used, history = rb.judge("clip", [1.0, 2.0, 3.0], a, b, SETTINGS)
    assert used.tolist() == pytest.approx([1.0, 7.0]) and history == [1.0, 2.0, 3.0, 6.0]


def test_both_ends_of_a_link_decide_alike():
    """Same pair, same history: the same decision, and clipped values that keep p_ij = −p_ji."""
    gen = torch.Generator().manual_seed(1)
    a, b = torch.randn(50, generator=gen), 5 * torch.randn(50, generator=gen)
    for rule in ("drop", "clip"):
        at_i = rb.judge(rule, [1.0, 1.2, 0.9], a, b, SETTINGS)
        at_j = rb.judge(rule, [1.0, 1.2, 0.9], b, a, SETTINGS)
        assert at_i[1] == at_j[1]
        if rule == "drop":
            assert at_i[0] is None and at_j[0] is None
        else:  # ρ(Θ_i − Θ_j') at i is minus ρ(Θ_j − Θ_i') at j
            torch.testing.assert_close(a - at_i[0], -(b - at_j[0]))


ALGO = dict(name="cadmm", primal_steps=5, rho=0.5, optimizer="sgd", lr=0.05, lr_final=0.05)


def attacked(topology: str, attack: str | None, rule: str, rounds: int = 60) -> list:
    n = 4
    cfg = CADMMConfig(**ALGO, robust=rule)
    fault = FaultConfig(rank=3, byzantine=attack, byzantine_round=20 if attack else None)

    def agent(ex):
        faults = Faults(fault, ex.rank)
        faults.arm(resumed=False)
        ex.outgoing = faults.outgoing
        algo = quadratic.make_agent(ex.rank, n, ex, cfg, rounds)
        return quadratic.trajectory(algo, rounds)[-1], algo.links_refused

    return LoopbackHub(build_graph(TopologyConfig(name=topology), n)).run(agent)


def test_without_an_attack_the_defence_changes_nothing():
    plain = attacked("complete", None, "none")
    for (p, _), (d, refused) in zip(plain, attacked("complete", None, "auto")):
        assert np.array_equal(p, d) and refused == []


@pytest.mark.parametrize("attack", BYZANTINE)
def test_drop_keeps_the_honest_agents_near_the_optimum_under_each_attack(attack):
    """A blatant lie (scale, random) is refused every round; a subtle one (stale, sign) is
    refused once it is far enough off to matter; noise is accepted while it is within 3x the
    link's typical distance, and what it does to the honest agents can make an honest link an
    outlier for a round too (then both of its ends refuse it)."""
    _, _, optimum = problem(4)
    results = attacked("complete", attack, "drop")
    for i, (theta, refused) in enumerate(results[:3]):
        assert np.linalg.norm(theta - optimum) < 0.5, attack  # ||Θ*|| = 0.4; no defence: 1e98
        if attack == "scale":
            assert refused == [(k, 3) for k in range(20, 60)]
        for k, j in refused:  # a refused honest link was refused at both ends
            assert j == 3 or (k, i) in results[j][1]


def test_without_the_defence_a_blatant_liar_ruins_the_honest_agents():
    _, _, optimum = problem(4)
    for theta, _ in attacked("complete", "scale", "none")[:3]:
        assert not np.linalg.norm(theta - optimum) < 1.0
