"""Compressed messages and the emulated link over a real gloo group of processes."""

from __future__ import annotations

import pytest
import torch
from gloo import run_group
from test_wire import LINE, LOSSY, ROUNDS, P, _timed, compressed_agent, message

from ddnerf.comm import HEADER_BYTES, GlooExchange, LoopbackHub
from ddnerf.comm.codecs import CodecSpec, wire_bytes
from ddnerf.comm.exchange import link_delay
from ddnerf.comm.schedule import CommConfig


def _gloo_compressed(rank: int, world_size: int) -> dict:
    return {c: compressed_agent(GlooExchange(LINE, rank, timeout_s=30), c) for c in LOSSY}


@pytest.fixture(scope="module")
def over_gloo(tmp_path_factory) -> dict:
    """Every lossy codec over one real 2-process group: {codec: [agent 0, agent 1]}."""
    ranks = run_group(_gloo_compressed, 2, tmp_path_factory.mktemp("gloo"), timeout_s=120)
    return {c: [ranks[0][c], ranks[1][c]] for c in LOSSY}


@pytest.mark.parametrize("compress", LOSSY)
def test_a_compressed_message_decodes_to_what_the_sender_expects(compress, over_gloo):
    loop = LoopbackHub(LINE).run(compressed_agent, compress)
    real = over_gloo[compress]
    per_message = HEADER_BYTES + wire_bytes(CodecSpec(compress, topk_fraction=0.1), P)
    assert per_message < 4 * P  # fewer bytes than float32, header included
    for res in (loop, real):
        for me, other in ((0, 1), (1, 0)):
            for rnd in range(ROUNDS):
                # what `other` decoded of `me` is what `me` was told it would decode
                assert torch.equal(res[other]["got"][rnd][me], res[me]["seen"][rnd][other])
                err = (res[other]["got"][rnd][me] - message(me, rnd)).abs().max()
                moved = (message(me, rnd) - message(me, 0)).abs().max()  # topk's worst lag
                bound = {"topk": 2 * moved, "int4": 2 * moved / 7}.get(
                    compress, 0.01 * message(me, rnd).abs().max()
                )
                assert err <= bound  # lossy, but close
            assert res[me]["sent"] == res[me]["received"] == ROUNDS * per_message
    for a, b in zip(loop, real):  # the same bits over threads and over gloo
        assert all(
            torch.equal(a["got"][r][j], b["got"][r][j]) for r in range(ROUNDS) for j in a["got"][r]
        )


def _timed_gloo(rank: int, world_size: int) -> list[float]:
    comm = CommConfig(bandwidth_mbps=10.0, latency_ms=20.0)
    return _timed(GlooExchange(LINE, rank, timeout_s=30), comm, 125_000)


def test_emulated_delay_over_gloo(tmp_path):
    expected = link_delay(HEADER_BYTES + 500_000, 10.0, 20.0)
    for times in run_group(_timed_gloo, 2, tmp_path, timeout_s=90):
        assert all(expected <= t <= 1.1 * expected for t in times[1:]), (times, expected)
