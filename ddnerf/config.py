"""The top-level run configuration: one schema that Hydra fills from ``conf/``.

Each component's schema lives next to the component. The ``dataset``, ``model`` and
``algorithm`` groups hold one of several kinds, each with its own schema, found through that
kind's registry (``data.DATASETS``, ``models.FIELDS``, ``algorithms.ALGORITHMS``) by the key that
names it (``dataset.name``, ``model.kind``, ``algorithm.name``). Each ``conf/<group>/*.yaml``
preset starts from its kind's schema (``schema_<kind>`` in Hydra's config store), so a key that
is not a setting of the chosen kind is refused, with one line naming the key, the kind and its
settings, before any agent starts; every value is validated too.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import torch
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf
from omegaconf.errors import ConfigAttributeError, ConfigKeyError, OmegaConfBaseException

from ddnerf.algorithms import ALGORITHMS
from ddnerf.algorithms.cadmm import CADMMConfig
from ddnerf.comm.schedule import CommConfig
from ddnerf.comm.topology import TopologyConfig
from ddnerf.data import DATASETS, ProceduralConfig
from ddnerf.faults import FaultConfig
from ddnerf.models import FIELDS, NeRFConfig


@dataclass
class TrainConfig:
    """The training loop.

    Attributes:
        rounds: K, communication rounds. Every agent takes rounds × algorithm.primal_steps
            optimiser steps. Null (online RGB-D mapping only): as many rounds as the longest
            trajectory needs for its last frame to arrive (``frames_per_round`` per round),
            then ``after_arrival`` times as many again.
        after_arrival: with ``rounds`` null, the rounds that go on training on every frame
            held after the last one arrived, as a multiple of the rounds they took to arrive
            (>= 0; e.g. 1 doubles the run).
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
        frames_per_round: online: F, frames of each trajectory that arrive per round (paper: 5);
            with ``round_s``, the newest F frames held are the current window.
        round_s: online, for frames with stamps (bags): one round stands for this many seconds
            of recording and frames arrive at the pace they were recorded; null: F per round.
        keyframe_every: online: every such frame received is a keyframe.
        current_fraction: online: share of each batch's rays drawn from the newest F frames;
            the rest come from the keyframes.
        record: a visual record of the run, a key of ``record.RECORDERS``: ``none``,
            ``rerun`` (``record.rrd`` in the run folder; extra ``ddnerf[viz]``) or
            ``tensorboard`` (extra ``ddnerf[tensorboard]``); docs/watching.md.
        record_jpeg_quality: rerun: JPEG quality of recorded frames and renders (0: raw).
        record_world_up: the world axis that points up in the recording's 3-D view.
        device: where each agent's model, rays, samplers and occupancy grid live: ``auto``
            (``cuda:<local_rank mod GPUs>`` where CUDA is available, else the CPU), ``cpu``, or
            ``cuda`` (refused, before any agent starts, on a machine without CUDA). Messages
            always travel through host memory, as gloo sends from there.
    """

    rounds: int | None = 150
    after_arrival: float = 0.0
    batch_rays: int = 1024
    log_every: int = 10
    eval_every: int = 0
    threads: int | None = None
    progress: bool = True
    timeout_s: float = 600.0
    checkpoint_every: int = 50
    mode: str = "offline"
    frames_per_round: int = 5
    round_s: float | None = None
    keyframe_every: int = 5
    current_fraction: float = 0.5
    record: str = "none"
    record_jpeg_quality: int = 90
    record_world_up: str = "+z"
    device: str = "auto"

    def __post_init__(self) -> None:
        for name in ("rounds", "batch_rays", "log_every"):
            if name == "rounds" and self.rounds is None:
                continue
            if getattr(self, name) < 1:
                raise ValueError(f"train.{name}={getattr(self, name)} must be >= 1")
        if self.eval_every < 0:
            raise ValueError(f"train.eval_every={self.eval_every} must be >= 0")
        if isinstance(self.after_arrival, bool) or not 0.0 <= self.after_arrival < math.inf:
            raise ValueError(f"train.after_arrival={self.after_arrival!r} must be a number >= 0")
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
        if self.round_s is not None and not 0.0 < self.round_s < math.inf:
            raise ValueError(f"train.round_s={self.round_s} must be null or a number > 0")
        if not 0.0 <= self.current_fraction <= 1.0:
            raise ValueError(f"train.current_fraction={self.current_fraction} must be in [0, 1]")
        self.record_settings()  # checks the names (the package is checked at set-up)
        check_device(self.device, torch.cuda.is_available())

    def record_settings(self):
        """The recorder's settings (``record.RecordSettings``)."""
        from ddnerf.record import RecordSettings

        return RecordSettings(self.record, self.record_jpeg_quality, self.record_world_up)


