"""The lean wire over a real 2-process gloo group: bit-identical to loopback, bad wires counted."""

# Shapes: P flat buffer elements

from __future__ import annotations

import pytest
import torch
from gloo import run_group

from ddnerf.comm import GlooExchange, LoopbackHub
from ddnerf.comm.schedule import CommConfig
from ddnerf.comm.topology import Graph

P, ROUNDS = 4000, 8
LINE = Graph(2, ((0, 1),))
LEAN = CommConfig(compress="int4", entropy="zstd", trigger="relative", trigger_threshold=0.02)


def buffer(rank: int, rnd: int) -> torch.Tensor:
    """A sparse random walk from a common start: 5 % of the entries move each round, by an
    amount that makes some rounds fall under the trigger's threshold and others not."""
    start = torch.randn(P, generator=torch.Generator().manual_seed(0))
    g = torch.Generator().manual_seed(100 * rank + rnd)
    moved = torch.rand(P, generator=g) < 0.05
    return start + (0.03 * rnd) * torch.randn(P, generator=g) * moved


def lean_agent(ex, comm: CommConfig) -> dict:
    ex.configure(comm)
    if ex.rank == 1:  # round 5's message is garbage: counted, the round goes on without it
        ex.outgoing = lambda rnd, peer, wire: torch.full_like(wire, 7) if rnd == 5 else wire
    got = []
    for rnd in range(ROUNDS):
        out = ex.exchange(buffer(ex.rank, rnd), rnd)
        got.append({j: t.clone() for j, t in out.items()})
    return {"got": got, "ledger": ex.ledger.state_dict(), "codecs": ex.codec_state()}


def _over_gloo(rank: int, world_size: int) -> dict:
    return lean_agent(GlooExchange(LINE, rank, timeout_s=30), LEAN)


@pytest.mark.slow
def test_gloo_and_loopback_agree_bit_for_bit_under_the_lean_wire(tmp_path):
    real = run_group(_over_gloo, 2, tmp_path, timeout_s=120)
    loop = LoopbackHub(LINE).run(lean_agent, LEAN)
    for a, b in zip(real, loop):
        assert a["ledger"]["sent"] == b["ledger"]["sent"]
        assert a["ledger"]["received"] == b["ledger"]["received"]
        assert a["ledger"]["rejected"] == b["ledger"]["rejected"]
        for rnd in range(ROUNDS):
            assert a["got"][rnd].keys() == b["got"][rnd].keys()
            assert all(torch.equal(a["got"][rnd][j], b["got"][rnd][j]) for j in a["got"][rnd])
        for side in ("send", "recv"):
            for j, state in a["codecs"][side].items():
                other = b["codecs"][side][j]
                assert all(torch.equal(state[k], other[k]) for k in state)
    rejected = real[0]["ledger"]["rejected"]
    assert [(r, peer) for r, peer, _ in rejected] == [(5, 1)]
    assert rejected[0][2].startswith("it cannot be decoded")
    skipped = int(real[0]["codecs"]["send"][1]["skipped"])
    assert 1 <= skipped < ROUNDS  # round 0 is skipped, the larger changes are sent
