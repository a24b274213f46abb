"""Wire codecs: error bounds, sender/receiver lock step, error feedback, sizes, bad wires."""

# Shapes: P flat buffer elements, k top-k entries, C int8 chunks

import math

import pytest
import torch

from ddnerf.comm.codecs import CODECS, CodecError, CodecSpec, Int4Codec, build_codec, wire_bytes
from ddnerf.comm.codecs.sparse import topk_count

P = 1000
CHUNK = 64  # 1000 = 15 * 64 + 40: the last chunk is partial
FRACTION = 0.1
STATEFUL = ("int8", "int4", "topk")


def spec(name, fraction=FRACTION, chunk=CHUNK, **fields):
    """``comm.compress=name`` with this file's top-k share and int8 chunk."""
    return CodecSpec(compress=name, topk_fraction=fraction, int8_chunk=chunk, **fields)


def pair(name, initial, **options):
    """A sender and a receiver codec for one link direction, both starting from ``initial``."""
    both = spec(name, **options)
    return build_codec(both, P, initial), build_codec(both, P, initial)


def walk(seed, steps, dtype=torch.float32):
    """``initial`` and ``steps`` random-walk buffers x_1..x_T, as a training run would send."""
    g = torch.Generator().manual_seed(seed)
    initial = torch.randn(P, generator=g, dtype=dtype)
    xs, x = [], initial
    for _ in range(steps):
        x = x + 0.1 * torch.randn(P, generator=g, dtype=dtype)
        xs.append(x)
    return initial, xs


def split_topk(wire, k):
    """(int64 indices, float32 values) read back from a topk wire."""
    raw = wire.clone()
    return raw[: 4 * k].view(torch.int32).long(), raw[4 * k :].view(torch.float32)


def split_int8(wire, chunk=CHUNK):
    """(float32 scales, int8 values) read back from an int8 wire."""
    n = math.ceil(P / chunk)
    raw = wire.clone()
    return raw[: 4 * n].view(torch.float32), raw[4 * n :].view(torch.int8)


def states_equal(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[key], b[key]) for key in a)


def test_none_is_exact():
    initial, (x,) = walk(0, 1)
    tx, rx = pair("none", initial)
    wire, decoded = tx.encode(x)
    assert torch.equal(decoded, x) and torch.equal(rx.decode(wire), x)
    assert tx.lossless and not CODECS["int8"].lossless


@pytest.mark.parametrize(("name", "rel", "sub"), [("fp16", 2**-11, 2**-25), ("bf16", 2**-8, 0.0)])
def test_cast_codecs_within_relative_bound(name, rel, sub):
    g = torch.Generator().manual_seed(1)
    # magnitudes from 1e-9 (float16 subnormals) to 1e4, both signs
    x = torch.randn(P, generator=g) * 10.0 ** torch.randint(-9, 5, (P,), generator=g)
    tx, rx = pair(name, None)
    wire, decoded = tx.encode(x)
    assert decoded.dtype == torch.float32
    assert bool(((decoded - x).abs() <= rel * x.abs() + sub).all())
    assert torch.equal(rx.decode(wire), decoded)


@pytest.mark.parametrize(
    ("name", "levels", "options"),
    [
        ("int8", 127, {}),
        ("int4", 7, {}),
        ("int4", 2, {"int_levels": 2}),
        ("int8", 1, {"int_levels": 1}),
    ],
)
def test_int_codecs_error_within_half_a_step_per_chunk(name, levels, options):
    initial, (x,) = walk(2, 1)
    tx, rx = pair(name, initial, **options)
    wire, decoded = tx.encode(x)
    d = x - initial
    s = torch.cat([c.abs().max().reshape(1) / levels for c in d.split(CHUNK)])
    s_each = s.repeat_interleave(CHUNK)[:P]
    # float32 rounding of r + q s adds at most an ulp of x on top of the s/2 of quantisation
    slack = 2 * torch.finfo(torch.float32).eps * x.abs()
    assert bool(((x - decoded).abs() <= s_each / 2 * (1 + 1e-6) + slack).all())
    assert torch.equal(rx.decode(wire), decoded)
    # the bound is tight enough to matter: a coarser step (e.g. /63) would break it somewhere
    assert bool(((x - decoded).abs() > s_each / 4).any())


def test_narrowed_levels_bound_the_values_and_the_receiver_refuses_wider_ones():
    initial, (x1, x2) = walk(4, 2)
    tx, rx = pair("int4", initial, int_levels=2)
    wire, decoded = tx.encode(x1)
    q = Int4Codec.unpack(tx, wire[4 * math.ceil(P / CHUNK) :])
    assert set(q.unique().tolist()) == {-2, -1, 0, 1, 2}  # every value in range, the top used
    assert torch.equal(rx.decode(wire), decoded)
    wide, _ = pair("int4", decoded)[0].encode(x2)  # a sender with int4's full range, [-7, 7]
    before = rx.state_dict()
    with pytest.raises(CodecError, match=r"outside \[-2, 2\]"):
        rx.decode(wide)
    assert states_equal(before, rx.state_dict())


