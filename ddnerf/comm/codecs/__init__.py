"""Wire codecs: what one agent actually sends one neighbour each round (``comm.compress``).

Per link and direction the exchange holds two codec objects built from the same ``initial``
buffer: the sender's (only ``encode``) and the receiver's (only ``decode``). Stateful codecs
(``int8``, ``int4``, ``topk``) send the change since the last value sent, relative to a
reference ``r`` that both ends update with the very same float operations, so the two ends stay
bit-identical after every encode/decode pair. What a round leaves unsent stays in ``x − r``
and goes out in later rounds (error feedback).

- ``none``: the values themselves, lossless.
- ``fp16`` / ``bf16``: the values cast to float16 / bfloat16; stateless.
- ``int8``: ``d = x − r``; per chunk ``s = max|d| / 127``, ``q = round(d / s)``, ``r ← r + q s``.
- ``int4``: the same with ``s = max|d| / 7``, two 4-bit values per byte.
- ``topk``: ``d = x − r``; idx = the ``k = ⌈f P⌉`` entries of largest ``|d|``;
  ``r[idx] ← r[idx] + d[idx]``.

``comm.int_levels = L`` narrows int8's and int4's values to ``[−L, L]`` (``s = max|d| / L``):
coarser steps, values that are mostly near 0, which an entropy coder then shrinks; error
feedback carries the coarser rounding into later rounds.

Two stages can wrap any of them (:func:`build_codec`), outermost first:

- a trigger (``comm.trigger``): the link sends only when the change since the last value sent
  exceeds ``comm.trigger_threshold``; otherwise a one-byte "skip" message, and both ends keep
  the last value. The sender decides, the byte tells the receiver: no extra round trip.
- an entropy coder (``comm.entropy=zstd``): the inner codec's wire bytes compressed losslessly,
  or sent as they are when that would not be smaller.

Such wires have a variable length (``Codec.variable``), at most ``wire_numel`` bytes.

Every setting above is a field of :class:`CodecSpec` (``spec.py``), passed whole to
:func:`build_codec`, :func:`wire_bytes` and a checkpoint's identity. The modules: ``base``
(the :class:`Codec` interface, wire bytes, the stage base), ``cast`` (none, fp16, bf16),
``delta`` (the reference and error feedback), ``quantise`` (int8, int4), ``sparse`` (topk),
``entropy`` (zstd), ``trigger`` (event-triggered sending), ``spec`` (the settings, the registry
and the builder).
"""

from ddnerf.comm.codecs.base import Codec, CodecError
from ddnerf.comm.codecs.cast import Bf16Codec, Fp16Codec, NoneCodec
from ddnerf.comm.codecs.entropy import ENTROPY_CODERS, ZstdCodec
from ddnerf.comm.codecs.quantise import Int4Codec, Int8Codec
from ddnerf.comm.codecs.sparse import TopkCodec
from ddnerf.comm.codecs.spec import CODECS, CodecSpec, build_codec, wire_bytes
from ddnerf.comm.codecs.trigger import TRIGGERS, TriggeredCodec

__all__ = [
    "CODECS",
    "ENTROPY_CODERS",
    "TRIGGERS",
    "Bf16Codec",
    "Codec",
    "CodecError",
    "CodecSpec",
    "Fp16Codec",
    "Int4Codec",
    "Int8Codec",
    "NoneCodec",
    "TopkCodec",
    "TriggeredCodec",
    "ZstdCodec",
    "build_codec",
    "wire_bytes",
]
