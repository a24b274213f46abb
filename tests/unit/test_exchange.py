"""Neighbour exchange over real gloo processes and the in-process loopback hub."""

import socket

import pytest
import torch

from ddnerf.comm import HEADER_BYTES, ByteLedger, GlooExchange, LoopbackHub
from ddnerf.comm import dist as ddist
from ddnerf.comm.message import message_problem
from ddnerf.comm.rendezvous import name_agents
from ddnerf.comm.topology import TopologyConfig, build_graph

ROUNDS = 3
# (topology, buffer length, dtype): different sizes and dtypes so byte counts cannot coincide
CASES = [("ring", 5, torch.float64), ("line", 7, torch.float32), ("star", 4, torch.int32)]


def payload(rank: int, rnd: int, size: int, dtype: torch.dtype) -> torch.Tensor:
    """What agent ``rank`` sends in round ``rnd``: ``rank * 1000 + rnd + [0, 1, ..., size-1]``."""
    return (rank * 1000 + rnd + torch.arange(size)).to(dtype)


def run_rounds(ex, size: int, dtype: torch.dtype) -> dict:
    """Exchanges ROUNDS payloads; returns what arrived and the ledger, as plain lists."""
    received = []
    for rnd in range(ROUNDS):
        got = ex.exchange(payload(ex.rank, rnd, size, dtype), rnd)
        received.append({j: (t.dtype, t.tolist()) for j, t in got.items()})
    led = ex.ledger
    return {"received": received, "ledger": (led.sent, led.received, led.per_round)}


def expected(name: str, n: int, rank: int, size: int, dtype: torch.dtype) -> dict:
    nbrs = build_graph(TopologyConfig(name=name), n).neighbors(rank)
    received = [
        {j: (dtype, payload(j, rnd, size, dtype).tolist()) for j in nbrs} for rnd in range(ROUNDS)
    ]
    per_message = HEADER_BYTES + size * torch.tensor([], dtype=dtype).element_size()
    nbytes = per_message * len(nbrs)
    ledger = (nbytes * ROUNDS, nbytes * ROUNDS, [(rnd, nbytes, nbytes) for rnd in range(ROUNDS)])
    return {"received": received, "ledger": ledger}


def test_loopback_complete_four_agents_by_hand():
    g = build_graph(TopologyConfig(name="complete"), 4)
    res = LoopbackHub(g).run(run_rounds, 2, torch.float32)
    # agent 2 in round 1 gets j*1000 + 1 + [0, 1] from each j != 2; (32 B + 2 floats * 4 B) * 3
    assert res[2]["received"][1] == {
        0: (torch.float32, [1.0, 2.0]),
        1: (torch.float32, [1001.0, 1002.0]),
        3: (torch.float32, [3001.0, 3002.0]),
    }
    assert res[2]["ledger"] == (120 * ROUNDS, 120 * ROUNDS, [(r, 120, 120) for r in range(ROUNDS)])


def test_loopback_returns_private_copies():
    def agent(ex):
        buf = torch.full((3,), float(ex.rank))
        got = ex.exchange(buf, 0)
        buf.fill_(-1.0)  # must not change what the neighbour received
        got[1 - ex.rank].fill_(99.0)  # must not change the neighbour's own buffer
        return ex.exchange(torch.full((3,), float(ex.rank)), 1)[1 - ex.rank].tolist()

    g = build_graph(TopologyConfig(name="line"), 2)
    assert LoopbackHub(g).run(agent) == [[1.0] * 3, [0.0] * 3]


GARBAGE = {
    "nan": lambda buf: torch.full_like(buf, float("nan")),
    "size": lambda buf: torch.cat([buf, buf[:2]]),
    "dtype": lambda buf: buf.to(torch.float64),
    "round": None,  # the header names another round: see bad_neighbour_agent
}
REASONS = {
    "nan": "3 of its 3 values are not finite",
    "size": "it holds 5 values, not 3",
    "dtype": "its dtype is float64, not float32",
}


def bad_neighbour_agent(ex, kind: str) -> list:
    """Agent 1 sends garbage of ``kind`` in round 1 only; returns what each round delivered."""
    if ex.rank == 1 and kind in GARBAGE and GARBAGE[kind] is not None:
        ex.outgoing = lambda rnd, peer, buf: GARBAGE[kind](buf) if rnd == 1 else buf
    got = []
    for rnd in range(3):
        out = ex.exchange(torch.full((3,), float(10 * ex.rank + rnd)), rnd)
        got.append({j: t.tolist() for j, t in out.items()})
    return [got, [list(r) for r in ex.ledger.rejected], ex.ledger.received]


