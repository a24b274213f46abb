"""Process-group set-up and the bookkeeping collectives.

Every agent is one OS process in one gloo group. The group comes from torchrun (``env://``),
from the package's own local launcher (:func:`init_group`, a FileStore) or, without any
launcher, is a one-rank group, so world size 1 runs the same code path as world size N.

The collectives here (barrier, gathers, broadcast, mean) are for bookkeeping only: final
metrics, the consensus distance, agreeing on an output folder. The algorithms' own traffic goes
through :class:`ddnerf.comm.exchange.Exchange`, which counts its bytes; these do not.
When no group has been initialised, every collective behaves as on a one-rank group.

With the team's key (``comm.secret_file``, ``ddnerf.comm.auth``), every rank proves that it
holds it through the store before the first message (:func:`authenticate`), and check-ins and
stop notices are signed: forged entries are ignored, a rank without the key is refused.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import re
import shutil
import socket
import tempfile
import time
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist

from ddnerf.comm import auth
from ddnerf.comm.exchange import PeerError, PeerLost, PeerRefused, PeerTimeout

log = logging.getLogger("ddnerf")

_TORCHRUN_VARS = ("RANK", "WORLD_SIZE", "MASTER_ADDR", "MASTER_PORT")
_temp_store_dir: str | None = None
_store: dist.Store | None = None  # the group's store: check-ins and stop notices
_checkins = 0  # check-ins so far; every rank makes the same calls, so the counts agree
_signer: auth.Signer | None = None  # the team's key, once every rank proved it holds it
_forged: set[str] = set()  # store entries already reported as forged (one warning each)


@dataclass(frozen=True)
class DistInfo:
    """Where this process sits in the group.

    Attributes:
        rank: Global rank, 0..world_size-1; also the agent id and the graph node.
        world_size: Number of agents.
        local_rank: Rank among the processes on this machine.
        local_world_size: Number of agent processes on this machine (for the thread share).
        device: ``cpu``, or ``cuda:<local_rank>`` only when CUDA was requested and is available.
    """

    rank: int
    world_size: int
    local_rank: int
    local_world_size: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        """True on rank 0, the rank that writes shared outputs."""
        return self.rank == 0


def launched_by_torchrun() -> bool:
    """True when torchrun (or a launcher setting the same ``env://`` variables) started us."""
    return "TORCHELASTIC_RUN_ID" in os.environ or all(v in os.environ for v in _TORCHRUN_VARS)


def choose_device(setting: str, local_rank: int, cuda_devices: int) -> torch.device:
    """The device of an agent for ``train.device=setting`` on a machine with ``cuda_devices``
    GPUs: ``cuda:<local_rank mod cuda_devices>`` for ``cuda``, and for ``auto`` when there is a
    GPU; else the CPU. Agents sharing a machine thus spread over its GPUs, round robin.

    Raises:
        ValueError: ``cuda`` with no GPU (``config.check_device`` refuses it earlier).
    """
    if setting == "cpu" or (setting == "auto" and cuda_devices == 0):
        return torch.device("cpu")
    if cuda_devices == 0:
        raise ValueError(f"train.device={setting} but CUDA is not available here")
    return torch.device("cuda", local_rank % cuda_devices)


def use_device(info: DistInfo, setting: str) -> DistInfo:
    """``info`` with the device that ``train.device=setting`` gives this agent (made the current
    CUDA device when it is a GPU)."""
    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    device = choose_device(setting, info.local_rank, count)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    return dataclasses.replace(info, device=device)


def _device(local_rank: int, use_cuda: bool) -> torch.device:
    if use_cuda and torch.cuda.is_available():
        torch.cuda.set_device(local_rank % torch.cuda.device_count())
        return torch.device("cuda", local_rank % torch.cuda.device_count())
    return torch.device("cpu")


def _info(local_rank: int, local_world_size: int, use_cuda: bool) -> DistInfo:
    return DistInfo(
        rank=dist.get_rank(),
        world_size=dist.get_world_size(),
        local_rank=local_rank,
        local_world_size=local_world_size,
        device=_device(local_rank, use_cuda),
    )


def _check_not_initialised() -> None:
    if dist.is_initialized():
        raise RuntimeError("a process group is already initialised; call destroy() first")


def init_from_env(timeout_s: float = 600.0, use_cuda: bool = False) -> DistInfo:
    """Joins the torchrun group (``env://``), or creates a one-rank group without a launcher.

    The one-rank group uses a FileStore in a fresh temporary folder (removed by
    :func:`destroy`), so no port is opened.

    Args:
        timeout_s: How long collectives and the rendezvous wait for other ranks, seconds.
        use_cuda: Put the agent on ``cuda:<local_rank>`` when CUDA is available.

    Note:
        Blocks until every rank of the torchrun job has called it.
    """
    global _temp_store_dir
    _check_not_initialised()
    timeout = timedelta(seconds=timeout_s)
    if launched_by_torchrun():
        store = _attempt_store(timeout)
        if store is None:
            dist.init_process_group("gloo", init_method="env://", timeout=timeout)
            store = dist.TCPStore(
                os.environ["MASTER_ADDR"], int(os.environ["MASTER_PORT"]), is_master=False,
                timeout=timeout,
            )
        else:
            rank, world = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
            dist.init_process_group(
                "gloo", store=store, rank=rank, world_size=world, timeout=timeout
            )
        _keep(store)
        local_rank = int(os.environ.get("LOCAL_RANK", dist.get_rank()))
        local_world = int(os.environ.get("LOCAL_WORLD_SIZE", dist.get_world_size()))
        return _info(local_rank, local_world, use_cuda)
    _temp_store_dir = tempfile.mkdtemp(prefix="ddnerf_store_")
    store = dist.FileStore(str(Path(_temp_store_dir) / "store"), 1)
    dist.init_process_group("gloo", store=store, rank=0, world_size=1, timeout=timeout)
    _keep(store)
    return _info(0, 1, use_cuda)


def _attempt_store(timeout: timedelta) -> dist.Store | None:
    """Under torchrun, torchrun's own store with a prefix for this attempt of the group.

    torchrun keeps one store for every attempt of a job; without a prefix, the ranks of a
    restarted group can read the addresses the killed group left there and fail to connect.
    The attempt is agreed by the whole group through the store (:func:`agree_attempt`), not
    taken from torchrun's restart count, which differs between machines when only one
    machine's agents failed (pytorch/pytorch#135712). None when torchrun does not share its
    store (plain ``env://``).
    """
    if os.environ.get("TORCHELASTIC_USE_AGENT_STORE") != "True":
        return None
    store = dist.TCPStore(
        os.environ["MASTER_ADDR"], int(os.environ["MASTER_PORT"]), is_master=False,
        timeout=timeout,
    )
    rank, world = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    attempt = agree_attempt(store, rank, world, timeout.total_seconds())
    return dist.PrefixStore(f"ddnerf/attempt-{attempt}", store)


AGREEMENT = "the agreement on the group's attempt"


def agree_attempt(store: dist.Store, rank: int, world: int, timeout_s: float) -> int:
    """The group-wide number of this attempt (1, 2, ...), the same on every rank.

    Relies on what torchrun guarantees: a new attempt's processes start only after every
    process of the attempt before stopped, on every machine. Rank 0 opens generation
    ``G = ++ddnerf/generation``, waits until every other rank joined G, and marks G ready.
    Rank r waits for a generation newer than the last one it joined (a count kept in the
    store), joins it and waits until it is ready. If meanwhile a newer one opens, the one it
    joined was left over from an attempt whose rank 0 is gone (the new rank 0 had not opened
    its own yet): it joins the newer one.

    Raises:
        PeerTimeout: the group did not agree within ``timeout_s`` (naming the missing ranks).
    """
    deadline = time.monotonic() + timeout_s

    def current() -> int:
        return int(store.add("ddnerf/generation", 0))

    def joined(gen: int, r: int) -> str:
        return f"ddnerf/generation-{gen}/joined/{r}"

    if rank == 0:
        gen = int(store.add("ddnerf/generation", 1))
        others = range(1, world)
        missing = lambda: [r for r in others if not store.check([joined(gen, r)])]  # noqa: E731
        _poll_store(lambda: not missing(), deadline, timeout_s, missing, rank, AGREEMENT)
        store.set(f"ddnerf/generation-{gen}/ready", "1")
        return gen

    def ready(gen: int) -> bool:
        return store.check([f"ddnerf/generation-{gen}/ready"])

    last = int(store.add(f"ddnerf/last-joined/{rank}", 0))
    while True:
        newer = lambda seen=last: current() > seen  # noqa: E731
        _poll_store(newer, deadline, timeout_s, lambda: [0], rank, AGREEMENT)
        gen = current()
        store.add(f"ddnerf/last-joined/{rank}", gen - last)
        last = gen
        store.set(joined(gen, rank), "1")
        settled = lambda g=gen: ready(g) or current() > g  # noqa: E731
        _poll_store(settled, deadline, timeout_s, lambda: [0], rank, AGREEMENT)
        if ready(gen):
            return gen


def _poll_store(
    ready, deadline: float, timeout_s: float, missing, rank: int, what: str, hint: str = ""
) -> None:
    """Polls ``ready()`` (1 ms, doubling to 50 ms) until it holds; past ``deadline`` raises
    PeerTimeout: ``agent <rank>: <missing()> did not reach <what> within <timeout_s> s<hint>``."""
    pause = 0.001
    while not ready():
        if time.monotonic() > deadline:
            who = missing()
            raise PeerTimeout(
                f"agent {rank}: {_names(who)} did not reach {what} within {timeout_s:g} s{hint}",
                who[0] if who else -1,
            )
        time.sleep(pause)
        pause = min(2 * pause, 0.05)


def _keep(store: dist.Store) -> None:
    global _store, _checkins, _signer
    _store = dist.PrefixStore("ddnerf/", store)
    _checkins = 0
    _signer = None
    _forged.clear()


def init_group(
    rank: int,
    world_size: int,
    store_file: str | Path,
    timeout_s: float = 600.0,
    local_world_size: int | None = None,
    use_cuda: bool = False,
) -> DistInfo:
    """Joins a gloo group whose ranks meet through a shared FileStore file.

    Used by the local launcher, which starts all ranks on one machine, so the local rank is
    the rank. ``store_file`` must be fresh for each group (not left over from another one).

    Args:
        rank: This process's rank, 0..world_size-1.
        world_size: Number of processes in the group.
        store_file: Path of the store file, the same for all ranks.
        timeout_s: How long collectives wait for other ranks, seconds.
        local_world_size: Processes on this machine; defaults to ``world_size``.
        use_cuda: Put the agent on ``cuda:<rank>`` when CUDA is available.

    Note:
        Blocks until every rank has called it.
    """
    if not 0 <= rank < world_size:
        raise ValueError(f"rank={rank} must be in 0..{world_size - 1} (world_size={world_size})")
    _check_not_initialised()
    store = dist.FileStore(str(store_file), world_size)
    dist.init_process_group(
        "gloo", store=store, rank=rank, world_size=world_size, timeout=timedelta(seconds=timeout_s)
    )
    _keep(store)
    return _info(rank, local_world_size or world_size, use_cuda)


def agree_under_torchrun(key: str, proposal: str, timeout_s: float = 300.0) -> str:
    """The first proposal made for ``key`` in torchrun's own store, returned on every rank.

    Needs no process group, so it can run before one exists (e.g. to agree on an output
    folder). Rank 0 proposes; the first value stored wins, so a restarted group reads the same
    value again. Other ranks block until it is there.
    """
    store = dist.TCPStore(
        os.environ["MASTER_ADDR"],
        int(os.environ["MASTER_PORT"]),
        is_master=False,
        timeout=timedelta(seconds=timeout_s),
    )
    if int(os.environ.get("RANK", "0")) == 0:
        store.compare_set(key, "", proposal)
    return store.get(key).decode()


def destroy() -> None:
    """Destroys the process group (if any) and removes a temporary store folder."""
    global _temp_store_dir, _store, _signer
    _store = None
    _signer = None
    if dist.is_initialized():
        dist.destroy_process_group()
    if _temp_store_dir is not None:
        shutil.rmtree(_temp_store_dir, ignore_errors=True)
        _temp_store_dir = None


def cpu_share(local_world_size: int, cores: int | None = None) -> int:
    """Threads for one agent: ``max(1, cores // local_world_size)``.

    Args:
        local_world_size: Agent processes sharing this machine.
        cores: Cores available; defaults to the cores this process may run on.
    """
    if local_world_size < 1:
        raise ValueError(f"local_world_size={local_world_size} must be >= 1")
    if cores is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, (cores or 1) // local_world_size)


def set_threads(n: int) -> None:
    """Sets torch's intra-op threads to ``n`` and inter-op threads to 1.

    The inter-op count can only be set once per process, before any parallel work; later
    calls leave it as it is.
    """
    if n < 1:
        raise ValueError(f"thread count n={n} must be >= 1")
    torch.set_num_threads(n)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass


def _world() -> int:
    return dist.get_world_size() if dist.is_initialized() else 1


def _rank() -> int:
    return dist.get_rank() if dist.is_initialized() else 0


def barrier() -> None:
    """Waits for all ranks.

    Note:
        Blocks all ranks.
    """
    if dist.is_initialized():
        dist.barrier()


def gather_objects(obj: Any) -> list | None:
    """Picklable ``obj`` of every rank, as a list indexed by rank on rank 0; None elsewhere.

    Note:
        Blocks all ranks.
    """
    if not dist.is_initialized():
        return [obj]
    out = [None] * _world() if _rank() == 0 else None
    dist.gather_object(obj, out, dst=0)
    return out


def broadcast_object(obj: Any, src: int = 0) -> Any:
    """The ``obj`` of rank ``src``, returned on every rank (other ranks' ``obj`` is ignored).

    Note:
        Blocks all ranks.
    """
    if not dist.is_initialized():
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=src)
    return box[0]


