"""Lying neighbours: the injected lies, the link rules, and C-ADMM on the quadratic under attack."""

from __future__ import annotations

import math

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
    cfg = FaultConfig(rank=1, byzantine="scale", byzantine_round=0, also_lying=[4])
    second = Faults(cfg, rank=4)
    second.arm(resumed=False)
    assert second.outgoing(0, 3, torch.ones(2)).tolist() == [10.0, 10.0]


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"byzantine": "flip", "byzantine_round": 1}, "fault.byzantine='flip' is unknown"),
        ({"byzantine": "scale"}, "set both or neither"),
        ({"byzantine_round": 3}, "set both or neither"),
        ({"byzantine": "scale", "byzantine_round": -1}, "fault.byzantine_round=-1"),
        ({"byzantine_factor": 1.0}, "fault.byzantine_factor=1.0"),
        ({"also_lying": [2]}, r"fault.also_lying=\[2\]: .*fault.byzantine set"),
        (
            {"byzantine": "sign", "byzantine_round": 0, "also_lying": [-1]},
            r"fault.also_lying=\[-1\]",
        ),
    ],
)
def test_bad_byzantine_settings_are_refused_naming_the_field(fields, message):
    with pytest.raises(ValueError, match=message):
        FaultConfig(**fields)


def test_bad_robust_settings_are_refused_naming_the_field():
    with pytest.raises(ValueError, match="algorithm.robust='clip' is unknown"):
        CADMMConfig(robust="clip")
    for field, value in (("size", 1.0), ("step", float("inf")), ("turn", 0.0)):
        with pytest.raises(ValueError, match=f"robust {field}="):
            rb.RobustSettings(**{field: value})
    with pytest.raises(ValueError, match="robust cos_min=1.0"):
        rb.RobustSettings(cos_min=1.0)
    with pytest.raises(ValueError, match="robust window=0"):
        rb.RobustSettings(window=0)
    assert rb.resolve("auto") == "drop"


def verdict(origin, own, theirs, memory=None, layers=()):
    """The screen's verdict on one pair, with the default limits."""
    pair = rb.Pair(torch.tensor(own), torch.tensor(theirs))
    numbers, _ = rb.measure(origin, pair, memory or rb.LinkMemory(), list(layers), window=5)
    return rb.verdict(numbers, rb.RobustSettings())


def test_the_screen_by_hand():
    """Each test on a pair chosen to fail it alone; Θ⁰ = 0."""
    o, me = torch.zeros(4), [1.0, 1.0, 0.0, 0.0]
    assert verdict(o, me, [1.2, 0.8, 0.1, 0.0]) is None  # an honest neighbour
    assert verdict(o, me, [3.5, 3.5, 0.0, 0.0]) == "size"  # 3.5x as far from Θ⁰
    assert verdict(o, me, [0.3, 0.3, 0.0, 0.0]) == "size"  # a third as far
    assert verdict(o, me, [0.0, 0.0, 0.0, 0.0]) == "size"  # never moved while I did
    assert verdict(o, me, [-1.0, -1.0, 0.0, 0.0]) == "direction"  # the change reversed
    assert verdict(o, me, [-0.1, 0.0, 1.0, 1.0]) == "direction"  # just past a right angle
    assert verdict(o, me, [0.0, 0.1, 1.0, 1.0]) is None  # cos > 0: passes (docs/security.md)
    assert verdict(o, me, [1.2, 0.25, 0.0, 0.0], layers=[(1, 2)]) == "size"  # one layer 4x
    assert verdict(o, me, [1.2, 0.25, 0.0, 0.0]) is None  # the whole vector within 3x
    half = rb.Pair(torch.tensor([0.5, 0.5, 0.0, 0.0]), torch.tensor([0.5, 0.5, 0.0, 0.0]))
    assert verdict(o, me, [1.0, 1.1, 0.0, 0.0], rb.LinkMemory(last=half)) is None
    assert verdict(o, me, [0.5, 0.5, 0.0, 0.0], rb.LinkMemory(last=half)) == "step"  # replayed
    far = rb.Pair(half.own, torch.tensor([-1.0, -1.0, 0.0, 0.0]))
    assert verdict(o, me, [1.0, 1.0, 0.0, 0.0], rb.LinkMemory(last=far)) == "step"  # 4x my step
    assert verdict(o, [0.0] * 4, [0.0] * 4) is None  # round 0: everyone sends Θ⁰
    # against the highest of the last 5 cosines: cos 0.970 is 0.015 below 0.985, 0.025 below
    # 0.995 (however low the others are)
    turned = rb.LinkMemory(cosines=[0.95, 0.96, 0.97, 0.98, 0.985])
    tilted = [1.0, 1.0, 0.0, 0.0], [1.0, 0.6, 0.0, 0.0]  # cos 0.970
    assert verdict(o, *tilted, turned) is None
    turned.cosines = [0.90, 0.91, 0.92, 0.93, 0.995]
    assert verdict(o, *tilted, turned) == "turn"
    turned.cosines = turned.cosines[1:]  # fewer than 5: not armed yet
    assert verdict(o, *tilted, turned) is None


