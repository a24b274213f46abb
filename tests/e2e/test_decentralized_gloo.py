"""DSGD, DSGT and C-ADMM over real gloo processes: the same values as the loopback runs, dropped
links that never deadlock, moving robots."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gloo import run_group
from quadratic import make_agent, problem, trajectory
from test_decentralized import CADMM, CASES, loopback_run, schedule, worst_error

from ddnerf.comm import GlooExchange
from ddnerf.comm.schedule import CommSchedule, Robots
from ddnerf.comm.topology import TopologyConfig, build_graph

TWO = ["dsgd", "dsgt"]
DROP_ROUNDS = 50


def gloo_agent(rank: int, world_size: int, cfg, rounds: int, sched: CommSchedule):
    exchange = GlooExchange(sched.potential, rank)
    algo = make_agent(rank, world_size, exchange, cfg, rounds, sched)
    return trajectory(algo, rounds), exchange.ledger.sent


def lossy_line() -> CommSchedule:
    return schedule(3, "line", seed=2, drop_prob=0.3)


def team(rank: int, world_size: int) -> dict:
    """Every run of this module, in turn, over one real 3-process group."""
    out = {name: gloo_agent(rank, world_size, CASES[name][0], 60, lossy_line()) for name in TWO}
    out["drop"] = drop_probe(rank, world_size, DROP_ROUNDS)
    out["robots"] = gloo_agent(rank, world_size, CADMM, 40, proximity_schedule())
    return out


@pytest.fixture(scope="module")
def over_gloo(tmp_path_factory) -> list[dict]:
    """What each rank of the group returned (``team``)."""
    return run_group(team, 3, tmp_path_factory.mktemp("gloo"), timeout_s=180)


@pytest.mark.parametrize("name", TWO)
def test_gloo_processes_match_loopback(over_gloo, name) -> None:
    cfg, _, _ = CASES[name]
    loop = loopback_run(3, cfg, 60, lossy_line())
    for rank in range(3):
        np.testing.assert_array_equal(over_gloo[rank][name][0], loop[rank])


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


def test_drop_schedule_over_gloo_never_deadlocks_and_both_ends_agree(over_gloo) -> None:
    rounds = DROP_ROUNDS
    heard = [res["drop"] for res in over_gloo]  # a mismatch would hang, then time out
    for i in range(3):
        for j in range(i + 1, 3):
            i_saw = [j in heard[i][k] for k in range(rounds)]
            j_saw = [i in heard[j][k] for k in range(rounds)]
            assert i_saw == j_saw, (i, j)
            assert 10 < sum(i_saw) < 40  # p = 0.5 over 50 rounds: both up and down rounds


def proximity_schedule() -> CommSchedule:
    # robots 0 and 2 stand 4 apart; robot 1 shuttles between them: linked to 0, to nobody, to 2
    trajs = [np.zeros((1, 3)), np.array([[0.0, 0, 0], [4.0, 0, 0]]), np.array([[4.0, 0, 0]])]
    everyone = build_graph(TopologyConfig(name="complete"), 3)
    return CommSchedule(everyone, robots=Robots(trajs, radius=1.5, period=8))


def test_moving_robots_survive_disconnected_rounds_and_still_agree(over_gloo) -> None:
    sched = proximity_schedule()
    assert sum(len(sched.components(k)) > 1 for k in range(8)) == 8  # never connected at once
    _, _, optimum = problem(3)
    loop = loopback_run(3, CADMM, 600, sched)
    assert worst_error([t[-1] for t in loop], optimum) < 1e-3  # connected over time is enough
    for rank in range(3):
        np.testing.assert_array_equal(over_gloo[rank]["robots"][0], loop[rank][:40])
