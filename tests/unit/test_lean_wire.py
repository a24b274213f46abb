"""Fewer bytes on the wire: the zstd stage, event-triggered sending, their state and settings."""

# Shapes: P flat buffer elements

from __future__ import annotations

import math

import numpy as np
import pytest
import quadratic
import torch
import zstandard

from ddnerf.algorithms import CADMMConfig
from ddnerf.comm import HEADER_BYTES, LoopbackHub
from ddnerf.comm.codecs import (
    CodecError,
    CodecSpec,
    TriggeredCodec,
    ZstdCodec,
    build_codec,
    wire_bytes,
)
from ddnerf.comm.codecs.trigger import max_change, relative_change
from ddnerf.comm.schedule import CommConfig, CommSchedule
from ddnerf.comm.topology import Graph, TopologyConfig, build_graph
from ddnerf.eval.traffic import break_even, break_even_table, format_break_even, paper_scale

P, CHUNK = 4000, 256
LINE = Graph(2, ((0, 1),))


def sparse_walk(seed: int, steps: int, share: float = 0.05) -> tuple[torch.Tensor, list]:
    """``initial`` and ``steps`` buffers where only ``share`` of the entries move each step, as
    in a hash table whose rows most rays miss."""
    g = torch.Generator().manual_seed(seed)
    x = 0.01 * torch.randn(P, generator=g)
    initial, xs = x.clone(), []
    for _ in range(steps):
        moved = torch.rand(P, generator=g) < share
        x = x + 0.001 * torch.randn(P, generator=g) * moved
        xs.append(x.clone())
    return initial, xs


def spec(name: str, **fields) -> CodecSpec:
    """``comm.compress=name`` with this file's int8 chunk."""
    return CodecSpec(compress=name, int8_chunk=CHUNK, **fields)


def pair(name: str, initial: torch.Tensor, **fields) -> tuple:
    """A sender and a receiver codec of one link direction, both starting from ``initial``."""
    return tuple(build_codec(spec(name, **fields), P, initial) for _ in range(2))


@pytest.mark.parametrize("name", ["none", "fp16", "int8", "int4", "topk"])
def test_zstd_decodes_exactly_what_the_inner_codec_would(name):
    initial, xs = sparse_walk(0, 5)
    plain_tx, _ = pair(name, initial)
    tx, rx = pair(name, initial, entropy="zstd")
    assert isinstance(tx, ZstdCodec) and tx.variable
    for x in xs:
        plain_wire, plain = plain_tx.encode(x)
        wire, decoded = tx.encode(x)
        assert torch.equal(decoded, plain)  # lossless: the same values as without the stage
        assert torch.equal(rx.decode(wire), decoded)
        assert 1 <= wire.numel() <= 1 + plain_wire.numel() * plain_wire.element_size()
        assert wire.numel() == tx.wire_numel or wire[0] == 1  # raw only when zstd did not pay


def test_zstd_shrinks_sparse_int4_changes_and_keeps_random_bytes_raw():
    initial, (x,) = sparse_walk(1, 1)
    tx, _ = pair("int4", initial, entropy="zstd")
    wire, _ = tx.encode(x)
    plain = wire_bytes(spec("int4"), P)
    assert wire[0] == 1 and wire.numel() < plain / 3  # most 4-bit values are 0
    noise = torch.randn(P, generator=torch.Generator().manual_seed(2))
    tx, rx = pair("none", torch.zeros(P), entropy="zstd")
    wire, decoded = tx.encode(noise)
    assert wire[0] == 1 or wire.numel() == 1 + 4 * P
    assert torch.equal(rx.decode(wire), noise)


def test_narrower_int4_levels_leave_values_that_zstd_shrinks_further():
    # a dense change, as when the C-ADMM penalty moves every parameter a little
    g = torch.Generator().manual_seed(5)
    initial = torch.randn(P, generator=g)
    x = initial + 1e-3 * torch.randn(P, generator=g)
    size = {}
    for levels in (None, 2):
        tx, rx = pair("int4", initial, entropy="zstd", int_levels=levels)
        wire, decoded = tx.encode(x)
        assert torch.equal(rx.decode(wire), decoded)
        size[levels] = wire.numel()
    assert size[None] > 0.85 * wire_bytes(spec("int4"), P)  # 4-bit Gaussian: little
    assert size[2] < 0.7 * size[None]  # five values, mostly 0: about 2 bits a value


