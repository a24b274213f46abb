"""What one agent's run holds, and its state at the start of a round (a checkpoint's contents).

``ddnerf.agent`` drives the round loop over an ``AgentRun``; ``snapshot`` and ``restore`` are the
whole of what a resumed run needs to continue bit for bit: the algorithm's state, the field's
buffers, the random generators, the byte ledger, the codecs' state and the progress counters.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import torch

from ddnerf import checkpoint
from ddnerf.algorithms import Algorithm
from ddnerf.algorithms.base import clone_state
from ddnerf.comm import dist
from ddnerf.comm.schedule import CommSchedule
from ddnerf.config import Config, Resolved
from ddnerf.data import Views
from ddnerf.faults import Faults
from ddnerf.tasks import Task

TIMES = ("compute_s", "comm_s", "wait_s")
WINDOW = (*TIMES, "bytes_sent", "bytes_received")


log = logging.getLogger("ddnerf")

@dataclass
class Setup:
    """What an agent holds before its first round: its training views, the test views (the
    same for every agent), the communication schedule, every agent's training view names, the
    raw data's size (for the traffic table), its task, prepared, and the values the run
    derives from its config and data."""

    train: Views
    test: Views
    schedule: CommSchedule
    partition: list[list[str]]
    raw: dict[str, Any]
    task: Task
    resolved: Resolved


@dataclass
class Progress:
    """What the round loop carries from round to round besides the algorithm's state.

    Attributes:
        window: compute, communication and waiting seconds and bytes since the last logged
            round.
        totals: compute, communication and waiting seconds of the whole run.
        consensus: the consensus distance at the last logged round.
        train_s: seconds of training in earlier attempts of this run (before a resume).
        eval_s: seconds of those spent on test-view evaluations during training
            (``train.eval_every``), which metrics.jsonl's ``train_s`` leaves out.
        resumed_from: the rounds this run resumed from, in order.
    """

    window: dict[str, float] = field(default_factory=lambda: dict.fromkeys(WINDOW, 0))
    totals: dict[str, float] = field(default_factory=lambda: dict.fromkeys(TIMES, 0.0))
    consensus: float = float("nan")
    train_s: float = 0.0
    eval_s: float = 0.0
    resumed_from: list[int] = field(default_factory=list)


def set_generator_state(gen: torch.Generator, state: torch.Tensor, fallback_seed: int) -> bool:
    """Restores ``gen`` to ``state``; True if it could. A state saved by a generator of another
    device kind (a CUDA generator's Philox state on a CPU one, or the other way round: a run
    resumed on another device) does not fit: ``gen`` is then seeded with ``fallback_seed``
    and the result is False."""
    try:
        gen.set_state(state)
        return True
    except RuntimeError:
        gen.manual_seed(fallback_seed)
        return False


@dataclass
class AgentRun:
    """One agent's run: its config and place in the group, data, algorithm and bookkeeping."""

    cfg: Config
    info: dist.DistInfo
    run_dir: Path
    setup: Setup
    algo: Algorithm
    gen: torch.Generator  # the agent's ray sampling
    faults: Faults
    t_start: float
    progress: Progress = field(default_factory=Progress)
    last_good: dict[str, Any] | None = None  # the snapshot at the start of the current round

    @cached_property
    def config(self) -> dict[str, Any]:
        """The config as the run uses it, as plain dicts (``Resolved.record``; stored with
        every checkpoint)."""
        return self.setup.resolved.record(self.cfg)

    @cached_property
    def identity(self) -> dict[str, Any]:
        """What a checkpoint must match to be resumed by this run."""
        return {
            "agents": self.info.world_size,
            "rank": self.info.rank,
            "algorithm": self.cfg.algorithm.name,
            "parameters": self.algo.flat.numel,
            # the kernel computes the same values: a run may resume with the other one
            "model": {k: v for k, v in self.config["model"].items() if k != "kernel"},
            # every codec setting: the codecs' state and the wire depend on each
            **self.cfg.comm.codec.identity(),
        }

    def elapsed(self) -> float:
        """Seconds of training so far, over every attempt of this run."""
        return self.progress.train_s + time.perf_counter() - self.t_start

    def snapshot(self, k: int) -> dict[str, Any]:
        """The checkpoint of this agent at the start of round k (copies, not views)."""
        return {
            "format": checkpoint.FORMAT,
            "identity": self.identity,
            "config": self.config,
            "resolved": asdict(self.setup.resolved),
            "round": k,
            # the tensors of the previous round's snapshot are reused: it is saved or dropped
            # before the next one is taken
            "algorithm": self.algo.state_dict(into=(self.last_good or {}).get("algorithm")),
            "buffers": clone_state(  # e.g. the occupancy grid
                dict(self.algo.model.named_buffers()), (self.last_good or {}).get("buffers")
            ),
            "rng": {"batches": self.gen.get_state(), "torch": torch.get_rng_state()},
            "ledger": self.algo.exchange.ledger.state_dict(),
            "codecs": self.algo.exchange.codec_state(),
            "progress": {**asdict(self.progress), "train_s": self.elapsed()},
            "poses": None if self.setup.task.refiner is None else self.setup.task.refiner.state(),
        }

    def restore(self, state: dict[str, Any]) -> None:
        """Continues from a ``snapshot``."""
        self.algo.load_state_dict(state["algorithm"])
        checkpoint.load_buffers(self.algo.model, state.get("buffers", {}))
        seed = self.cfg.seed * 7919 + self.info.rank + 1 + 1_000_003 * int(state["round"])
        if not set_generator_state(self.gen, state["rng"]["batches"], seed):
            log.warning(
                "agent %d: the checkpoint's batch generator is another device's; batches are "
                "drawn from a fresh seed from here on", self.info.rank,
            )
        torch.set_rng_state(state["rng"]["torch"])
        self.algo.exchange.ledger.load_state_dict(state["ledger"])
        self.algo.exchange.load_codec_state(state.get("codecs", {}))
        if self.setup.task.refiner is not None:
            self.setup.task.refiner.load_state(state["poses"])
        self.progress = Progress(**state["progress"])
        self.progress.resumed_from.append(int(state["round"]))
        self.t_start = time.perf_counter()
