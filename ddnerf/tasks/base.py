"""What a task adds to the round loop: a kind of learning problem the agents solve together.

The round loop (``ddnerf.agent``) is the same for every task: set up, B steps per round with the
algorithm, checkpoints, metrics, a final evaluation gathered to rank 0. A task decides what an
agent trains on and how it is judged:

- ``prepare``: the views this agent holds, of the team's ``Partition`` that the agent made
  (and whatever the task reads once at set-up, e.g. a ground-truth mesh), before the model
  exists; also ``rounds``, the run's round budget (``config.Resolved``);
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

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property, partial
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from ddnerf.algorithms import Role
from ddnerf.config import Config
from ddnerf.data.partition import agent_parts
from ddnerf.data.views import Views
from ddnerf.faults import Faults
from ddnerf.record import Recorder, record_frames
from ddnerf.tasks.refine import PoseRefiner, pose_outputs

LossFn = Callable[[], torch.Tensor]


@dataclass(frozen=True)
class Partition:
    """The training views among the team, made once by the agent and handed to its task.

    Attributes:
        size: the views of the training split.
        make_team: makes ``team`` when it is first asked for (the server of a radiance run never
            asks: it trains on every view whatever the team's size).
        rank: this agent's rank.
        server: whether this agent is the team's server (``algorithms.Role.SERVER``): the one
            agent that runs, holding every robot's views.
    """

    size: int
    make_team: Callable[[], Sequence[np.ndarray]]
    rank: int = 0
    server: bool = False

    @classmethod
    def of_run(cls, cfg: Config, train: Views, rank: int) -> Partition:
        """The partition of the run ``cfg``'s training split ``train``, as agent ``rank`` sees it:
        ``agents`` robots' parts (``dataset.partition``)."""
        team = partial(agent_parts, train, cfg.agents, cfg.dataset.partition)
        return cls(len(train), team, rank, server=cfg.role is Role.SERVER)

    @classmethod
    def of(cls, team: Sequence[np.ndarray], rank: int = 0, server: bool = False) -> Partition:
        """The partition into the parts ``team`` (which together hold every view once)."""
        return cls(sum(len(p) for p in team), lambda: team, rank, server)

    @cached_property
    def team(self) -> Sequence[np.ndarray]:
        """For each robot of the team (``agents`` of them), its views: ascending indices into
        the training split, in capture order (``data.partition.agent_parts``)."""
        return self.make_team()

    @property
    def held(self) -> list[np.ndarray]:
        """The robots' parts this agent holds: all of them for the server, else its own."""
        return list(self.team) if self.server else [self.team[self.rank]]

    def views_of(self, rank: int) -> np.ndarray:
        """The views agent ``rank`` trains on: its robot's; for the server every view, in the
        training split's order."""
        return np.arange(self.size, dtype=np.int64) if self.server else self.team[rank]

    @property
    def mine(self) -> np.ndarray:
        """The views this agent trains on (``views_of(rank)``)."""
        return self.views_of(self.rank)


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
        self.rounds: int | None = cfg.train.rounds
        """K, the rounds the run trains, once prepared (``config.Resolved.rounds``)."""
        self.refiner: PoseRefiner | None = None
        """This agent's pose variables (``model.refine_poses``), once prepared; None: the
        given poses are used as they are."""

    def prepare(self, train: Views, partition: Partition, data_dir: Path) -> Views:
        """The views this agent trains on, out of the training split ``train`` as ``partition``
        shares it among the team. Raises ValueError (one line) on bad input."""
        if self.rounds is None:
            raise ValueError(
                "train.rounds=null derives the round budget from streaming frames (online RGB-D "
                f"mapping); give model={self.cfg.model.name} a number of rounds"
            )
        self.views = train.subset(partition.mine)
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

    @property
    def local_variables(self) -> Any:
        """What the algorithm steps after the field's every primal step (``Algorithm.local``):
        the pose variables, or None."""
        return self.refiner

    def pose_results(self, run_dir: Path) -> dict[str, Any]:
        """This agent's keys of results.json about its refined poses (``refine.pose_outputs``),
        with the trajectories saved and recorded; {} without pose refinement."""
        if self.refiner is None or self.views is None:
            return {}
        return pose_outputs(self.refiner, self.views, run_dir, self.rank, self.recorder,
                            self.rounds - 1)
