"""Check-ins through the group's store: a barrier that names the ranks that do not come, the
stop notice a rank leaves when it stops, and the key check every rank passes at set-up.

These go through the store rather than gloo, as a gloo wait that times out breaks the
connections it shares with the others. With the team's key (``comm.secret_file``,
``ddnerf.comm.auth``), every rank proves that it holds it through the store before the first
message (:func:`authenticate`), and check-ins and stop notices are signed: forged entries are
ignored, a rank without the key is refused.
"""

from __future__ import annotations

import logging
import os
import socket
import time

import torch.distributed as dist

from ddnerf.comm import auth
from ddnerf.comm.errors import PeerLost, PeerRefused
from ddnerf.comm.rendezvous import group_rank, group_size, poll_store

log = logging.getLogger("ddnerf")

_store: dist.Store | None = None  # the group's store: check-ins and stop notices
_checkins = 0  # check-ins so far; every rank makes the same calls, so the counts agree
_signer: auth.Signer | None = None  # the team's key, once every rank proved it holds it
_forged: set[str] = set()  # store entries already reported as forged (one warning each)


def keep(store: dist.Store) -> None:
    """Uses ``store`` (the new group's) for check-ins, stop notices and the key check."""
    global _store, _checkins, _signer
    _store = dist.PrefixStore("ddnerf/", store)
    _checkins = 0
    _signer = None
    _forged.clear()


def forget() -> None:
    """Forgets the group's store and key (the group is being destroyed)."""
    global _store, _signer
    _store = None
    _signer = None


def checkin(timeout_s: float, what: str) -> None:
    """Waits for every rank to check in, at most ``timeout_s``; names the ranks that do not.

    A barrier through the group's store rather than gloo (a gloo wait that times out breaks
    the connections it shares with the others): each rank sets its own key of this check-in
    and polls for the others'. A rank that stopped on purpose (``announce_stop``) makes
    everyone stop at once, with its reason. With the team's key (:func:`authenticate`) every
    entry is signed, and one whose tag does not verify counts as absent (warned about once).
    Without a group, or with one rank, it returns.

    Args:
        timeout_s: Seconds to wait for the other ranks.
        what: What the ranks meet for, for the message (e.g. "round 40's metrics").

    Raises:
        PeerTimeout: some rank did not check in (named).
        PeerLost: some rank announced that it stopped (named, with its reason).

    Note:
        Blocks all ranks. Every rank must make the same sequence of calls.
    """
    global _checkins
    if not dist.is_initialized() or group_size() == 1 or _store is None:
        return
    _checkins += 1
    keys = [f"checkin/{_checkins}/{r}" for r in range(group_size())]
    mine = keys[group_rank()]
    _store.set(mine, "1" if _signer is None else _signer.sign_entry(mine, "1"))
    _wait_for(keys, timeout_s, what)


def _wait_for(keys: list[str], timeout_s: float, what: str, stops: bool = True) -> None:
    """Polls until every rank's entry ``keys[r]`` is in the store (and verifies, with a key);
    with ``stops``, a rank's stop notice ends the wait."""

    def ready() -> bool:
        if _store.check(keys) and not _unverified(keys):
            return True
        if stops:
            _raise_if_stopped(what)
        return False

    def missing() -> list[int]:
        absent = [r for r, key in enumerate(keys) if not _store.check([key])]
        return sorted(set(absent) | set(_unverified(keys, absent)))

    deadline = time.monotonic() + timeout_s
    hint = " (comm.timeout_s): it stalled"
    poll_store(ready, deadline, timeout_s, missing, group_rank(), what, hint)


def _unverified(keys: list[str], skip: list[int] = ()) -> list[int]:
    """The ranks whose entry in ``keys`` is present but not signed with the team's key."""
    if _signer is None:
        return []
    bad = []
    for r, key in enumerate(keys):
        if r in skip or not _store.check([key]):
            continue
        if _signer.open_entry(key, _store.get(key).decode(errors="replace")) is None:
            _warn_forged(key, f"a check-in of agent {r}")
            bad.append(r)
    return bad


