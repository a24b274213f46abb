"""Process-group set-up and the bookkeeping collectives.

Every agent is one OS process in one gloo group. The group comes from torchrun (``env://``),
from the package's own local launcher (:func:`init_group`, a FileStore) or, without any
launcher, is a one-rank group, so world size 1 runs the same code path as world size N.

The collectives here (barrier, gathers, broadcast, mean) are for bookkeeping only: final
metrics, the consensus distance, agreeing on an output folder. The algorithms' own traffic goes
through :class:`ddnerf.comm.exchange.Exchange`, which counts its bytes; these do not.
When no group has been initialised, every collective behaves as on a one-rank group.

The group's store serves the check-ins, stop notices and key check of ``ddnerf.comm.checkin``;
how the ranks of a torchrun job agree on their attempt is ``ddnerf.comm.rendezvous``.
"""

from __future__ import annotations

import dataclasses
import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist

from ddnerf.comm import checkin
from ddnerf.comm.errors import PeerError, PeerLost
from ddnerf.comm.rendezvous import attempt_store, group_rank, group_size

_TORCHRUN_VARS = ("RANK", "WORLD_SIZE", "MASTER_ADDR", "MASTER_PORT")
_temp_store_dir: str | None = None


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
        store = attempt_store(timeout)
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
        checkin.keep(store)
        local_rank = int(os.environ.get("LOCAL_RANK", dist.get_rank()))
        local_world = int(os.environ.get("LOCAL_WORLD_SIZE", dist.get_world_size()))
        return _info(local_rank, local_world, use_cuda)
    _temp_store_dir = tempfile.mkdtemp(prefix="ddnerf_store_")
    store = dist.FileStore(str(Path(_temp_store_dir) / "store"), 1)
    dist.init_process_group("gloo", store=store, rank=0, world_size=1, timeout=timeout)
    checkin.keep(store)
    return _info(0, 1, use_cuda)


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
    checkin.keep(store)
    return _info(rank, local_world_size or world_size, use_cuda)


def destroy() -> None:
    """Destroys the process group (if any) and removes a temporary store folder."""
    global _temp_store_dir
    checkin.forget()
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
    out = [None] * group_size() if group_rank() == 0 else None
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
    out: list = [None] * group_size()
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
        x /= group_size()
    return x.to(t.device)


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
        raise PeerLost(f"agent {group_rank()}: the group failed at {what} ({first})", -1) from None