def all_gather_objects(obj: Any) -> list:
    """Picklable ``obj`` of every rank, as a list indexed by rank, on every rank.

    Note:
        Blocks all ranks.
    """
    if not dist.is_initialized():
        return [obj]
    out: list = [None] * _world()
    dist.all_gather_object(out, obj)
    return out


def all_mean(t: torch.Tensor) -> torch.Tensor:
    """Mean over ranks, ``t̄ = (1/N) Σ_i t_i``, on every rank; a new tensor on ``t``'s device.

    Integer tensors are averaged in float64. Not differentiable.

    Note:
        Blocks all ranks.
    """
    x = t.detach().to("cpu", copy=True)
    if not x.is_floating_point():
        x = x.double()
    if dist.is_initialized():
        dist.all_reduce(x, op=dist.ReduceOp.SUM)
        x /= _world()
    return x.to(t.device)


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
    if not dist.is_initialized() or _world() == 1 or _store is None:
        return
    _checkins += 1
    keys = [f"checkin/{_checkins}/{r}" for r in range(_world())]
    _store.set(keys[_rank()], "1" if _signer is None else _signer.sign_entry(keys[_rank()], "1"))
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
    _poll_store(ready, deadline, timeout_s, missing, _rank(), what, hint)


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
            "(comm.secret_file), so some process without the key wrote it", _rank(), what,
        )


