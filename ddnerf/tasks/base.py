"""What a task adds to the round loop: a kind of learning problem the agents solve together.

The round loop (``ddnerf.agent``) is the same for every task: set up, B steps per round with the
algorithm, checkpoints, metrics, a final evaluation gathered to rank 0. A task decides what an
agent trains on and how it is judged:

- ``prepare``: which of the training views this agent holds (and whatever the task reads once
  at set-up, e.g. a ground-truth mesh), before the model exists;
- ``bounds``, ``contract``: the scene box the field is built over, for fields that take one
  from the data, and whether space beyond it is contracted;
- ``loss_fn``: the data loss L_i on a fresh batch, the closure the algorithm minimises;
- ``start_round`` and ``round_row``: what changes per round and what metrics.jsonl records;
- ``quick_eval``, ``evaluate``: scores during training and at the end (renders on disk);
- ``summarize`` and ``report``: rank 0's additions to results.json and to the printed table.

A new task is one module with a ``Task`` subclass and one entry in ``tasks.TASKS``; a field kind
names the task that trains it (``ModelConfig.TASK``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from ddnerf.config import Config
from ddnerf.data.views import Views
from ddnerf.faults import Faults
from ddnerf.record import Recorder, record_frames

LossFn = Callable[[], torch.Tensor]


class Task:
    """One kind of learning problem; an agent holds one instance.

    Args:
        cfg: the run's config.
        rank: this agent's rank.
        device: where the agent's model and training rays live (``train.device``).
    """

    name: ClassVar[str] = ""
    on_device: ClassVar[bool] = True
    """Whether this task trains on ``train.device``; False keeps its agents on the CPU."""

    def __init__(self, cfg: Config, rank: int, device: torch.device | str = "cpu") -> None:
        self.cfg = cfg
        self.rank = rank
        self.device = torch.device(device)
        self.bounds: torch.Tensor | None = None
        """[2, 3] the scene box the field is built over, or None (the field's own)."""
        self.contract = False
        """Whether the field contracts space beyond that box (the fast field's setting)."""
        self.recorder: Recorder = Recorder()
        """Where the task's frames, renders and maps are recorded (``train.record``)."""
        self.views: Views | None = None
        """The agent's training views, once prepared."""

    def prepare(self, train: Views, parts: list[np.ndarray], data_dir: Path) -> Views:
        """The views this agent trains on, out of the training split ``train`` whose partition
        among the agents is ``parts``. Raises ValueError (one line) on bad input."""
        if self.cfg.train.rounds is None:
            raise ValueError(
                "train.rounds=null derives the round budget from streaming frames (online RGB-D "
                f"mapping); give model={self.cfg.model.name} a number of rounds"
            )
        self.views = train.subset(parts[self.rank])
        return self.views

    def loss_fn(
        self, model: nn.Module, views: Views, gen: torch.Generator, faults: Faults
    ) -> LossFn:
        """The data loss L_i of this agent: each call draws a fresh batch from ``gen``."""
        raise NotImplementedError

    def start_round(self, k: int) -> None:
        """Called at the start of every round (e.g. frames arriving): every view is there from
        round 0."""
        if k == 0 and self.views is not None:
            record_frames(self.recorder, k, self.views, range(len(self.views)), self.rank)

    def round_row(self, k: int, model: nn.Module) -> dict[str, Any]:
        """This task's fields of round k's metrics.jsonl row."""
        return {}

    def quick_eval(self, model: nn.Module, test: Views) -> dict[str, float]:
        """Scores on the test views during training (``train.eval_every``)."""
        raise NotImplementedError

    def evaluate(self, model: nn.Module, test: Views, run_dir: Path) -> dict[str, Any]:
        """The final scores of this agent (``psnr``, ``ssim``, ``lpips``, ``per_view_psnr``,
        and the task's own), with its renders written under ``run_dir``."""
        raise NotImplementedError

    def summarize(self, run_dir: Path, per_agent: list[dict[str, Any]]) -> dict[str, Any]:
        """Rank 0: the task's keys of results.json, and its figures."""
        return {}

    def report(self, results: dict[str, Any]) -> list[str]:
        """Rank 0: the task's lines of the final printout."""
        return []
