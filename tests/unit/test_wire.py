"""What travels on the wire: compressed messages, the emulated slow link, overlapped rounds."""

from __future__ import annotations

import time

import pytest
import quadratic
import torch

from ddnerf.algorithms import CADMMConfig, DSGDConfig
from ddnerf.comm import HEADER_BYTES, LoopbackHub
from ddnerf.comm.codecs import CodecSpec, wire_bytes
from ddnerf.comm.exchange import link_delay
from ddnerf.comm.schedule import CommConfig, CommSchedule
from ddnerf.comm.topology import Graph, TopologyConfig, build_graph

LINE = build_graph(TopologyConfig(name="line"), 2)
LOSSY = ["fp16", "bf16", "int8", "int4", "topk"]
P, ROUNDS = 1000, 4


def message(rank: int, rnd: int, numel: int = P) -> torch.Tensor:
    """Agent ``rank``'s buffer in round ``rnd``: random walk from a common start (seed 0)."""
    start = torch.randn(numel, generator=torch.Generator().manual_seed(0))
    step = torch.randn(numel, generator=torch.Generator().manual_seed(100 * rank + rnd + 1))
    return start + 0.1 * rnd * step


def compressed_agent(ex, compress: str) -> dict:
    """ROUNDS exchanges under ``compress``: what arrived, how this agent was seen, the ledger."""
    ex.configure(CommConfig(compress=compress, topk_fraction=0.1))
    got, seen = [], []
    for rnd in range(ROUNDS):
        out = ex.exchange(message(ex.rank, rnd), rnd)
        got.append({j: t.clone() for j, t in out.items()})
        seen.append({j: t.clone() for j, t in out.own.items()})
    return {"got": got, "seen": seen, "sent": ex.ledger.sent, "received": ex.ledger.received}


def test_without_compression_the_buffer_itself_is_sent():
    res = LoopbackHub(LINE).run(compressed_agent, "none")
    assert torch.equal(res[0]["got"][2][1], message(1, 2))
    assert res[0]["sent"] == ROUNDS * (HEADER_BYTES + 4 * P)


def _undecodable(ex) -> list:
    ex.configure(CommConfig(compress="topk"))
    if ex.rank == 1:  # every byte 0xFF: index −1 and NaN values
        ex.outgoing = lambda rnd, peer, wire: torch.full_like(wire, 255) if rnd == 1 else wire
    for rnd in range(3):
        ex.exchange(message(ex.rank, rnd), rnd)
    return [list(r) for r in ex.ledger.rejected]


def test_a_message_the_codec_cannot_decode_is_rejected():
    rejected0, rejected1 = LoopbackHub(LINE).run(_undecodable)
    assert rejected1 == [] and len(rejected0) == 1
    rnd, peer, reason = rejected0[0]
    assert (rnd, peer) == (1, 1) and reason.startswith("it cannot be decoded")


def test_link_delay_formula():
    # 1 MB over 8 Mbit/s: 1 s, plus 20 ms
    assert link_delay(1_000_000, 8.0, 20.0) == pytest.approx(1.02)
    assert link_delay(1_000_000, 0.0, 5.0) == pytest.approx(0.005)  # no bandwidth limit


def _timed(ex, comm: CommConfig, numel: int) -> list[float]:
    ex.configure(comm)
    times = []
    for rnd in range(3):
        buf = message(ex.rank, rnd, numel)
        t0 = time.perf_counter()
        ex.exchange(buf, rnd)
        times.append(time.perf_counter() - t0)
    return times


@pytest.mark.parametrize("compress", ["none", "topk"])
def test_emulated_delay_is_size_over_bandwidth_plus_latency(compress):
    numel = 125_000  # 500 kB of float32: 0.4 s at 10 Mbit/s
    comm = CommConfig(compress=compress, bandwidth_mbps=10.0, latency_ms=20.0)
    expected = link_delay(HEADER_BYTES + wire_bytes(CodecSpec(compress), numel), 10.0, 20.0)
    for times in LoopbackHub(LINE).run(_timed, comm, numel):
        for t in times:  # never early; late only by the codec's own work on a busy machine
            assert expected <= t <= 1.1 * expected + 0.3, (t, expected)


