"""The top-level run configuration: one schema that Hydra fills from ``conf/``.

Each component's schema lives next to the component (``data/config.py``, ``models/config.py``,
``algorithms/config.py``, ``comm/topology.py``, ``comm/schedule.py``); this file only composes
them and registers the result with Hydra, so every override is type-checked and every value is
validated before any agent starts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from ddnerf.algorithms.config import AlgorithmConfig
from ddnerf.comm.schedule import CommConfig
from ddnerf.comm.topology import TopologyConfig
from ddnerf.data.config import DatasetConfig
from ddnerf.faults import FaultConfig
from ddnerf.models.config import ModelConfig


@dataclass
class TrainConfig:
    """The training loop.

    Attributes:
        rounds: K, communication rounds. Every agent takes rounds × algorithm.primal_steps
            optimiser steps.
        batch_rays: rays per optimiser step per agent.
        log_every: rounds between lines in metrics.jsonl (loss, consensus distance, bytes, time).
        eval_every: rounds between test-view evaluations during training (0: only at the end).
        threads: torch threads per agent; null gives each agent its share of the machine's cores
            (cores // agents on this machine, at least 1), so agents do not oversubscribe.
        progress: show a progress bar on rank 0.
        timeout_s: seconds the group's set-up and final evaluation may wait for a slow agent
            before the run fails (waits for neighbours during training: ``comm.timeout_s``).
        checkpoint_every: rounds between checkpoints (0: none but the final one). A run started
            in a run folder that holds checkpoints resumes from the newest round every agent
            has (``ddnerf.checkpoint``).
        mode: ``offline``, every agent holds all of its frames from the start, or ``online``,
            frames arrive along each trajectory, ``frames_per_round`` per round
            (``data.stream``; RGB-D mapping with ``model=sdf``).
        frames_per_round: online: F, frames of each trajectory that arrive per round (paper: 5).
        keyframe_every: online: every such frame received is a keyframe.
        current_fraction: online: share of each batch's rays drawn from the newest F frames;
            the rest come from the keyframes.
    """

    rounds: int = 150
    batch_rays: int = 1024
    log_every: int = 10
    eval_every: int = 0
    threads: int | None = None
    progress: bool = True
    timeout_s: float = 600.0
    checkpoint_every: int = 50
    mode: str = "offline"
    frames_per_round: int = 5
    keyframe_every: int = 5
    current_fraction: float = 0.5

    def __post_init__(self) -> None:
        for name in ("rounds", "batch_rays", "log_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"train.{name}={getattr(self, name)} must be >= 1")
        if self.eval_every < 0:
            raise ValueError(f"train.eval_every={self.eval_every} must be >= 0")
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"train.threads={self.threads} must be >= 1 or null")
        if not 0 < self.timeout_s < 1e9:
            raise ValueError(f"train.timeout_s={self.timeout_s} must be a finite number > 0")
        if self.checkpoint_every < 0:
            raise ValueError(f"train.checkpoint_every={self.checkpoint_every} must be >= 0")
        if self.mode not in ("offline", "online"):
            raise ValueError(f"train.mode={self.mode!r} must be offline or online")
        for name in ("frames_per_round", "keyframe_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"train.{name}={getattr(self, name)} must be >= 1")
        if not 0.0 <= self.current_fraction <= 1.0:
            raise ValueError(f"train.current_fraction={self.current_fraction} must be in [0, 1]")


@dataclass
class Config:
    """One run of a team of agents.

    Attributes:
        agents: number of agent processes (robots). ``algorithm=centralized`` always runs one
            agent holding every training view.
        seed: seeds Θ⁰ (identical on every agent) and each agent's ray sampling.
        fault: a fault to inject on purpose (``ddnerf.faults``; none by default).
    """

    agents: int = 3
    seed: int = 0
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    algorithm: AlgorithmConfig = field(default_factory=AlgorithmConfig)
    topology: TopologyConfig = field(default_factory=TopologyConfig)
    comm: CommConfig = field(default_factory=CommConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    fault: FaultConfig = field(default_factory=FaultConfig)

    def __post_init__(self) -> None:
        if self.agents < 1:
            raise ValueError(f"agents={self.agents} must be >= 1")
        if self.fault.any and self.fault.rank >= self.num_agents:
            raise ValueError(
                f"fault.rank={self.fault.rank} is not an agent of this run "
                f"(agents 0..{self.num_agents - 1})"
            )
        if self.comm.overlap and self.algorithm.name == "dsgt":
            raise ValueError(
                "comm.overlap=true needs an algorithm that can use one-round-old weights "
                "(cadmm or dsgd); DSGT's gradient tracking needs this round's values"
            )
        if self.train.mode == "online" and self.model.kind != "sdf":
            raise ValueError(
                "train.mode=online streams RGB-D frames for model=sdf; "
                f"model.kind={self.model.kind} trains offline"
            )
        views = self.dataset.num_views
        if views is not None and views < self.num_agents:
            raise ValueError(
                f"dataset.num_views={views} is fewer than the {self.num_agents} agents: "
                "every agent needs at least one view"
            )

    @property
    def num_agents(self) -> int:
        """Agents that actually run: one for centralized training."""
        return 1 if self.algorithm.name == "centralized" else self.agents


def register() -> None:
    """Make the schema known to Hydra as ``base_config`` (used by ``conf/config.yaml``)."""
    ConfigStore.instance().store(name="base_config", node=Config)


def to_config(cfg: DictConfig | dict[str, Any]) -> Config:
    """Build the validated dataclasses.

    Raises:
        ValueError: one line naming the field, for an unknown key, a value of the wrong type
            or a value out of range.
    """
    try:
        if isinstance(cfg, dict):
            cfg = OmegaConf.merge(OmegaConf.structured(Config), cfg)
        return OmegaConf.to_object(cfg)
    except OmegaConfBaseException as e:
        raise ValueError(_one_line(e)) from None


def _one_line(e: OmegaConfBaseException) -> str:
    """OmegaConf's first message line, with the full key it names."""
    first = str(e).splitlines()[0].strip() if str(e) else type(e).__name__
    key = getattr(e, "full_key", None)
    if not key:  # a merge error names the schema, not the key: find the group it belongs to
        fields = Config.__dataclass_fields__.items()
        schemas = {getattr(f.type, "__name__", str(f.type)): name for name, f in fields}
        key = next((g for schema, g in schemas.items() if f"subclass of {schema}." in first), None)
    return f"{key}: {first}" if key and key not in first else first
