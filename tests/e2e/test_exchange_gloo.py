"""The exchange and the bookkeeping collectives over real gloo processes: hand values, bad
neighbours, stalls, agents that leave or never arrive."""

from __future__ import annotations

import time

import pytest
import torch
from gloo import run_group
from test_exchange import CASES, REASONS, bad_neighbour_agent, expected, payload, run_rounds

from ddnerf.comm import HEADER_BYTES, GlooExchange, LoopbackHub, PeerLost, PeerTimeout, checkin
from ddnerf.comm import dist as ddist
from ddnerf.comm.topology import TopologyConfig, build_graph


def gloo_agent(rank: int, world_size: int) -> dict:
    """Everything checked on a real group, in one spawned run."""
    out = {}
    for name, size, dtype in CASES:
        ex = GlooExchange(build_graph(TopologyConfig(name=name), world_size), rank)
        out[name] = run_rounds(ex, size, dtype)
    # Tensors returned by one call must survive the next call (double-buffered receives).
    ex = GlooExchange(build_graph(TopologyConfig(name="ring"), world_size), rank)
    first = ex.exchange(payload(rank, 0, 3, torch.float32), 0)
    ex.exchange(payload(rank, 1, 3, torch.float32), 1)
    out["first_after_next"] = {j: t.tolist() for j, t in first.items()}
    out["all_mean"] = ddist.all_mean(torch.tensor([rank, 2.0 * rank])).tolist()
    out["gather"] = ddist.gather_objects({"rank": rank})
    out["broadcast"] = ddist.broadcast_object("from 0" if rank == 0 else "other")
    out["all_gather"] = ddist.all_gather_objects(rank * rank)
    ddist.barrier()
    return out


@pytest.mark.parametrize("world_size", [2, 3])
def test_gloo_exchange_matches_hand_values_and_loopback(world_size, tmp_path):
    results = run_group(gloo_agent, world_size, tmp_path, timeout_s=90)
    for name, size, dtype in CASES:
        hub = LoopbackHub(build_graph(TopologyConfig(name=name), world_size))
        loop = hub.run(run_rounds, size, dtype)
        for rank in range(world_size):
            want = expected(name, world_size, rank, size, dtype)
            assert results[rank][name] == want, (name, rank)
            assert loop[rank] == want, (name, rank)
    ring = build_graph(TopologyConfig(name="ring"), world_size)
    mean = (world_size - 1) / 2
    for rank, res in enumerate(results):
        want = {j: payload(j, 0, 3, torch.float32).tolist() for j in ring.neighbors(rank)}
        assert res["first_after_next"] == want
        assert res["all_mean"] == pytest.approx([mean, 2 * mean])
        assert res["gather"] == ([{"rank": r} for r in range(world_size)] if rank == 0 else None)
        assert res["broadcast"] == "from 0"
        assert res["all_gather"] == [r * r for r in range(world_size)]


def _gloo_bad_neighbour(rank: int, world_size: int) -> dict[str, list]:
    """Each kind of garbage in turn, each over a fresh exchange of one group."""
    line = build_graph(TopologyConfig(name="line"), world_size)
    return {k: bad_neighbour_agent(GlooExchange(line, rank, timeout_s=30), k) for k in REASONS}


@pytest.fixture(scope="module")
def bad_over_gloo(tmp_path_factory) -> dict[str, list]:
    """{kind of garbage: [agent 0, agent 1]} over one real 2-process group."""
    ranks = run_group(_gloo_bad_neighbour, 2, tmp_path_factory.mktemp("bad"), timeout_s=90)
    return {kind: [ranks[0][kind], ranks[1][kind]] for kind in REASONS}


@pytest.mark.parametrize("kind", ["nan", "size", "dtype"])
def test_bad_buffer_is_rejected_and_the_link_counts_as_down(kind, bad_over_gloo):
    loop = LoopbackHub(build_graph(TopologyConfig(name="line"), 2)).run(bad_neighbour_agent, kind)
    for res in (loop, bad_over_gloo[kind]):
        (got0, rejected0, received0), (got1, rejected1, _) = res
        # agent 0 hears agent 1 in rounds 0 and 2 only; agent 1 hears agent 0 every round
        assert got0 == [{1: [10.0] * 3}, {}, {1: [12.0] * 3}]
        assert got1 == [{0: [float(r)] * 3} for r in range(3)]
        assert rejected0 == [[1, 1, REASONS[kind]]] and rejected1 == []
        bad_bytes = {"nan": 12, "size": 20, "dtype": 24}[kind]
        assert received0 == 3 * HEADER_BYTES + 2 * 12 + bad_bytes  # a rejected message arrived