def _overlapped(ex, compute_s: float) -> list:
    """Start round k, compute, finish it at round k + 1: the link hides behind the compute."""
    ex.configure(CommConfig(bandwidth_mbps=10.0, latency_ms=20.0))
    pending, log = None, []
    for rnd in range(3):
        got = ex.finish(pending) if pending is not None else None
        pending = ex.start(message(ex.rank, rnd, 62_500), rnd)
        if got is not None:
            log.append((got.round, float(got[1 - ex.rank][0])))
        time.sleep(compute_s)  # the primal steps
    t0 = time.perf_counter()
    ex.finish(pending)
    return [log, time.perf_counter() - t0]


def test_overlap_hides_the_link_and_delivers_the_previous_round():
    delay = link_delay(HEADER_BYTES + 250_000, 10.0, 20.0)
    for rank, (log, last_finish) in enumerate(LoopbackHub(LINE).run(_overlapped, 0.3)):
        other = 1 - rank
        assert [r for r, _ in log] == [0, 1]  # round k uses what was sent in round k − 1
        assert [v for _, v in log] == [float(message(other, r, 62_500)[0]) for r in (0, 1)]
        assert last_finish < 0.5 * delay  # already there: the 0.3 s compute covered 0.22 s


ALGO = CADMMConfig(
    name="cadmm", primal_steps=5, rho=0.5, optimizer="sgd", lr=0.05, lr_final=0.05
)


def test_dsgd_with_overlap_mixes_the_weights_of_the_round_before():
    comm = CommConfig(overlap=True)
    tiny = 1e-30  # the steps do not move the weights: only the mixing does
    cfg = DSGDConfig(name="dsgd", primal_steps=1, optimizer="sgd", lr=tiny, lr_final=tiny)

    def agent(ex):
        schedule = CommSchedule(ex.graph, comm)
        algo = quadratic.make_agent(ex.rank, 2, ex, cfg, 3, schedule)
        with torch.no_grad():
            algo.flat.data.fill_(float(ex.rank))  # 0 and 1
        out = []
        for k in range(3):
            algo.round(k)
            out.append(float(algo.flat.data[0]))
        algo.finish_pending()
        return out

    a, b = LoopbackHub(Graph(2, ((0, 1),))).run(agent)
    # round 0 hears nothing; round 1 mixes round 0's values (0 and 1) half and half
    assert a[0] == pytest.approx(0.0, abs=1e-20) and b[0] == pytest.approx(1.0)
    assert a[1] == pytest.approx(0.5) and b[1] == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        (
            "compress",
            "gzip",
            "comm.compress='gzip' is not one of none, fp16, bf16, int8, int4, topk",
        ),
        ("topk_fraction", 0.0, "comm.topk_fraction=0.0 must be in (0, 1]"),
        ("int8_chunk", 0, "comm.int8_chunk=0 must be >= 1"),
        ("bandwidth_mbps", -1.0, "comm.bandwidth_mbps=-1.0 must be a finite number >= 0"),
        ("latency_ms", float("inf"), "comm.latency_ms=inf must be a finite number >= 0"),
    ],
)
def test_bad_wire_settings_are_refused_naming_the_field(field, value, message):
    with pytest.raises(ValueError) as err:
        CommConfig(**{field: value})
    assert str(err.value) == message


def test_overlap_is_refused_for_dsgt():
    from ddnerf.config import to_config

    with pytest.raises(ValueError, match="comm.overlap=true needs an algorithm"):
        to_config({"algorithm": {"name": "dsgt"}, "comm": {"overlap": True}})
    assert to_config({"algorithm": {"name": "dsgd"}, "comm": {"overlap": True}}).comm.overlap
