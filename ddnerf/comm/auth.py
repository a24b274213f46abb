"""Message authentication: one shared key, an HMAC-SHA256 on every message and store entry.

The key is the content of a file (``comm.secret_file``, or the ``DDNERF_SECRET_FILE``
environment variable) that every agent of a team holds. With it:

- every neighbour message carries ``tag = HMAC-SHA256(K, payload ‖ context)`` where the
  context is the fixed-length record ``(version, session, format, sender, receiver, round,
  element count, dtype code)``: a message altered on the way, sent by a process without the
  key, replayed from another round, link or attempt, is rejected (``Exchange.finish``);
- every entry an agent writes into the group's store (its join proof, check-ins, stop notices)
  is ``value ‖ HMAC-SHA256(K, label ‖ value)``, so forged entries are ignored or refused.

The session is ``SHA-256(nonce_0 ‖ … ‖ nonce_{N−1})`` over the fresh random nonces every rank
publishes when it joins (``ddnerf.comm.checkin.authenticate``), so messages of an earlier attempt
of the same run do not verify in a later one. Nothing here encrypts: anyone on the path can
still read the weights (see docs/security.md). The key is never logged, printed or written.

# Shapes: P payload elements
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import os
import stat
import struct
from pathlib import Path

import torch

from ddnerf.comm.message import DTYPES, FORMAT

log = logging.getLogger("ddnerf")

KEY_ENV = "DDNERF_SECRET_FILE"
"""Environment variable naming the key file when ``comm.secret_file`` is not set."""
MIN_KEY_BYTES = 16
"""Shortest key accepted (128 bits); ``openssl rand -hex 32 > key`` gives 64 bytes."""
TAG_BYTES = 32
"""Bytes of one HMAC-SHA256 tag, carried after each message header."""
_CONTEXT = struct.Struct("<8s16sqqqqqq")  # version, session, format, from, to, round, n, dtype
_VERSION = b"ddnmsg01"


class KeyFileError(ValueError):
    """The key file is missing, unreadable, empty or too short; the message names it."""


def key_file(secret_file: str | None) -> Path | None:
    """The key file to use: ``secret_file`` if set, else ``$DDNERF_SECRET_FILE``, else None."""
    chosen = secret_file or os.environ.get(KEY_ENV) or None
    return None if chosen is None else Path(chosen).expanduser()


def load_key(path: Path, what: str = "comm.secret_file") -> bytes:
    """The key held in ``path``: its bytes without trailing white space (a newline from ``echo``).

    Warns (one line, naming the file and its mode, never the key) when users other than the
    owner may read the file.

    Raises:
        KeyFileError: the file does not exist, cannot be read, or holds fewer than
            ``MIN_KEY_BYTES`` bytes.
    """
    try:
        data = path.read_bytes()
        mode = path.stat().st_mode
    except OSError as e:
        raise KeyFileError(f"{what}={path}: cannot read the key file ({e.strerror})") from None
    key = data.rstrip()
    if len(key) < MIN_KEY_BYTES:
        raise KeyFileError(
            f"{what}={path}: the key file holds {len(key)} bytes; at least {MIN_KEY_BYTES} are "
            "needed (e.g. `openssl rand -hex 32 > FILE`)"
        )
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        log.warning(
            "%s=%s can be read by other users (mode %s); `chmod 600 %s`",
            what, path, oct(mode & 0o777), path,
        )
    return key


def payload_bytes(t: torch.Tensor) -> memoryview:
    """The bytes of a CPU tensor as they go on the wire (no copy when it is contiguous)."""
    flat = t.detach().reshape(-1).contiguous()
    return memoryview(flat.view(torch.uint8).numpy())


class Signer:
    """Signs and verifies messages and store entries with the team's key.

    Attributes:
        session: 16 bytes binding every tag to this attempt of the run (zeros until the group
            agreed on one: ``ddnerf.comm.checkin.authenticate``).
    """

    def __init__(self, key: bytes, session: bytes = bytes(16)) -> None:
        if len(key) < MIN_KEY_BYTES:
            raise KeyFileError(f"a key of {len(key)} bytes is too short (>= {MIN_KEY_BYTES})")
        self._key = key
        self.session = session

    def __repr__(self) -> str:  # never show the key
        return "Signer(<key hidden>)"

    def _context(self, sender: int, receiver: int, round: int, t: torch.Tensor) -> bytes:
        code = DTYPES.index(t.dtype) if t.dtype in DTYPES else -1
        return _CONTEXT.pack(
            _VERSION, self.session, FORMAT, sender, receiver, round, t.numel(), code
        )

    def message_tags(
        self, payload: torch.Tensor, sender: int, receivers: list[int], round: int
    ) -> dict[int, bytes]:
        """``{receiver: HMAC-SHA256(K, payload ‖ context(receiver))}``; one pass over the payload
        for all receivers (the HMAC state after the payload is copied per receiver)."""
        mac = hmac.new(self._key, payload_bytes(payload.cpu()), hashlib.sha256)
        tags = {}
        for j in receivers:
            each = mac.copy()
            each.update(self._context(sender, j, round, payload))
            tags[j] = each.digest()
        return tags

    def message_ok(
        self, payload: torch.Tensor, sender: int, receiver: int, round: int, tag: bytes | None
    ) -> bool:
        """Whether ``tag`` is the tag of ``payload`` from ``sender`` to ``receiver`` in
        ``round`` (compared in constant time)."""
        if tag is None or len(tag) != TAG_BYTES:
            return False
        want = self.message_tags(payload, sender, [receiver], round)[receiver]
        return hmac.compare_digest(want, tag)

    def sign_entry(self, label: str, value: str) -> str:
        """``value`` and its tag, ``"<value> <hex HMAC(K, session ‖ label ‖ value)>"``, for the
        store entry ``label``; the session binds it to this attempt."""
        return f"{value} {self._entry_tag(label, value)}"

    def open_entry(self, label: str, stored: str) -> str | None:
        """The value of a signed store entry, or None when its tag does not verify."""
        value, _, tag = stored.rpartition(" ")
        if not hmac.compare_digest(self._entry_tag(label, value), tag):
            return None
        return value

    def _entry_tag(self, label: str, value: str) -> str:
        msg = self.session + b"\0" + label.encode() + b"\0" + value.encode()
        return hmac.new(self._key, msg, hashlib.sha256).hexdigest()


def signer_for(secret_file: str | None) -> Signer | None:
    """A signer with the configured key (``comm.secret_file`` or ``$DDNERF_SECRET_FILE``), or
    None when no key is configured.

    Raises:
        KeyFileError: the key file cannot be used (named).
    """
    path = key_file(secret_file)
    if path is None:
        return None
    return Signer(load_key(path, "comm.secret_file" if secret_file else KEY_ENV))


def session_of(nonces: list[str]) -> bytes:
    """``SHA-256(nonce_0 ‖ … ‖ nonce_{N−1})[:16]``: the session of a group whose ranks published
    these (hex) nonces, in rank order."""
    return hashlib.sha256(" ".join(nonces).encode()).digest()[:16]