def test_int4_at_its_full_range_sends_the_same_bytes_as_plain_int4():
    # comm=lean comm.int_levels=7, the mapping setting, is int4 + zstd bit for bit
    initial, xs = sparse_walk(6, 3)
    plain = pair("int4", initial, entropy="zstd")
    full = pair("int4", initial, entropy="zstd", int_levels=7)
    for x in xs:
        (a, _), (b, _) = plain[0].encode(x), full[0].encode(x)
        assert torch.equal(a, b)


def forged_frame(declared: int) -> bytes:
    """A zstd frame that declares ``declared`` bytes of content."""
    return zstandard.ZstdCompressor().compress(bytes(declared))


@pytest.mark.parametrize(
    ("wire", "why"),
    [
        (torch.tensor([7, 1, 2], dtype=torch.uint8), "unknown flag 7"),
        (torch.tensor([1, 1, 2, 3, 4, 5], dtype=torch.uint8), "not a zstd frame"),
        (torch.tensor([0, 1, 2], dtype=torch.uint8), "bytes do not make a wire"),
        (torch.frombuffer(bytearray(b"\x01" + forged_frame(10**6)), dtype=torch.uint8), None),
        (torch.frombuffer(bytearray(b"\x01" + forged_frame(100)), dtype=torch.uint8), None),
        (torch.zeros(0, dtype=torch.uint8), "expected at most"),
    ],
    ids=["flag", "garbage", "short-raw", "too-large", "wrong-size", "empty"],
)
def test_zstd_rejects_bad_wires_and_keeps_its_state(wire, why):
    initial, (x,) = sparse_walk(3, 1)
    tx, rx = pair("int4", initial, entropy="zstd")
    before = rx.state_dict()
    with pytest.raises(CodecError) as err:
        rx.decode(wire)
    assert why is None or why in str(err.value)
    assert all(torch.equal(before[k], v) for k, v in rx.state_dict().items())
    good, decoded = tx.encode(x)
    assert torch.equal(rx.decode(good), decoded)  # still in lock step


def test_trigger_skips_small_changes_and_sends_them_once_they_add_up():
    x0 = torch.ones(P)
    tx, rx = pair("none", x0, trigger="relative", trigger_threshold=0.01)
    assert isinstance(tx, TriggeredCodec)
    wire, decoded = tx.encode(x0)  # round 0: both ends start from it, nothing to send
    assert wire.tolist() == [0] and torch.equal(decoded, x0) and torch.equal(rx.decode(wire), x0)
    sizes = []
    for step in range(1, 6):  # 0.4 % a step: sent when the change since the last send > 1 %
        x = x0 * (1 + 0.004 * step)
        wire, decoded = tx.encode(x)
        assert torch.equal(rx.decode(wire), decoded)
        sizes.append(wire.numel())
    assert sizes == [1, 1, 1 + 4 * P, 1, 1]  # 0.4, 0.8, 1.2 % | 0.4, 0.8 % since step 3
    assert torch.equal(decoded, x0 * (1 + 0.004 * 3))  # both ends hold step 3's value
    assert tx.skipped == rx.skipped == 5


def test_trigger_rules():
    last = torch.tensor([3.0, 4.0])
    assert relative_change(torch.tensor([3.0, 4.5]), last) == pytest.approx(0.1)
    assert relative_change(torch.zeros(2), torch.zeros(2)) == 0.0
    assert relative_change(torch.ones(2), torch.zeros(2)) == math.inf
    assert max_change(torch.tensor([2.0, 4.5]), last) == pytest.approx(1.0)


@pytest.mark.parametrize("wire", [[0, 0], [2], [1]], ids=["skip+bytes", "flag", "send-empty"])
def test_trigger_rejects_bad_wires(wire):
    _, rx = pair("int4", torch.zeros(P), trigger="max", trigger_threshold=0.1)
    with pytest.raises(CodecError):
        rx.decode(torch.tensor(wire, dtype=torch.uint8))


LEAN = {"entropy": "zstd", "trigger": "relative", "trigger_threshold": 0.02}


