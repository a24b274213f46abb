"""Start a team of agents on this machine without torchrun (``python -m ddnerf.train agents=N``).

Each agent is its own OS process (spawned, so nothing is shared but the files it is given) in a
gloo group whose rendezvous is a FileStore in the run folder: no port to pick or collide on.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any

from ddnerf.comm import dist

log = logging.getLogger("ddnerf")


def run_local(cfg_dict: dict[str, Any], run_dir: Path, n_agents: int, timeout_s: float) -> int:
    """Runs ``n_agents`` agents to completion; returns the worst exit code.

    One agent runs in this process; more are spawned. If one agent fails, the others are
    stopped after a short grace period instead of waiting for it until the timeout.
    """
    store = run_dir / f".store-{uuid.uuid4().hex[:8]}"
    try:
        if n_agents == 1:
            return agent_process(0, 1, str(store), cfg_dict, str(run_dir), timeout_s, False)
        return _spawn(cfg_dict, run_dir, n_agents, timeout_s, store)
    finally:
        store.unlink(missing_ok=True)


def _raise_on_sigterm(signum, frame) -> None:
    raise SystemExit(128 + signum)


def _spawn(cfg_dict, run_dir: Path, n: int, timeout_s: float, store: Path) -> int:
    # a `kill` of the launcher must still stop its agents (the finally below), not orphan them
    signal.signal(signal.SIGTERM, _raise_on_sigterm)
    ctx = mp.get_context("spawn")
    procs = [
        ctx.Process(
            target=agent_process,
            args=(rank, n, str(store), cfg_dict, str(run_dir), timeout_s, True),
            name=f"agent-{rank}",
        )
        for rank in range(n)
    ]
    for p in procs:
        p.start()
    try:
        failed_at = None
        while any(p.is_alive() for p in procs):
            if failed_at is None and any(p.exitcode not in (None, 0) for p in procs):
                failed_at = time.monotonic()
            if failed_at is not None and time.monotonic() - failed_at > 10:
                log.error("an agent failed; stopping the others")
                break
            time.sleep(0.2)
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
            p.join()
    codes = [p.exitcode for p in procs]
    return max((abs(c) for c in codes if c), default=0)


def agent_process(
    rank: int,
    world_size: int,
    store: str,
    cfg_dict: dict[str, Any],
    run_dir: str,
    timeout_s: float,
    is_child: bool,
) -> int:
    """Entry point of one agent process: join the group, run the agent, leave the group."""
    from ddnerf.agent import run_agent  # imported here: a spawned child starts from scratch
    from ddnerf.config import to_config

    if is_child:
        logging.basicConfig(
            level=logging.INFO, format="[%(asctime)s][agent %(process)d] %(message)s"
        )
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        # tqdm's default lock is a multiprocessing semaphore; a child that leaves with os._exit
        # (below) never unlinks it, and Python's resource tracker warns about it in the user's
        # terminal at the end. One process's bar needs only a thread lock.
        from tqdm import tqdm

        tqdm.set_lock(threading.RLock())
    info = dist.init_group(
        rank, world_size, store, timeout_s=timeout_s, local_world_size=world_size
    )
    try:
        code = run_agent(to_config(cfg_dict), info, Path(run_dir))
    except BaseException:
        dist.destroy()
        raise
    if is_child:
        # The run is complete and on disk. gloo's teardown can abort the process ("terminate
        # called without an active exception", about 1 run in 100 here) when peers close their
        # sockets at the same moment, so a finished child leaves without C++ destructors.
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    dist.destroy()
    return code
