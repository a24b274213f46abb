"""Runs a function on a real multi-process gloo group, for tests of distributed code.

Usage (``fn`` must be a module-level function so that spawned children can import it)::

    from gloo import run_group

    def fn(rank, world_size, scale):
        return rank * scale

    assert run_group(fn, 3, tmp_path, 10) == [0, 10, 20]

Ranks meet through a FileStore under ``tmp_path``, so no port is opened.
"""

from __future__ import annotations

import pickle
import queue
import time
import traceback
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
import torch.multiprocessing as mp


def _child(rank: int, world_size: int, store: str, fn: Callable, args: tuple, out) -> None:
    from ddnerf.comm import dist as ddist

    torch.set_num_threads(1)
    try:
        ddist.init_group(rank, world_size, store, timeout_s=60.0)
        # Plain pickle bytes: torch's queue would share tensors through memory owned by a child
        # that is about to exit.
        out.put((rank, True, pickle.dumps(fn(rank, world_size, *args))))
    except BaseException:
        out.put((rank, False, traceback.format_exc()))
    finally:
        ddist.destroy()


def _stop(procs: list, grace_s: float) -> None:
    deadline = time.monotonic() + grace_s
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
    for p in procs:
        if p.is_alive():
            p.kill()
            p.join(5)


def run_group(
    fn: Callable[..., Any], world_size: int, tmp_path: str | Path, *args: Any, timeout_s=120
) -> list:
    """Calls ``fn(rank, world_size, *args)`` in ``world_size`` spawned processes of one group.

    Each child sets torch to one thread and joins the group with
    ``ddnerf.comm.dist.init_group`` before calling ``fn``.

    Returns:
        The picklable return values, indexed by rank.

    Raises:
        RuntimeError: a child raised (the message holds its traceback) or died, or the group
            did not finish within ``timeout_s`` seconds; all children are killed.
    """
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    store = str(Path(tmp_path) / f"store_{uuid.uuid4().hex}")
    procs = [
        ctx.Process(target=_child, args=(r, world_size, store, fn, args, out), daemon=True)
        for r in range(world_size)
    ]
    for p in procs:
        p.start()
    results: dict[int, Any] = {}
    grace_s = 0.0
    deadline = time.monotonic() + timeout_s
    try:
        while len(results) < world_size:
            if time.monotonic() > deadline:
                raise RuntimeError(f"gloo group of {world_size} timed out after {timeout_s} s")
            try:
                rank, ok, value = out.get(timeout=0.1)
            except queue.Empty:
                dead = [r for r, p in enumerate(procs) if p.exitcode not in (None, 0)]
                dead = [r for r in dead if r not in results]
                if dead:
                    code = procs[dead[0]].exitcode
                    raise RuntimeError(f"rank {dead[0]} died with exit code {code}") from None
                continue
            if not ok:
                raise RuntimeError(f"rank {rank} of {world_size} failed:\n{value}")
            results[rank] = pickle.loads(value)
        grace_s = 10.0
    finally:
        _stop(procs, grace_s)
    return [results[r] for r in range(world_size)]