def test_a_link_remembers_its_last_pair_and_the_cosines_it_used_or_turned():
    memory = rb.LinkMemory()
    for k in range(12):
        pair = rb.Pair(torch.tensor([float(k)]), torch.tensor([float(k)]))
        test = [None, "size", "turn", "direction"][k % 4]
        memory.remember(pair, 0.5 + k / 100, test, window=4)
        assert int(memory.last.own[0]) == k
    # used (k % 4 == 0) and turned (k % 4 == 2) messages join, the last 4
    assert memory.cosines == pytest.approx([0.54, 0.56, 0.58, 0.60])
    memory.remember(pair, None, None, window=4)  # a zero displacement: no cosine to keep
    assert memory.cosines == pytest.approx([0.54, 0.56, 0.58, 0.60])
    back = rb.LinkMemory.of_state(memory.state())
    assert torch.equal(back.last.theirs, memory.last.theirs) and back.cosines == memory.cosines


def judged(cosines: list[float]) -> list[str | None]:
    """The verdict on each of a link's messages in turn, the two ends' displacements at the
    given cosines (Θ⁰ = 0, unit length, in a plane: nothing but ``turn`` can fail)."""
    memory, verdicts = rb.LinkMemory(), []
    for c in cosines:
        own = torch.tensor([1.0, 0.0], dtype=torch.float64)
        theirs = torch.tensor([c, math.sqrt(1.0 - c * c)], dtype=torch.float64)
        pair = rb.Pair(own, theirs)
        numbers, cosine = rb.measure(torch.zeros(2), pair, memory, [], window=5)
        numbers["step"] = 1.0  # the test is turn's alone
        verdicts.append(rb.verdict(numbers, rb.RobustSettings()))
        memory.remember(pair, cosine, verdicts[-1], window=5)
    return verdicts


def test_a_lie_that_keeps_turning_is_refused_and_a_link_turned_once_is_not_locked_out():
    honest = [0.70 + 0.02 * k for k in range(10)]  # rising to 0.88, as C-ADMM draws agents in
    # a reversed change from round 10: 0.006 a round, too slow for one round's fall to show
    lie = judged(honest + [0.88 - 0.006 * k for k in range(1, 21)])
    assert lie[:12] == [None] * 12 and all(v == "turn" for v in lie[14:]), lie
    # an honest cosine that falls once by 0.015 and steadies is always used
    assert judged(honest + [0.865] * 10) == [None] * 20
    # one that falls once by 0.03 is refused for at most the window, then used again
    once = judged(honest + [0.85] * 10)
    assert once[10:15].count("turn") <= 5 and once[15:] == [None] * 5, once


def test_the_screen_is_the_same_at_both_ends():
    gen = torch.Generator().manual_seed(3)
    origin = torch.randn(64, generator=gen, dtype=torch.float64)
    for scale in (1.0, 1.4, 2.5, 4.0, -1.0):
        a = origin + torch.randn(64, generator=gen, dtype=torch.float64)
        noise = torch.randn(64, generator=gen, dtype=torch.float64)
        b = origin + scale * (a - origin) + 0.3 * noise
        la, lb = origin + 0.5 * (a - origin), origin + 0.4 * (b - origin)
        cosines = [0.9, 0.95, 0.97, 0.99, 0.99]
        at_i = rb.LinkMemory(last=rb.Pair(la, lb), cosines=cosines)
        at_j = rb.LinkMemory(last=rb.Pair(lb, la), cosines=cosines)
        for layers in ([], [(0, 32)]):
            mine, _ = rb.measure(origin, rb.Pair(a, b), at_i, layers, window=5)
            theirs, _ = rb.measure(origin, rb.Pair(b, a), at_j, layers, window=5)
            assert mine == theirs  # bit for bit
            assert rb.verdict(mine, rb.RobustSettings()) == rb.verdict(theirs, rb.RobustSettings())


ALGO = dict(name="cadmm", primal_steps=5, rho=0.5, optimizer="adam", lr=0.05, lr_final=0.005)
DIM, NOISE, LIAR = 64, 0.3, 3
"""The quadratic as the screen meets a field: 64 values, Adam, a noisy gradient per step, every
agent measuring one scene (``quadratic.make_agent``)."""