def _raise_if_stopped(what: str) -> None:
    """Raises PeerLost when some rank announced its stop (a verified notice, with a key)."""
    if _signer is None:
        if _store.check(["stopped"]):
            _raise_stopped(_store.get("stopped").decode(errors="replace"), what)
        return
    for r in range(_world()):
        key = f"stopped/{r}"
        if r == _rank() or not _store.check([key]):
            continue
        message = _signer.open_entry(key, _store.get(key).decode(errors="replace"))
        if message is None:
            _warn_forged(key, f"a stop notice in agent {r}'s name")
        else:
            _raise_stopped(message, what)


def _raise_stopped(message: str, what: str) -> None:
    who, _, why = message.partition(": ")
    peer = int(who.removeprefix("agent ")) if who.removeprefix("agent ").isdigit() else -1
    raise PeerLost(f"agent {_rank()}: {who} stopped ({why}) before {what}", peer)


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
                key = f"stopped/{_rank()}"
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
    if not dist.is_initialized() or _world() == 1 or _store is None:
        if signer is not None:
            signer.session = auth.session_of([nonce])
        _signer = signer
        return
    rank, world = _rank(), _world()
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


def _names(ranks: list[int]) -> str:
    """``agent 2`` or ``agents 1, 2``."""
    return ("agent " if len(ranks) == 1 else "agents ") + ", ".join(map(str, ranks))


def guarded(what: str, fn, *args):
    """``fn(*args)``, a bookkeeping collective; if the group broke (an agent left), raises a
    one-line :class:`PeerLost` instead of gloo's message."""
    try:
        return fn(*args)
    except PeerError:
        raise
    except RuntimeError as e:
        if not dist.is_initialized():
            raise
        first = re.sub(r"\[[^\]]*\.cc:\d+\] ", "", str(e).splitlines()[0] if str(e) else "")
        raise PeerLost(f"agent {_rank()}: the group failed at {what} ({first})", -1) from None