def _stalling_pair(rank: int, world_size: int, stall_s: float) -> dict:
    ex = GlooExchange(build_graph(TopologyConfig(name="line"), 2), rank, timeout_s=1.5)
    ex.exchange(torch.ones(3), 0)
    if rank == 1:
        time.sleep(stall_s)  # stops answering in round 1
        return {}
    start = time.monotonic()
    try:
        ex.exchange(torch.ones(3), 1)
    except PeerTimeout as e:
        return {"error": str(e), "peer": e.peer, "waited": time.monotonic() - start}
    return {"error": None}


def test_stalled_neighbour_raises_within_the_timeout_naming_it(tmp_path):
    res = run_group(_stalling_pair, 2, tmp_path, 6.0, timeout_s=90)[0]
    assert res["peer"] == 1 and "neighbour 1 sent nothing for 1.5 s in round 1" in res["error"]
    assert 1.4 < res["waited"] < 5.0


def _leaving_pair(rank: int, world_size: int) -> dict:
    ex = GlooExchange(build_graph(TopologyConfig(name="line"), 2), rank, timeout_s=30)
    ex.exchange(torch.ones(3), 0)
    if rank == 1:
        return {}  # leaves: the group is destroyed and its connections close
    try:
        ex.exchange(torch.ones(3), 1)
    except PeerLost as e:
        return {"error": str(e), "peer": e.peer}
    return {"error": None}


def test_neighbour_that_dies_is_named(tmp_path):
    res = run_group(_leaving_pair, 2, tmp_path, timeout_s=90)[0]
    assert res["peer"] == 1 and "neighbour 1 left in round 1" in res["error"]


def _checkin_with_a_straggler(rank: int, world_size: int, late: int) -> dict:
    checkin.checkin(10, "the first meeting")  # everyone arrives
    if rank == late:
        time.sleep(5)
        return {}
    try:
        checkin.checkin(1.0, "round 3's metrics")
    except PeerTimeout as e:
        return {"error": str(e), "peer": e.peer}
    return {"error": None}


@pytest.mark.parametrize("late", [2, 0])
def test_checkin_names_the_agent_that_does_not_arrive(late, tmp_path):
    res = run_group(_checkin_with_a_straggler, 3, tmp_path, late, timeout_s=90)
    for rank in {0, 1, 2} - {late}:
        assert res[rank]["peer"] == late, res[rank]
        assert f"agent {late} did not reach round 3's metrics within 1 s" in res[rank]["error"]


def _checkin_after_a_stop(rank: int, world_size: int) -> dict:
    checkin.checkin(10, "the first meeting")
    if rank == 1:
        checkin.announce_stop("agent 1: non-finite loss in round 3")
        return {}
    start = time.monotonic()
    try:
        checkin.checkin(30, "round 3's metrics")
    except PeerLost as e:
        return {"error": str(e), "peer": e.peer, "waited": time.monotonic() - start}
    return {"error": None}


def test_checkin_stops_at_once_when_an_agent_announced_its_stop(tmp_path):
    res = run_group(_checkin_after_a_stop, 3, tmp_path, timeout_s=90)
    for rank in (0, 2):
        assert res[rank]["peer"] == 1 and res[rank]["waited"] < 10
        assert res[rank]["error"] == (
            f"agent {rank}: agent 1 stopped (non-finite loss in round 3) before round 3's metrics"
        )


def _gather_after_a_peer_left(rank: int, world_size: int) -> dict:
    ddist.barrier()
    if rank == 1:
        return {}  # leaves: its connections close
    time.sleep(1.0)
    try:
        ddist.guarded("round 5's metrics", ddist.gather_objects, {"rank": rank})
    except PeerLost as e:
        return {"error": str(e)}
    return {"error": None}


def test_a_bookkeeping_collective_that_breaks_is_one_line(tmp_path):
    err = run_group(_gather_after_a_peer_left, 2, tmp_path, timeout_s=90)[0]["error"]
    assert err.startswith("agent 0: the group failed at round 5's metrics (") and "\n" not in err