def test_topk_applies_exactly_the_k_largest_changes():
    initial, (x,) = walk(3, 1)
    tx, rx = pair("topk", initial)
    wire, decoded = tx.encode(x)
    k = topk_count(P, FRACTION)
    assert k == 100
    d = x - initial
    expect_idx = d.abs().argsort(descending=True)[:k].sort().values
    expected = initial.clone()
    expected[expect_idx] += d[expect_idx]
    assert torch.equal(decoded, expected)
    idx, vals = split_topk(wire, k)
    assert torch.equal(idx, expect_idx)  # ascending, so the wire is deterministic
    assert torch.equal(vals, d[expect_idx])
    assert torch.equal(rx.decode(wire), expected)


@pytest.mark.parametrize("name", list(CODECS))
def test_wire_shape_and_bytes_match_the_declared_ones(name):
    initial, (x,) = walk(4, 1)
    tx, _ = pair(name, initial)
    wire, decoded = tx.encode(x)
    assert wire.dim() == 1 and wire.is_contiguous()
    assert wire.dtype == tx.wire_dtype and wire.numel() == tx.wire_numel
    assert wire.nbytes == wire_bytes(spec(name), P)
    assert decoded.shape == (P,) and decoded.dtype == torch.float32


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("name", STATEFUL)
def test_sender_and_receiver_stay_bit_identical(name, dtype):
    initial, xs = walk(5, 20, dtype)
    tx, rx = pair(name, initial)
    for x in xs:
        wire, sent = tx.encode(x)
        got = rx.decode(wire)
        assert got.dtype == dtype and torch.equal(sent, got)
        assert states_equal(tx.state_dict(), rx.state_dict())


def test_decode_returns_a_new_tensor():
    initial, (x,) = walk(6, 1)
    for name in CODECS:
        tx, rx = pair(name, initial)
        wire, _ = tx.encode(x)
        got = rx.decode(wire)
        before = rx.state_dict()
        got += 1.0
        assert states_equal(before, rx.state_dict())
        if name == "none":
            assert not torch.equal(wire, got)


def test_topk_error_feedback_sums_to_the_reference():
    initial, xs = walk(7, 20)
    tx, rx = pair("topk", initial)
    k = topk_count(P, FRACTION)
    applied = torch.zeros(P, dtype=torch.float64)
    ref = initial
    for x in xs:
        wire, decoded = tx.encode(x)
        idx, vals = split_topk(wire, k)
        # what is sent is the change against the reference (x − r), not against the last x
        assert torch.equal(vals, (x - ref)[idx])
        applied[idx] += vals.double()
        ref = rx.decode(wire)
    x_t = xs[-1]
    residual = x_t - ref
    torch.testing.assert_close(applied, (x_t - initial - residual).double(), rtol=0, atol=1e-5)
    # error feedback keeps the residual bounded instead of letting it grow with T
    assert residual.abs().max() < (x_t - initial).abs().max()


@pytest.mark.parametrize("fraction", [0.1, 0.25, 0.3])
def test_topk_reaches_a_constant_exactly(fraction):
    g = torch.Generator().manual_seed(8)
    # values in [1, 2): x − r is exact (Sterbenz), so r + (x − r) == x bit for bit
    initial = 1 + torch.rand(P, generator=g)
    x = 1 + torch.rand(P, generator=g)
    tx, rx = pair("topk", initial, fraction=fraction)
    rounds = math.ceil(1 / fraction)
    for t in range(rounds):
        wire, decoded = tx.encode(x)
        assert torch.equal(rx.decode(wire), decoded)
        assert torch.equal(decoded, x) == (t == rounds - 1)


def test_int8_converges_on_a_constant():
    initial, (x,) = walk(9, 1)
    tx, rx = pair("int8", initial)
    errors = []
    for _ in range(6):
        wire, decoded = tx.encode(x)
        assert torch.equal(rx.decode(wire), decoded)
        errors.append((x - decoded).abs().max().item())
    assert errors[1] <= errors[0] / 127 and errors[2] <= errors[1] / 127
    assert errors[-1] <= 2 * torch.finfo(torch.float32).eps * x.abs().max().item()


def test_compression_ratios_for_100k_float32_values():
    n = 100_000
    size = {name: wire_bytes(CodecSpec(name), n) for name in CODECS}
    assert size["none"] == 4 * n
    assert size["fp16"] == size["bf16"] == 2 * n
    assert size["topk"] <= 0.8 * n  # 5x fewer bytes than float32
    assert size["int8"] == n + 4 * 98  # ⌈100000 / 1024⌉ = 98 scales: 1.004 bytes a value
    assert size["int4"] == n // 2 + 4 * 98  # two values a byte: 7.9x fewer than float32
    x = torch.randn(n, generator=torch.Generator().manual_seed(10))
    for name in CODECS:
        wire, _ = build_codec(CodecSpec(name), n).encode(x)
        assert wire.nbytes == size[name]


