"""DSGD, DSGT and C-ADMM under the communication schedule, on the quadratic of quadratic.py.

Loopback threads and real gloo processes must agree exactly; dropped links and rare
communication must neither deadlock nor keep C-ADMM and DSGT from the consensus optimum.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gloo import run_group
from quadratic import make_agent, problem, trajectory

from ddnerf.algorithms import AlgorithmConfig, CADMMConfig, DSGDConfig, DSGTConfig
from ddnerf.comm.exchange import HEADER_BYTES, GlooExchange, LoopbackHub
from ddnerf.comm.schedule import CommConfig, CommSchedule, Robots
from ddnerf.comm.topology import TopologyConfig, build_graph

SGD = {"optimizer": "sgd", "reset_optimizer": False}
DSGT = DSGTConfig(name="dsgt", primal_steps=1, lr=0.05, lr_final=0.05, **SGD)
# DSGD with a constant step stalls O(α) away from Θ*; a decaying step closes the gap
DSGD = DSGDConfig(name="dsgd", primal_steps=1, lr=0.1, lr_final=1e-4, **SGD)
CADMM = CADMMConfig(
    name="cadmm", primal_steps=5, rho=0.5, optimizer="sgd", lr=0.05, lr_final=0.05
)
CASES = {"dsgt": (DSGT, 400, 1e-4), "dsgd": (DSGD, 1000, 0.08), "cadmm": (CADMM, 400, 1e-4)}


def schedule(n: int, topology: str = "ring", seed: int = 0, **comm) -> CommSchedule:
    return CommSchedule(build_graph(TopologyConfig(name=topology), n), CommConfig(**comm), seed)


def loopback_run(n: int, cfg: AlgorithmConfig, rounds: int, sched: CommSchedule):
    hub = LoopbackHub(sched.potential)
    return hub.run(lambda ex: trajectory(make_agent(ex.rank, n, ex, cfg, rounds, sched), rounds))


def gloo_agent(rank: int, world_size: int, cfg, rounds: int, sched: CommSchedule):
    exchange = GlooExchange(sched.potential, rank)
    algo = make_agent(rank, world_size, exchange, cfg, rounds, sched)
    return trajectory(algo, rounds), exchange.ledger.sent


def worst_error(finals, optimum) -> float:
    return max(float(np.linalg.norm(f - optimum)) for f in finals)


@pytest.mark.parametrize("name", ["dsgd", "dsgt"])
@pytest.mark.parametrize("topology", ["ring", "line", "complete"])
def test_loopback_reaches_the_consensus_optimum(name, topology) -> None:
    cfg, rounds, tol = CASES[name]
    _, _, optimum = problem(4)
    trajs = loopback_run(4, cfg, rounds, schedule(4, topology))
    assert worst_error([t[-1] for t in trajs], optimum) < tol


def test_dsgd_with_a_constant_step_stalls_and_dsgt_does_not() -> None:
    # the reason gradient tracking exists: same constant α, same rounds
    _, _, optimum = problem(4)
    const = DSGDConfig(name="dsgd", primal_steps=1, lr=0.05, lr_final=0.05, **SGD)
    dsgd = loopback_run(4, const, 400, schedule(4))
    dsgt = loopback_run(4, DSGT, 400, schedule(4))
    assert worst_error([t[-1] for t in dsgd], optimum) > 0.05
    assert worst_error([t[-1] for t in dsgt], optimum) < 1e-4


def test_dsgt_with_several_steps_per_round_and_adam() -> None:
    _, _, optimum = problem(3)
    cfg = DSGTConfig(name="dsgt", primal_steps=5, lr=0.05, lr_final=1e-4, optimizer="adam",
                          reset_optimizer=False)
    trajs = loopback_run(3, cfg, 400, schedule(3))
    assert worst_error([t[-1] for t in trajs], optimum) < 1e-3


@pytest.mark.parametrize("name", ["cadmm", "dsgd", "dsgt"])
@pytest.mark.parametrize("comm", [{"drop_prob": 0.5}, {"every": 4}])
def test_dropped_links_and_rare_communication_still_reach_it(name, comm) -> None:
    cfg, rounds, tol = CASES[name]
    _, _, optimum = problem(4)
    trajs = loopback_run(4, cfg, rounds, schedule(4, "ring", seed=5, **comm))
    assert worst_error([t[-1] for t in trajs], optimum) < tol


@pytest.mark.parametrize("name", ["dsgd", "dsgt"])
def test_gloo_processes_match_loopback(tmp_path, name) -> None:
    cfg, _, _ = CASES[name]
    sched = schedule(3, "line", seed=2, drop_prob=0.3)
    gloo = run_group(gloo_agent, 3, tmp_path, cfg, 60, sched)
    loop = loopback_run(3, cfg, 60, sched)
    for rank in range(3):
        np.testing.assert_array_equal(gloo[rank][0], loop[rank])


def drop_probe(rank: int, world_size: int, rounds: int) -> list[list[int]]:
    """Each round, sends [rank, round] to the peers the schedule names; records who answered."""
    sched = schedule(world_size, "complete", seed=11, drop_prob=0.5)
    exchange = GlooExchange(sched.potential, rank)
    heard = []
    for k in range(rounds):
        got = exchange.exchange(
            torch.tensor([rank, k], dtype=torch.float64), k, sched.peers(k, rank)
        )
        for j, buf in got.items():
            assert buf.tolist() == [j, k], (rank, j, k, buf)
        heard.append(sorted(got))
    return heard


def test_drop_schedule_over_gloo_never_deadlocks_and_both_ends_agree(tmp_path) -> None:
    rounds = 50
    heard = run_group(drop_probe, 3, tmp_path, rounds)  # a mismatch would hang, then time out
    for i in range(3):
        for j in range(i + 1, 3):
            i_saw = [j in heard[i][k] for k in range(rounds)]
            j_saw = [i in heard[j][k] for k in range(rounds)]
            assert i_saw == j_saw, (i, j)
            assert 10 < sum(i_saw) < 40  # p = 0.5 over 50 rounds: both up and down rounds


def test_ledger_with_every_4_is_exactly_a_quarter() -> None:
    def sent(every: int) -> list[int]:
        sched = schedule(3, "ring", every=every)
        hub = LoopbackHub(sched.potential)

        def agent(ex):
            trajectory(make_agent(ex.rank, 3, ex, CADMM, 40, sched), 40)
            return ex.ledger.sent, ex.ledger.received

        return hub.run(agent)

    full, quarter = sent(1), sent(4)
    message = HEADER_BYTES + 4 * 8  # header and DIM float64
    assert full[0] == (40 * 2 * message, 40 * 2 * message)  # rounds × neighbours × message
    for a in range(3):
        assert quarter[a][0] * 4 == full[a][0] and quarter[a][1] * 4 == full[a][1]


def test_dsgt_sends_twice_the_bytes_of_dsgd() -> None:
    def received(cfg) -> int:
        sched = schedule(3)
        hub = LoopbackHub(sched.potential)

        def agent(ex):
            trajectory(make_agent(ex.rank, 3, ex, cfg, 10, sched), 10)
            return ex.ledger.received

        return hub.run(agent)[0]

    # one message per neighbour and round: DSGT's payload is twice DSGD's, the header the same
    assert received(DSGD) == 10 * 2 * (HEADER_BYTES + 4 * 8)
    assert received(DSGT) == 10 * 2 * (HEADER_BYTES + 2 * 4 * 8)


def proximity_schedule() -> CommSchedule:
    # robots 0 and 2 stand 4 apart; robot 1 shuttles between them: linked to 0, to nobody, to 2
    trajs = [np.zeros((1, 3)), np.array([[0.0, 0, 0], [4.0, 0, 0]]), np.array([[4.0, 0, 0]])]
    everyone = build_graph(TopologyConfig(name="complete"), 3)
    return CommSchedule(everyone, robots=Robots(trajs, radius=1.5, period=8))


def test_moving_robots_survive_disconnected_rounds_and_still_agree(tmp_path) -> None:
    sched = proximity_schedule()
    assert sum(len(sched.components(k)) > 1 for k in range(8)) == 8  # never connected at once
    _, _, optimum = problem(3)
    loop = loopback_run(3, CADMM, 600, sched)
    assert worst_error([t[-1] for t in loop], optimum) < 1e-3  # connected over time is enough
    gloo = run_group(gloo_agent, 3, tmp_path, CADMM, 40, sched)
    for rank in range(3):
        np.testing.assert_array_equal(gloo[rank][0], loop[rank][:40])