def test_message_problem_checks_round_size_dtype_and_values():
    good = torch.ones(4)
    assert message_problem(good, 7, 4, torch.float32, 7) is None
    assert message_problem(good, 6, 4, torch.float32, 7) == "it is from round 6, not 7"
    assert message_problem(good, 7, 5, torch.float32, 7) == "it holds 4 values, not 5"
    assert "float64" in message_problem(good.double(), 7, 4, torch.float32, 7)
    inf = torch.tensor([1.0, float("inf"), 2.0, float("-inf")])
    assert message_problem(inf, 7, 4, torch.float32, 7) == "2 of its 4 values are not finite"
    ints = torch.arange(4, dtype=torch.int32)
    assert message_problem(ints, 7, 4, torch.int32, 7) is None


def test_exchange_rejects_non_flat_buffer():
    ex = LoopbackHub(build_graph(TopologyConfig(name="line"), 2)).exchange_for(0)
    with pytest.raises(ValueError, match="1-D and contiguous"):
        ex.exchange(torch.zeros(2, 2), 0)
    with pytest.raises(ValueError, match="1-D and contiguous"):
        ex.exchange(torch.zeros(4)[::2], 0)


def test_ledger_by_round_sums_calls_of_one_round():
    led = ByteLedger()
    led.record(0, 8, 8)
    led.record(0, 4, 4)  # e.g. DSGT's second buffer
    led.record(1, 8, 6)
    assert (led.sent, led.received) == (20, 18)
    assert led.by_round() == {0: (12, 12), 1: (8, 6)}


def _clear_launcher_env(monkeypatch):
    for var in ["RANK", "WORLD_SIZE", "MASTER_ADDR", "MASTER_PORT", "TORCHELASTIC_RUN_ID"]:
        monkeypatch.delenv(var, raising=False)


def test_world_one_without_launcher(monkeypatch):
    _clear_launcher_env(monkeypatch)
    monkeypatch.setenv("LOCAL_RANK", "3")  # must not pick a device without a launcher
    assert not ddist.launched_by_torchrun()
    info = ddist.init_from_env(timeout_s=30)
    try:
        assert (info.rank, info.world_size, info.local_rank, info.local_world_size) == (0, 1, 0, 1)
        assert info.device == torch.device("cpu") and info.is_main
        assert ddist.all_mean(torch.tensor([2, 4])).tolist() == [2.0, 4.0]
        assert ddist.gather_objects("a") == ["a"] and ddist.all_gather_objects(1) == [1]
        assert ddist.broadcast_object("b") == "b"
        ex = GlooExchange(build_graph(TopologyConfig(name="ring"), 1), 0)
        assert ex.exchange(torch.ones(4), 0) == {}
        assert ex.ledger.per_round == [(0, 0, 0)] and ex.ledger.sent == 0
        with pytest.raises(RuntimeError, match="already initialised"):
            ddist.init_from_env()
    finally:
        ddist.destroy()


def test_torchrun_env_gives_cpu_device(monkeypatch):
    _clear_launcher_env(monkeypatch)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {"RANK": "0", "WORLD_SIZE": "1", "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port)}
    for k, v in {**env, "LOCAL_RANK": "0", "LOCAL_WORLD_SIZE": "1"}.items():
        monkeypatch.setenv(k, v)
    assert ddist.launched_by_torchrun()
    info = ddist.init_from_env(timeout_s=30, use_cuda=False)
    try:
        assert (info.rank, info.world_size, info.device) == (0, 1, torch.device("cpu"))
    finally:
        ddist.destroy()


def test_collectives_without_a_group_act_as_world_one():
    assert ddist.all_mean(torch.tensor([1.0, 3.0])).tolist() == [1.0, 3.0]
    assert ddist.gather_objects(5) == [5] and ddist.broadcast_object(6) == 6
    ddist.barrier()


@pytest.mark.parametrize("agents, cores, threads", [(1, 8, 8), (3, 8, 2), (2, 2, 1), (3, 2, 1)])
def test_cpu_share(agents, cores, threads):
    assert ddist.cpu_share(agents, cores=cores) == threads


def test_cpu_share_and_set_threads_reject_zero():
    with pytest.raises(ValueError, match="local_world_size=0"):
        ddist.cpu_share(0)
    with pytest.raises(ValueError, match="n=0"):
        ddist.set_threads(0)
    before = torch.get_num_threads()
    try:
        ddist.set_threads(1)
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_init_group_rejects_bad_rank(tmp_path):
    with pytest.raises(ValueError, match="rank=2"):
        ddist.init_group(2, 2, tmp_path / "store")


def test_missing_agents_are_named_in_one_phrase():
    assert name_agents([2]) == "agent 2" and name_agents([1, 3]) == "agents 1, 3"