def nan_bytes(count):
    return torch.full((count,), float("nan")).view(torch.uint8)


def corrupt(name, wire):
    """Malformed versions of a valid ``wire``: ``{case: bad wire}``."""
    k = topk_count(P, FRACTION)
    bad = {"short": wire[:-1], "long": torch.cat([wire, wire[:1]])}
    bad["dtype"] = wire.view(torch.int8) if wire.dtype == torch.uint8 else wire.double()
    if name == "int8":
        w = wire.clone()
        w[4:8] = nan_bytes(1)
        bad["nan scale"] = w
        w = wire.clone()
        w[:4] = torch.tensor([-1.0]).view(torch.uint8)
        bad["negative scale"] = w
        w = wire.clone()
        w[-1] = 128  # the int8 value -128, outside the symmetric range [-127, 127]
        bad["q = -128"] = w
    if name == "int4":
        w = wire.clone()
        w[4:8] = nan_bytes(1)
        bad["nan scale"] = w
        w = wire.clone()
        w[-1] = 0  # a nibble of 0 is the value -8, outside the symmetric range [-7, 7]
        bad["q = -8"] = w
    if name == "topk":
        for case, value in [("index P", P), ("index -1", -1)]:
            w = wire.clone()
            w[4:8] = torch.tensor([value], dtype=torch.int32).view(torch.uint8)
            bad[case] = w
        w = wire.clone()
        w[4:8] = w[0:4]
        bad["repeated index"] = w
        w = wire.clone()
        w[4 * k + 8 : 4 * k + 12] = nan_bytes(1)
        bad["nan value"] = w
    return bad


@pytest.mark.parametrize("name", list(CODECS))
def test_decode_rejects_bad_wires_and_keeps_its_state(name):
    initial, (x1, x2) = walk(11, 2)
    tx, rx = pair(name, initial)
    rx.decode(tx.encode(x1)[0])  # one good round first, so the state is not the initial one
    wire, sent = tx.encode(x2)
    cases = corrupt(name, wire)
    assert len(cases) == {"none": 3, "fp16": 3, "bf16": 3, "int8": 6, "int4": 5, "topk": 7}[name]
    for case, bad in cases.items():
        before = rx.state_dict()
        with pytest.raises(CodecError) as info:
            rx.decode(bad)
        assert "\n" not in str(info.value), case
        assert states_equal(before, rx.state_dict()), case
    # the receiver is still in lock step with the sender
    assert torch.equal(rx.decode(wire), sent)


@pytest.mark.parametrize("name", STATEFUL)
def test_state_dict_round_trip_continues_bit_identically(name):
    initial, xs = walk(12, 10)
    tx, rx = pair(name, initial)
    for x in xs[:5]:
        rx.decode(tx.encode(x)[0])
    tx2, rx2 = pair(name, None)  # fresh codecs that start elsewhere, then load the state
    tx2.load_state_dict(tx.state_dict())
    rx2.load_state_dict(rx.state_dict())
    saved = tx.state_dict()
    saved["reference"] += 1.0  # a copy: the codec must not change with it
    assert not states_equal(saved, tx.state_dict())
    for x in xs[5:]:
        wire, sent = tx.encode(x)
        wire2, sent2 = tx2.encode(x)
        assert torch.equal(wire, wire2) and torch.equal(sent, sent2)
        assert torch.equal(rx.decode(wire), rx2.decode(wire2))


def test_stateless_codecs_have_empty_state():
    for name in ("none", "fp16", "bf16"):
        codec = build_codec(CodecSpec(name), P)
        assert codec.state_dict() == {}
        with pytest.raises(ValueError, match="stateless"):
            codec.load_state_dict({"reference": torch.zeros(P)})


def test_the_spec_refuses_unknown_names_and_bad_options_and_build_codec_bad_buffers():
    with pytest.raises(ValueError, match="'gzip' is not one of none, fp16, bf16, int8, int4, topk"):
        CodecSpec("gzip")
    for fraction in (0.0, -0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match=rf"comm\.topk_fraction={fraction!r}"):
            spec("topk", fraction=fraction)
    for chunk in (0, -3):
        with pytest.raises(ValueError, match=rf"comm\.int8_chunk={chunk}"):
            spec("int8", chunk=chunk)
    with pytest.raises(ValueError, match="length"):
        build_codec(CodecSpec("none"), 0)
    with pytest.raises(ValueError, match="length"):
        wire_bytes(CodecSpec("none"), 0)
    with pytest.raises(ValueError, match=r"\[1000\]"):
        build_codec(CodecSpec("int8"), P, torch.zeros(P + 1))


def test_topk_count_rounds_up_without_float_noise():
    assert topk_count(10, 0.7) == 7  # 0.7 * 10 is 7.000000000000001 in binary floating point
    assert topk_count(10, 0.11) == 2
    assert topk_count(5, 1e-6) == 1
    assert topk_count(5, 1.0) == 5