def test_codec_state_round_trip_continues_bit_identically():
    initial, xs = sparse_walk(4, 12, share=0.3)
    straight = pair("int4", initial, **LEAN)
    first = pair("int4", initial, **LEAN)
    for x in xs[:6]:
        for tx, rx in (straight, first):
            rx.decode(tx.encode(x)[0])
    resumed = pair("int4", torch.zeros(P), **LEAN)  # a restart builds them from zeros
    for old, new in zip(first, resumed):
        new.load_state_dict(old.state_dict())
    for x in xs[6:]:
        a, da = straight[0].encode(x)
        b, db = resumed[0].encode(x)
        assert torch.equal(a, b) and torch.equal(da, db)
        assert torch.equal(straight[1].decode(a), resumed[1].decode(b))
    with pytest.raises(ValueError, match="'last' state"):
        resumed[0].load_state_dict(build_codec(spec("int4"), P).state_dict())


def lean_agent(ex, comm: CommConfig, rounds: int) -> dict:
    """``rounds`` exchanges of a sparse random walk (the same start on both agents)."""
    ex.configure(comm)
    initial, xs = sparse_walk(5, rounds, share=0.2)
    g = torch.Generator().manual_seed(10 + ex.rank)
    got, seen, wires = [], [], []
    orig = ex._start

    def spy(out, rnd, tags=None):  # what this agent actually put on the wire
        wires.append(sum(t.numel() * t.element_size() for t in out.values()))
        return orig(out, rnd, tags)

    ex._start = spy
    for rnd in range(rounds):
        buf = initial if rnd == 0 else xs[rnd] + 1e-4 * torch.randn(P, generator=g)
        out = ex.exchange(buf, rnd)
        got.append({j: t.clone() for j, t in out.items()})
        seen.append({j: t.clone() for j, t in out.own.items()})
    return {"got": got, "seen": seen, "wires": wires, "ledger": ex.ledger.state_dict()}


def test_both_ends_agree_under_triggering_and_the_ledger_counts_the_wire():
    comm = CommConfig(compress="int4", int8_chunk=CHUNK, entropy="zstd", trigger="relative",
                      trigger_threshold=0.02)
    runs = LoopbackHub(LINE).run(lean_agent, comm, 10)
    for rank, other in ((0, 1), (1, 0)):
        me, them = runs[rank], runs[other]
        for rnd in range(10):  # what the other end decoded is what this end was told
            assert torch.equal(them["got"][rnd][rank], me["seen"][rnd][other])
        # exactly the header plus what was put on the wire, per message
        assert me["ledger"]["sent"] == sum(HEADER_BYTES + w for w in me["wires"])
        assert them["ledger"]["received"] == me["ledger"]["sent"]
    skips = sum(w == 1 for w in runs[0]["wires"])
    assert 1 <= skips < 10  # round 0 at least; some rounds send
    assert runs[0]["ledger"]["sent"] < 10 * (HEADER_BYTES + 4 * P) / 8


def _cadmm(ex, comm: CommConfig, rounds: int):
    ex.configure(comm)
    cfg = CADMMConfig(name="cadmm", primal_steps=5, rho=0.5, optimizer="sgd", lr=0.05,
                      lr_final=0.05)
    algo = quadratic.make_agent(ex.rank, ex.graph.n, ex, cfg, rounds, CommSchedule(ex.graph, comm))
    traj = quadratic.trajectory(algo, rounds)
    skipped = sum(c.skipped for c in ex._encoders.values())
    return traj, {j: p.clone() for j, p in algo.link_duals.items()}, skipped


@pytest.mark.parametrize("compress", ["none", "int8"])
def test_cadmm_duals_stay_antisymmetric_and_reach_the_optimum_under_triggering(compress):
    n, rounds = 3, 180
    comm = CommConfig(compress=compress, int8_chunk=2, entropy="zstd", trigger="relative",
                      trigger_threshold=1e-3)
    ring = build_graph(TopologyConfig(name="ring"), n)
    runs = LoopbackHub(ring).run(_cadmm, comm, rounds)
    for i, (_, duals, _) in enumerate(runs):
        for j, p_ij in duals.items():
            assert torch.equal(p_ij, -runs[j][1][i])  # p_ij = −p_ji, bit for bit
    assert sum(s for *_, s in runs) > rounds // 4  # the trigger did skip
    _, _, optimum = quadratic.problem(n)
    for traj, *_ in runs:
        assert np.abs(traj[-1] - optimum).max() < 2e-2, np.abs(traj[-1] - optimum).max()