def _warn_forged(key: str, what: str) -> None:
    if key not in _forged:
        _forged.add(key)
        log.warning(
            "agent %d: ignored %s in the group's store: it is not signed with the team's key "
            "(comm.secret_file), so some process without the key wrote it", group_rank(), what,
        )


def _raise_if_stopped(what: str) -> None:
    """Raises PeerLost when some rank announced its stop (a verified notice, with a key)."""
    if _signer is None:
        if _store.check(["stopped"]):
            _raise_stopped(_store.get("stopped").decode(errors="replace"), what)
        return
    for r in range(group_size()):
        key = f"stopped/{r}"
        if r == group_rank() or not _store.check([key]):
            continue
        message = _signer.open_entry(key, _store.get(key).decode(errors="replace"))
        if message is None:
            _warn_forged(key, f"a stop notice in agent {r}'s name")
        else:
            _raise_stopped(message, what)


def _raise_stopped(message: str, what: str) -> None:
    who, _, why = message.partition(": ")
    peer = int(who.removeprefix("agent ")) if who.removeprefix("agent ").isdigit() else -1
    raise PeerLost(f"agent {group_rank()}: {who} stopped ({why}) before {what}", peer)


def announce_stop(message: str) -> None:
    """Tells every rank's ``checkin`` that this rank stops; ``message`` starts "agent <i>:".

    Without a key the first agent to stop is the cause (one shared entry); with the team's key
    each rank signs its own entry, so that no forged notice can hold the place of a real one.
    """
    if _store is not None:
        try:
            if _signer is None:
                _store.compare_set("stopped", "", message)  # the first agent to stop is the cause
            else:
                key = f"stopped/{group_rank()}"
                _store.set(key, _signer.sign_entry(key, message))
        except Exception:  # the store may be gone with the group: stopping anyway
            pass


def authenticate(signer: auth.Signer | None, timeout_s: float) -> None:
    """Every rank proves that it holds the team's key before the first message is exchanged.

    Each rank r publishes ``auth/r = nonce_r host_r HMAC(K, join/N/r ‖ nonce_r host_r)`` (a
    rank without a key publishes ``nonce_r host_r none``). A rank with the key waits for every
    entry and verifies it; then the session of the group is ``SHA-256(nonce_0 ‖ … ‖
    nonce_{N−1})``, and from here on check-ins and stop notices are signed. Nonces are fresh
    per attempt, so nothing signed in an earlier attempt verifies in this one. Without a group,
    or with one rank, the signer just gets a fresh session.

    Args:
        signer: This rank's signer, or None when it has no key (it only publishes that).
        timeout_s: Seconds to wait for the other ranks' entries.

    Raises:
        PeerRefused: a rank has no key or a different one (named with the host it gives).
        PeerTimeout: a rank published nothing within the timeout (named).

    Note:
        Blocks all ranks (those with a key). Call once per group, before the first exchange.
    """
    global _signer
    nonce = os.urandom(16).hex()
    if not dist.is_initialized() or group_size() == 1 or _store is None:
        if signer is not None:
            signer.session = auth.session_of([nonce])
        _signer = signer
        return
    rank, world = group_rank(), group_size()
    mine = f"{nonce} {socket.gethostname().replace(' ', '_')}"
    entry = f"{mine} none" if signer is None else signer.sign_entry(f"join/{world}/{rank}", mine)
    _store.set(f"auth/{rank}", entry)
    if signer is None:
        return
    keys = [f"auth/{r}" for r in range(world)]
    # no stop notice can be told from a forged one before the session exists: none ends this wait
    _wait_for(keys, timeout_s, "the key check at set-up", stops=False)
    nonces = []
    for r, key in enumerate(keys):
        stored = _store.get(key).decode(errors="replace")
        value = signer.open_entry(f"join/{world}/{r}", stored)
        if value is None:
            host = stored.split(" ")[1] if stored.count(" ") >= 2 else "unknown"
            why = "has no key" if stored.endswith(" none") else "does not hold the key"
            raise PeerRefused(
                f"agent {rank}: agent {r} (host {host}) {why} of this team (comm.secret_file): "
                "refusing to run with it",
                r,
            )
        nonces.append(value.split(" ")[0])
    signer.session = auth.session_of(nonces)
    _signer = signer
