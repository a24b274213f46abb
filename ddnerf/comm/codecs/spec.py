"""The codec spec: every setting that shapes the wire, the codec built from it and its size.

:class:`CodecSpec` holds the codec's settings (the ``comm`` group's ``compress``,
``topk_fraction``, ``int8_chunk``, ``int_levels``, ``entropy``, ``zstd_level``, ``trigger`` and
``trigger_threshold``; ``CommConfig`` inherits them). It is passed whole to :func:`build_codec`,
to :func:`wire_bytes` and to a checkpoint's identity (:meth:`CodecSpec.identity`), so a new codec
setting is one field here, read by :func:`codec_options` and the codec that uses it.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch
import zstandard

from ddnerf.comm.codecs.base import Codec, check_options
from ddnerf.comm.codecs.cast import Bf16Codec, Fp16Codec, NoneCodec
from ddnerf.comm.codecs.entropy import ENTROPY_CODERS, ZstdCodec
from ddnerf.comm.codecs.quantise import Int4Codec, Int8Codec, check_level_range
from ddnerf.comm.codecs.sparse import TopkCodec
from ddnerf.comm.codecs.trigger import TRIGGERS, TriggeredCodec, check_threshold

CODECS: dict[str, type[Codec]] = {
    "none": NoneCodec,
    "fp16": Fp16Codec,
    "bf16": Bf16Codec,
    "int8": Int8Codec,
    "int4": Int4Codec,
    "topk": TopkCodec,
}
"""Codecs by their ``comm.compress`` name."""


@dataclass
class CodecSpec:
    """What every message goes through on its way out: a codec, then optional stages.

    Not frozen: ``CommConfig`` inherits these fields so that Hydra can override them, and a
    frozen dataclass cannot be the base of one that is not. :attr:`codec` gives them alone.

    Attributes:
        compress: the codec of every message (``ddnerf.comm.codecs``): ``none`` (float32 as
            is), ``fp16``/``bf16`` (half the bytes), ``int8`` (the change since the last value
            sent, a float32 scale per ``int8_chunk`` values: about 4x fewer bytes), ``int4``
            (the same with 4-bit values, two per byte: about 8x fewer bytes), ``topk``
            (the ``topk_fraction`` largest changes since the last value sent, as int32 index
            and float32 value: 5x fewer bytes at 0.1). int8 and topk carry what they leave out
            into later rounds (error feedback), so nothing is lost over time (int4 too).
        topk_fraction: share of the values ``topk`` sends each round, in (0, 1].
        int8_chunk: values per float32 scale of ``int8`` and ``int4``.
        int_levels: narrows ``int8``'s and ``int4``'s values to ``[−int_levels, int_levels]``
            (null: their full range, 127 and 7). Coarser steps leave values that are mostly
            near 0, which ``entropy=zstd`` shrinks; error feedback sends the rest later.
        entropy: lossless coding of what ``compress`` produced: ``none``, or ``zstd`` (each
            message's bytes as one zstd frame, or as they are when that is not shorter; one
            flag byte more). Pays where the values are skewed: int4/int8 changes that are
            mostly near zero.
        zstd_level: zstd's compression level, 1 (fastest) to 22 (smallest).
        trigger: event-triggered sending: ``none`` (every communication round), ``relative``
            (a link sends only when ``||x − x̂||₂ / ||x̂||₂ > trigger_threshold``, x̂ the value
            both ends last agreed on), ``max`` (only when ``max |x − x̂| >
            trigger_threshold``). A round that does not send costs the header and one byte,
            and both ends use x̂; the change left out is sent once it grows past the threshold.
        trigger_threshold: the change a link must exceed to send, >= 0 (0: send every round
            in which anything changed).
    """

    compress: str = "none"
    topk_fraction: float = 0.1
    int8_chunk: int = 1024
    int_levels: int | None = None
    entropy: str = "none"
    zstd_level: int = 3
    trigger: str = "none"
    trigger_threshold: float = 0.0

    def __post_init__(self) -> None:
        if self.compress not in CODECS:
            raise ValueError(f"comm.compress={self.compress!r} is not one of {', '.join(CODECS)}")
        if not 0.0 < self.topk_fraction <= 1.0:
            raise ValueError(f"comm.topk_fraction={self.topk_fraction} must be in (0, 1]")
        if self.int8_chunk < 1:
            raise ValueError(f"comm.int8_chunk={self.int8_chunk} must be >= 1")
        check_stages(self.entropy, self.zstd_level, self.trigger, self.trigger_threshold)
        check_levels(self.compress, self.int_levels)

    @property
    def codec(self) -> CodecSpec:
        """These settings alone, as a new CodecSpec (of a ``CommConfig``: without the link's)."""
        return CodecSpec(**{f.name: getattr(self, f.name) for f in fields(CodecSpec)})

    @property
    def encoded(self) -> bool:
        """Whether messages go through a codec at all (``compress``, ``entropy`` or
        ``trigger`` set), rather than as the buffer itself."""
        return (self.compress, self.entropy, self.trigger) != ("none", "none", "none")

    def identity(self) -> dict[str, str | float | int | None]:
        """``{"comm.<field>": value}`` for every field: what a checkpoint must match to be
        resumed (the codecs' state and every wire depend on each of them)."""
        return {f"comm.{f.name}": getattr(self, f.name) for f in fields(CodecSpec)}


def codec_options(spec: CodecSpec) -> dict[str, float | int]:
    """The keyword options of ``CODECS[spec.compress]`` (and of its ``wire_spec``):
    ``fraction`` (topk_fraction), ``chunk`` (int8_chunk), and ``levels`` (int_levels) when set."""
    narrowed = {} if spec.int_levels is None else {"levels": spec.int_levels}
    return {"fraction": spec.topk_fraction, "chunk": spec.int8_chunk, **narrowed}


def check_stages(entropy: str, level: int, trigger: str, threshold: float) -> None:
    """Raises ValueError naming the config key of a bad stage setting."""
    if entropy not in ENTROPY_CODERS:
        raise ValueError(f"comm.entropy={entropy!r} is not one of {', '.join(ENTROPY_CODERS)}")
    lo, hi = 1, zstandard.MAX_COMPRESSION_LEVEL
    if isinstance(level, bool) or not isinstance(level, int) or not lo <= level <= hi:
        raise ValueError(f"comm.zstd_level={level!r} must be an integer in [{lo}, {hi}]")
    if trigger not in TRIGGERS:
        raise ValueError(f"comm.trigger={trigger!r} is not one of {', '.join(TRIGGERS)}")
    check_threshold(threshold)


def check_levels(name: str, levels: int | None) -> None:
    """Raises ValueError naming ``comm.int_levels`` unless it is None, or an integer in
    ``[1, max_levels]`` of the int codec ``name``."""
    if levels is None:
        return
    top = getattr(_lookup(name), "max_levels", None)
    if top is None:
        ints = " or ".join(n for n, cls in CODECS.items() if hasattr(cls, "max_levels"))
        raise ValueError(
            f"comm.int_levels={levels!r} applies to comm.compress={ints} only, not {name}"
        )
    check_level_range(name, levels, top)


def _lookup(name: str) -> type[Codec]:
    if name not in CODECS:
        raise ValueError(f"comm.compress={name!r} is not one of {', '.join(CODECS)}")
    return CODECS[name]


def build_codec(spec: CodecSpec, numel: int, initial: torch.Tensor | None = None) -> Codec:
    """One end of one link direction: ``CODECS[spec.compress]``, then the entropy coder, then
    the trigger around both; see :class:`~ddnerf.comm.codecs.base.Codec`.

    Args:
        spec: The codec's settings.
        numel: P, the length of every buffer on this link.
        initial: [P] buffer both ends start from (None: float32 zeros).

    Raises:
        ValueError: ``numel`` or ``initial`` does not fit.
    """
    codec = CODECS[spec.compress](numel, initial, **codec_options(spec))
    if spec.entropy == "zstd":
        codec = ZstdCodec(codec, spec.zstd_level, None if initial is None else initial.device)
    change = TRIGGERS[spec.trigger]
    if change is not None:
        codec = TriggeredCodec(codec, change, spec.trigger_threshold, initial)
    return codec


def wire_bytes(spec: CodecSpec, numel: int) -> int:
    """Payload bytes of one message of ``numel`` float32 values, without the header; with an
    entropy coder or a trigger, the most a message can take (one flag byte per stage more).

    ``none``: 4P; ``fp16``/``bf16``: 2P; ``int8``: 4⌈P / chunk⌉ + P; ``int4``:
    4⌈P / chunk⌉ + ⌈P / 2⌉; ``topk``: 8⌈f P⌉.
    """
    options = codec_options(spec)
    options.pop("levels", None)  # no wire's size depends on it
    check_options(numel, **options)
    dtype, count = CODECS[spec.compress].wire_spec(numel, torch.float32, **options)
    stages = (spec.entropy != "none") + (spec.trigger != "none")
    return count * torch.empty((), dtype=dtype).element_size() + stages