def _restarted(ex, comm: CommConfig, rounds: int, cut: int) -> dict:
    """``rounds`` exchanges; at ``cut`` the codecs are rebuilt from their saved state."""
    ex.configure(comm)
    initial, xs = sparse_walk(5, rounds, share=0.2)
    out = []
    for rnd in range(rounds):
        if rnd == cut:
            state = ex.codec_state()
            ex._encoders, ex._decoders = {}, {}  # what a new process has
            ex.load_codec_state(state)
        got = ex.exchange(initial if rnd == 0 else xs[rnd], rnd)
        out.append({j: t.clone() for j, t in got.items()})
    return {"got": out, "sent": ex.ledger.sent}


def test_a_restart_from_the_codec_state_is_bit_identical():
    comm = CommConfig(compress="int4", int8_chunk=CHUNK, entropy="zstd", trigger="relative",
                      trigger_threshold=0.02)
    straight = LoopbackHub(LINE).run(_restarted, comm, 8, -1)
    resumed = LoopbackHub(LINE).run(_restarted, comm, 8, 4)
    for a, b in zip(straight, resumed):
        assert a["sent"] == b["sent"]
        assert all(
            torch.equal(a["got"][r][j], b["got"][r][j]) for r in range(8) for j in a["got"][r]
        )


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("trigger_threshold", -0.1, "comm.trigger_threshold=-0.1 must be a finite number >= 0"),
        ("trigger_threshold", math.inf, "comm.trigger_threshold=inf must be a finite number >= 0"),
        ("trigger", "often", "comm.trigger='often' is not one of none, relative, max"),
        ("entropy", "lz4", "comm.entropy='lz4' is not one of none, zstd"),
        ("zstd_level", 0, "comm.zstd_level=0 must be an integer in [1, 22]"),
        ("int_levels", 2, "comm.int_levels=2 applies to comm.compress=int8 or int4 only, not none"),
        (
            "compress",
            "int2",
            "comm.compress='int2' is not one of none, fp16, bf16, int8, int4, topk",
        ),
    ],
)
def test_bad_settings_are_refused_in_one_line_naming_the_field(field, value, message):
    with pytest.raises(ValueError) as err:
        CommConfig(**{field: value})
    assert str(err.value) == message


@pytest.mark.parametrize(
    ("compress", "levels", "message"),
    [
        ("int4", 8, "comm.int_levels=8 must be an integer in [1, 7] for comm.compress=int4"),
        ("int8", 0, "comm.int_levels=0 must be an integer in [1, 127] for comm.compress=int8"),
        ("int4", 2.5, "comm.int_levels=2.5 must be an integer in [1, 7] for comm.compress=int4"),
        ("topk", 2, "comm.int_levels=2 applies to comm.compress=int8 or int4 only, not topk"),
    ],
)
def test_int_levels_outside_the_codecs_range_are_refused(compress, levels, message):
    with pytest.raises(ValueError) as err:
        CommConfig(compress=compress, int_levels=levels)
    assert str(err.value) == message


def test_break_even_point():
    # 1 MB of traffic against 100×50 images of 2 bytes per pixel: 10 kB a frame
    point = break_even(1e6, 10, 50, 100, 2.0)
    assert point["frames"] == 100
    assert (point["width"], point["height"]) == (317, 159)  # √10 = 3.16 times each side
    raw = {"raw_views": 10, "raw_height": 50, "raw_width": 100, "raw_files_bytes": 100_000,
           "raw_float32_bytes": 600_000}
    table = break_even_table([600_000, 400_000], raw)
    assert table["files"]["team_over_raw"] == pytest.approx(10.0)
    assert table["float32"]["frames"] == math.ceil(1e6 / (12 * 5000))
    paper = paper_scale(100, ratio=16.0)
    files = 100 * 800 * 800 * 1.2
    assert paper["break_even_rounds"] == pytest.approx(files * 16 / (3 * 2 * 6.6e6))
    text = "\n".join(format_break_even({**raw, "break_even": table, "paper_scale": paper,
                                        "float32_ratio": 16.0}))
    assert "paper scale (a calculation, not a run)" in text and "10.00× them (more)" in text


def test_a_run_without_traffic_says_so_instead_of_a_break_even_point():
    raw = {"raw_views": 10, "raw_height": 50, "raw_width": 100, "raw_files_bytes": 100_000,
           "raw_float32_bytes": 600_000}
    lines = format_break_even({**raw, "break_even": break_even_table([0, 0], raw)})
    assert lines == ["break-even: no weights crossed between agents in this run"]
