"""The communication schedule: frequency, seeded link drops and moving robots."""

from __future__ import annotations

import numpy as np
import pytest

from ddnerf.comm.schedule import (
    CommConfig,
    CommSchedule,
    Robots,
    link_up,
    trajectory_position,
)
from ddnerf.comm.topology import (
    ProximityConfig,
    TopologyConfig,
    build_graph,
    metropolis_weights,
    uniform_weights,
    within_radius,
)


def test_link_up_is_symmetric_deterministic_and_has_the_right_rate() -> None:
    draws = [link_up(7, k, 0, 2, 0.3) for k in range(4000)]
    assert draws == [link_up(7, k, 2, 0, 0.3) for k in range(4000)]
    assert draws == [link_up(7, k, 0, 2, 0.3) for k in range(4000)]
    assert 0.67 < np.mean(draws) < 0.73  # 4000 draws: σ ≈ 0.007 around 0.7
    assert draws != [link_up(8, k, 0, 2, 0.3) for k in range(4000)]  # the seed matters
    assert all(link_up(7, k, 0, 2, 0.0) for k in range(100))


def test_every_c_talks_in_rounds_divisible_by_c_and_reuses_that_round() -> None:
    sched = CommSchedule(build_graph(TopologyConfig(name="ring"), 3), CommConfig(every=4))
    assert [k for k in range(12) if sched.communicates(k)] == [0, 4, 8]
    assert [sched.source_round(k) for k in (0, 3, 4, 7, 9)] == [0, 0, 4, 4, 8]


def test_dropped_rounds_reuse_the_graph_of_their_communication_round() -> None:
    comm = CommConfig(every=2, drop_prob=0.5)
    sched = CommSchedule(build_graph(TopologyConfig(name="complete"), 4), comm, seed=3)
    for k in range(0, 40, 2):
        assert sched.graph(k + 1) == sched.graph(k)
        up = {e for e in sched.potential.edges if link_up(3, k, *e, 0.5)}
        assert set(sched.graph(k).edges) == up
        assert sched.links_dropped(k) == 6 - len(up)
    assert any(sched.links_dropped(k) for k in range(0, 40, 2))


@pytest.mark.parametrize("drop", [0.25, 0.5])
@pytest.mark.parametrize("weights", [metropolis_weights, uniform_weights])
def test_mixing_of_a_graph_with_dropped_links_is_still_doubly_stochastic(drop, weights) -> None:
    sched = CommSchedule(
        build_graph(TopologyConfig(name="complete"), 5), CommConfig(drop_prob=drop), seed=1
    )
    for k in range(30):
        g = sched.graph(k)
        w = weights(g)
        np.testing.assert_allclose(w, w.T)
        np.testing.assert_allclose(w.sum(axis=1), 1.0)
        for i in range(g.n):  # weight only on the links that are up
            assert set(np.flatnonzero(w[i])) - {i} == set(g.neighbors(i))


def test_trajectory_goes_there_and_back_linearly() -> None:
    path = np.array([[0.0, 0, 0], [2.0, 0, 0], [2.0, 2.0, 0]])  # two segments
    # period 8: s = k/8, u = 1 − |2s − 1|, path parameter 2u
    expected = {0: [0, 0, 0], 1: [1, 0, 0], 2: [2, 0, 0], 3: [2, 1, 0], 4: [2, 2, 0],
                5: [2, 1, 0], 6: [2, 0, 0], 7: [1, 0, 0], 8: [0, 0, 0]}
    for k, pos in expected.items():
        np.testing.assert_allclose(trajectory_position(path, k, 8), pos, atol=1e-12)
    np.testing.assert_allclose(trajectory_position(path[:1], 5, 8), [0, 0, 0])


def test_proximity_edges_follow_positions() -> None:
    pos = np.array([[0.0, 0, 0], [1.0, 0, 0], [3.0, 0, 0], [3.0, 0.5, 0]])
    assert within_radius(pos, 1.0) == [(0, 1), (2, 3)]
    assert within_radius(pos, 2.0) == [(0, 1), (1, 2), (2, 3)]  # |1 − 3| = √4.25 > 2
    assert within_radius(pos, 2.1) == [(0, 1), (1, 2), (1, 3), (2, 3)]
    assert within_radius(pos, 0.1) == []


def test_moving_robots_link_and_unlink_with_distance() -> None:
    # robot 0 stays at the origin; robot 1 goes out to x = 4 and back; robot 2 stays at x = 4
    trajs = [np.zeros((1, 3)), np.array([[0.0, 0, 0], [4.0, 0, 0]]), np.array([[4.0, 0, 0]])]
    robots = Robots(trajs, radius=1.5, period=8)  # robot 1 is at x = 0, 1, 2, 3, 4, 3, 2, 1
    everyone = build_graph(TopologyConfig(name="complete"), 3)
    sched = CommSchedule(everyone, robots=robots)
    edges = {k: sched.graph(k).edges for k in range(8)}
    assert edges[0] == edges[1] == ((0, 1),)
    assert edges[2] == ()  # x = 2: out of range of both: disconnected, every agent alone
    assert edges[3] == edges[4] == edges[5] == ((1, 2),)
    assert edges[7] == ((0, 1),)
    assert sched.components(2) == [[0], [1], [2]]
    assert sched.components(4) == [[0], [1, 2]]


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"every": 0}, "comm.every=0 must be >= 1"),
        ({"drop_prob": 1.0}, "comm.drop_prob=1.0 must be in [0, 1)"),
        ({"drop_prob": -0.1}, "comm.drop_prob=-0.1 must be in [0, 1)"),
    ],
)
def test_bad_comm_config_names_the_field(kw, message) -> None:
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace(")", r"\)")):
        CommConfig(**kw)


def test_proximity_radius_and_period_validated() -> None:
    with pytest.raises(ValueError, match="topology.radius=0.0 must be > 0"):
        ProximityConfig(radius=0.0)
    with pytest.raises(ValueError, match="topology.period=0 must be >= 1"):
        ProximityConfig(period=0)