DEVICES = ("auto", "cpu", "cuda")
"""The choices of ``train.device``."""


def check_device(device: str, cuda_available: bool) -> None:
    """Refuses a ``train.device`` that is not one of ``DEVICES``, or ``cuda`` without CUDA.

    Raises:
        ValueError: one line naming the setting and its value.
    """
    if device not in DEVICES:
        raise ValueError(f"train.device={device!r} must be one of {', '.join(DEVICES)}")
    if device == "cuda" and not cuda_available:
        raise ValueError(
            f"train.device=cuda but CUDA is not available here (torch {torch.__version__}); "
            "use train.device=auto or train.device=cpu"
        )


DEFAULT_AGENTS = 3
"""The team size when ``agents`` is null and torchrun does not give one."""


@dataclass
class Config:
    """One run of a team of agents.

    Attributes:
        agents: number of agent processes (robots). Null: torchrun's WORLD_SIZE under torchrun,
            else 3. ``algorithm=centralized`` always runs one agent holding every training view.
        seed: seeds Θ⁰ (identical on every agent) and each agent's ray sampling.
        dataset: the scene, one of ``data.DATASETS``' schemas.
        model: the field, one of ``models.FIELDS``' schemas.
        algorithm: the optimiser, one of ``algorithms.ALGORITHMS``' schemas.
        fault: a fault to inject on purpose (``ddnerf.faults``; none by default).
    """

    agents: int | None = None
    seed: int = 0
    dataset: Any = field(default_factory=ProceduralConfig)
    model: Any = field(default_factory=NeRFConfig)
    algorithm: Any = field(default_factory=CADMMConfig)
    topology: TopologyConfig = field(default_factory=TopologyConfig)
    comm: CommConfig = field(default_factory=CommConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    fault: FaultConfig = field(default_factory=FaultConfig)

    def __post_init__(self) -> None:
        if self.agents is None:
            self.agents = DEFAULT_AGENTS
        if self.agents < 1:
            raise ValueError(f"agents={self.agents} must be >= 1")
        if getattr(self.algorithm, "rho", 0.0) is None:  # C-ADMM's ρ of the field's kind
            self.algorithm.rho = type(self.model).RHO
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
        if self.train.mode == "online" and self.task != "mapping":
            raise ValueError(
                "train.mode=online streams RGB-D frames for RGB-D mapping (model=sdf); "
                f"model={self.model.name} trains offline"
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

    @property
    def task(self) -> str:
        """The task that trains this run's field (``tasks.TASKS`` key): the field kind's."""
        return type(self.model).TASK


GROUPS = ("dataset", "model", "algorithm", "topology", "comm", "train", "fault")
"""The config groups: each a mapping of settings with its schema."""

KINDED = {"dataset": "name", "model": "kind", "algorithm": "name"}
"""The groups that hold one of several kinds -> the key that names the kind."""


def schemas(group: str) -> dict[str, type]:
    """Kind -> schema of one of the ``KINDED`` groups, from that kind's registry."""
    if group == "dataset":
        return {name: kind.config for name, kind in DATASETS.items()}
    if group == "model":
        return {name: kind.config for name, kind in FIELDS.items()}
    return {name: cls.Config for name, cls in ALGORITHMS.items()}


def register() -> None:
    """Make the schemas known to Hydra: ``base_config`` (used by ``conf/config.yaml``, with the
    kinded groups left for their presets to fill) and ``<group>/schema_<kind>`` (the first
    default of every preset in ``conf/<group>/``)."""
    store = ConfigStore.instance()
    base = OmegaConf.structured(Config)
    for group in KINDED:
        base[group] = MISSING
    store.store(name="base_config", node=base)
    for group, key in KINDED.items():
        for kind, schema in schemas(group).items():
            store.store(group=group, name=f"schema_{kind}", node=_schema_node(schema, key, kind))


def _schema_node(schema: type, key: str, kind: str) -> DictConfig:
    """The structured node of ``schema`` with its kind's name (schemas that several kinds
    share, such as centralized and independent training's, differ only there)."""
    node = OmegaConf.structured(schema)
    node[key] = kind
    return node


def to_config(cfg: DictConfig | dict[str, Any]) -> Config:
    """Build the validated dataclasses, each kinded group with its kind's schema.

    Raises:
        ValueError: one line naming the field, for an unknown kind, a key that is not a
            setting of its kind, a value of the wrong type or a value out of range.
    """
    composed = {}  # the schema Hydra composed each kinded group with
    if isinstance(cfg, DictConfig):
        if cfg.get("agents") is None:  # presets may say ${agents}: resolve it as the run will
            cfg = cfg.copy()
            cfg.agents = DEFAULT_AGENTS
        nodes = {g: cfg.get(g) for g in KINDED}
        composed = {g: OmegaConf.get_type(n) for g, n in nodes.items() if isinstance(n, DictConfig)}
        cfg = OmegaConf.to_container(cfg, resolve=True)
    for group in GROUPS:
        if group in cfg and not isinstance(cfg[group], dict | None):
            raise ValueError(f"{group}: expected a mapping of settings, got {cfg[group]!r}")
    try:
        typed = OmegaConf.structured(Config)
        for group, key in KINDED.items():
            sub = cfg.get(group) or {}
            kinds = schemas(group)
            kind = sub.get(key, typed[group][key])
            if kind not in kinds:
                raise ValueError(
                    f"{group}.{key}={kind!r} is unknown; valid: {', '.join(sorted(kinds))}"
                )
            if composed.get(group, kinds[kind]) is not kinds[kind]:
                raise ValueError(
                    f"{group}.{key}={kind!r} does not match the preset's schema "
                    f"({composed[group].__name__}): choose it with {group}=<preset>"
                )
            typed[group] = _schema_node(kinds[kind], key, kind)
        return OmegaConf.to_object(OmegaConf.merge(typed, cfg))
    except OmegaConfBaseException as e:
        raise ValueError(one_line(e)) from None


def one_line(e: BaseException) -> str:
    """One line for a config error (OmegaConf's, or Hydra's about an override), naming the full
    key; a key that is not a setting of its group's kind also names the kind and its settings."""
    cause = e
    while not isinstance(cause, OmegaConfBaseException) and (cause.__cause__ or cause.__context__):
        cause = cause.__cause__ or cause.__context__
    key = getattr(cause, "full_key", None) or ""
    if isinstance(cause, ConfigKeyError | ConfigAttributeError) and key:
        return _foreign_key(key, getattr(cause, "object_type", None), cause.parent_node)
    text = str(cause) if isinstance(cause, OmegaConfBaseException) else str(e)
    first = text.splitlines()[0].strip() if text else type(e).__name__
    return f"{key}: {first}" if key and key not in first else first


def _foreign_key(full_key: str, schema: type | None, parent: Any) -> str:
    """``algorithm.rho: not a setting of dsgd (its settings: lr, lr_final, mixing, ...)``."""
    group = full_key.rpartition(".")[0]
    if schema is None or not dataclasses.is_dataclass(schema):
        return f"{full_key}: not a setting"
    name_key = KINDED.get(group)
    names = ", ".join(sorted(f.name for f in dataclasses.fields(schema) if f.name != name_key))
    what = group or "the run"
    if name_key is not None:
        known = isinstance(parent, DictConfig)
        what = (parent.get(name_key) if known else None) or schema.__name__
        if group == "model" and known and parent.get("name") not in (None, what):
            what = f"{what} (model={parent.get('name')})"
    return f"{full_key}: not a setting of {what} (its settings: {names})"
