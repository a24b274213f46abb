"""The codec spec is passed whole: every one of its fields reaches the codec's bytes, the
``comm`` config and a checkpoint's identity, so a new codec setting is one field of CodecSpec."""

# Shapes: P flat buffer elements

from __future__ import annotations

from dataclasses import fields, replace

import pytest
import torch

from ddnerf import checkpoint
from ddnerf.comm.codecs import CodecSpec, build_codec
from ddnerf.comm.schedule import CommConfig

P = 2000

CHANGES: dict[str, tuple[CodecSpec, object]] = {
    "compress": (CodecSpec(), "fp16"),
    "topk_fraction": (CodecSpec("topk"), 0.3),
    "int8_chunk": (CodecSpec("int8"), 64),
    "int_levels": (CodecSpec("int4"), 2),
    "entropy": (CodecSpec("int4"), "zstd"),
    "zstd_level": (CodecSpec("int4", entropy="zstd"), 19),
    "trigger": (CodecSpec(), "relative"),
    "trigger_threshold": (CodecSpec(trigger="relative"), 0.05),
}
"""Per field: a spec where it matters, and another valid value for it."""


def wires(spec: CodecSpec) -> list[bytes]:
    """The bytes a sender built from ``spec`` puts on the wire for a fixed walk, each checked
    against its receiver."""
    g = torch.Generator().manual_seed(0)
    x = torch.randn(P, generator=g)
    tx, rx = build_codec(spec, P, x), build_codec(spec, P, x)
    out = []
    for step in range(4):
        x = x + 0.01 * step * torch.randn(P, generator=g) * (torch.rand(P, generator=g) < 0.2)
        wire, decoded = tx.encode(x)
        assert torch.equal(rx.decode(wire), decoded)
        out.append(wire.contiguous().view(torch.uint8).numpy().tobytes())
    return out


def test_every_field_has_a_changed_value_here():
    assert set(CHANGES) == {f.name for f in fields(CodecSpec)}, (
        "a new CodecSpec field needs an entry in CHANGES: a spec where it matters and a value"
    )


@pytest.mark.parametrize("name", list(CHANGES))
def test_every_field_reaches_the_codec_the_config_and_the_checkpoint_identity(tmp_path, name):
    base, value = CHANGES[name]
    changed = replace(base, **{name: value})
    assert wires(changed) != wires(base)  # build_codec uses it
    config = CommConfig(**{f.name: getattr(changed, f.name) for f in fields(CodecSpec)})
    assert config.codec == changed and type(config.codec) is CodecSpec  # the comm group has it
    differs = {k for k, v in changed.identity().items() if base.identity()[k] != v}
    assert differs == {f"comm.{name}"}
    with pytest.raises(checkpoint.CheckpointError, match=rf"comm\.{name} "):
        checkpoint.check_identity(tmp_path / "x.pt", base.identity(), changed.identity())


def test_the_spec_of_a_comm_config_holds_its_codec_settings_only():
    comm = CommConfig(every=2, compress="int4", int_levels=2, entropy="zstd")
    assert comm.codec == CodecSpec("int4", int_levels=2, entropy="zstd")
    assert set(comm.codec.identity()) == {f"comm.{f.name}" for f in fields(CodecSpec)}
    assert comm.encoded and not CommConfig(every=2).encoded