class Listener:
    """Local variables that record which neighbours' weights they were handed each round."""

    def __init__(self) -> None:
        self.rounds: list[tuple[int, list[int]]] = []

    def zero_grad(self) -> None: ...

    def step(self) -> None: ...

    def heard(self, k: int, fields: dict) -> None:
        self.rounds.append((k, sorted(fields)))


def attacked(attack: str | None, rule: str, start: int = 0, alone: bool = False) -> list:
    """Each agent's Θ after 60 rounds and the messages it refused; agent 3 lies from
    ``start``. ``alone``: the three honest agents without agent 3 (the best a defence can do)."""
    out = team(attack, rule, start, 60, LIAR if alone else 4)
    return [(thetas[-1], refused) for thetas, refused, _ in out]


def team(attack: str | None, rule: str, start: int, rounds: int, n: int = 4) -> list:
    """Each agent's Θ per round, the messages it refused and, per round, the neighbours whose
    weights its own variables were handed (``Listener``); agent 3 lies from ``start``."""
    cfg = CADMMConfig(**ALGO, robust=rule)
    fault = FaultConfig(rank=LIAR, byzantine=attack, byzantine_round=start if attack else None)

    def agent(ex):
        faults = Faults(fault, ex.rank)
        faults.arm(resumed=False)
        ex.outgoing = faults.outgoing
        algo = quadratic.make_agent(
            ex.rank, n, ex, cfg, rounds, scene=True, noise=NOISE, dim=DIM
        )
        algo.local = listener = Listener()
        return quadratic.trajectory(algo, rounds), algo.links_refused, listener.rounds

    return LoopbackHub(build_graph(TopologyConfig(name="complete"), n)).run(agent)


def test_without_an_attack_the_defence_changes_nothing():
    plain = attacked(None, "none")
    for (p, _), (d, refused) in zip(plain, attacked(None, "auto")):
        assert np.array_equal(p, d) and refused == []


@pytest.mark.parametrize(
    "attack, start", [(a, 0) for a in BYZANTINE] + [(a, 20) for a in ("scale", "random", "stale")]
)
def test_the_honest_agents_refuse_the_liar_and_no_one_else(attack, start):
    """Every message the liar sends that is not Θ⁰ is refused, no honest one is, and the
    honest agents end as close to their own optimum as a team that never heard the liar. (A
    reversed change that begins late is the ``turn`` test's, which the fields of trust.md
    exercise: on this quadratic the honest agents' cosines wander by more than a field's.)"""
    a, b, _ = problem(4, scene=True, dim=DIM)
    gram = sum(ai.T @ ai for ai in a[:LIAR])
    honest_optimum = np.linalg.solve(gram, sum(ai.T @ bi for ai, bi in zip(a[:LIAR], b[:LIAR])))
    alone = [np.linalg.norm(t - honest_optimum) for t, _ in attacked(None, "none", alone=True)]
    results = attacked(attack, "auto", start)
    # the first stale or reversed message is the true Θ; and Θ⁰ = 0 here, so in round 0
    # every lie is Θ⁰ (10 · 0, noise of norm 0)
    first = start + 1 if attack in ("stale", "sign") or start == 0 else start
    for i, (theta, refused) in enumerate(results[:LIAR]):
        assert all(j == LIAR for _, j, _ in refused), refused
        assert [k for k, _, _ in refused] == list(range(first, 60)), (attack, refused)
        assert np.linalg.norm(theta - honest_optimum) < alone[i] + 0.1


def test_without_the_defence_a_liar_ruins_the_honest_agents():
    _, _, optimum = problem(4, scene=True, dim=DIM)
    for attack in BYZANTINE:
        for theta, _ in attacked(attack, "none")[:LIAR]:
            assert not np.linalg.norm(theta - optimum) < 1.0, attack


def test_an_agents_own_variables_hear_only_the_messages_it_used():
    """A robot registers its frame against the weights C-ADMM used (``Algorithm.tell_local``):
    the liar's refused messages never reach it; without the defence every message does."""
    n, rounds = 4, 12
    for _, refused, heard in team("scale", "auto", 0, rounds)[:LIAR]:
        assert refused  # the liar's messages after Θ⁰ are refused ...
        used = dict(heard)
        for k, j, _ in refused:  # ... and never handed on
            assert j not in used.get(k, [])
    for i, (_, refused, heard) in enumerate(team("scale", "none", 0, rounds)[:LIAR]):
        others = [j for j in range(n) if j != i]
        assert not refused and [ids for _, ids in heard] == [others] * rounds
