"""The top-level run configuration: one schema that Hydra fills from ``conf/``.

Each component's schema lives next to the component. The ``dataset``, ``model``, ``algorithm``
and ``topology`` groups hold one of several kinds, each with its own schema, found through that
kind's registry (``data.DATASETS``, ``models.FIELDS``, ``algorithms.ALGORITHMS``,
``comm.topology_config.TOPOLOGY_SCHEMAS``) by the key that names it (``dataset.name``,
``model.kind``, ``algorithm.name``, ``topology.name``). Each ``conf/<group>/*.yaml`` preset
starts from its kind's schema (``schema_<kind>`` in Hydra's config store), so a key that
is not a setting of the chosen kind is refused, with one line naming the key, the kind and its
settings, before any agent starts; every value is validated too. The ``train`` keys that only
RGB-D mapping reads are refused in a run of another task unless left at their defaults.

A validated ``Config`` is read-only (``ddnerf.frozen``); what a run derives from it and its
data (the round budget, C-ADMM's ρ) is a ``Resolved``, recorded beside it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf
from omegaconf.errors import ConfigAttributeError, ConfigKeyError, OmegaConfBaseException

from ddnerf.algorithms import ALGORITHMS, Role
from ddnerf.algorithms.cadmm import CADMMConfig
from ddnerf.comm.schedule import CommConfig
from ddnerf.comm.topology_config import TOPOLOGY_SCHEMAS, TopologyConfig
from ddnerf.data import DATASETS, ProceduralConfig
from ddnerf.faults import FaultConfig
from ddnerf.frozen import freeze
from ddnerf.models import FIELDS, NeRFConfig
from ddnerf.train_config import DEVICES, TrainConfig, check_device

__all__ = ["DEVICES", "Config", "Resolved", "TrainConfig", "check_device", "register", "to_config"]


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
        if self.fault.any and self.fault.rank >= self.num_agents:
            raise ValueError(
                f"fault.rank={self.fault.rank} is not an agent of this run "
                f"(agents 0..{self.num_agents - 1})"
            )
        outside = [r for r in self.fault.also_lying if r >= self.num_agents]
        if outside:
            raise ValueError(
                f"fault.also_lying={list(self.fault.also_lying)}: {outside} not agents of this "
                f"run (agents 0..{self.num_agents - 1})"
            )
        if self.comm.overlap and not ALGORITHMS[self.algorithm.name].overlaps:
            raise ValueError(
                "comm.overlap=true needs an algorithm that can use one-round-old weights "
                f"(cadmm or dsgd); algorithm={self.algorithm.name} needs this round's values"
            )
        self._refuse_settings_of_other_tasks()
        views = self.dataset.num_views
        if views is not None and views < self.num_agents:
            raise ValueError(
                f"dataset.num_views={views} is fewer than the {self.num_agents} agents: "
                "every agent needs at least one view"
            )
        freeze(self)  # validated: read-only from here on (derived values: ``Resolved``)

    def _refuse_settings_of_other_tasks(self) -> None:
        """A ``train`` key that only another task reads (``train_config.MAPPING``) is refused
        unless it is at its default, so it never passes unread."""
        for f in dataclasses.fields(TrainConfig):
            task, value = f.metadata.get("task"), getattr(self.train, f.name)
            if task not in (None, self.task) and value != f.default:
                raise ValueError(
                    f"train.{f.name}={value} is read by RGB-D {task} only (model=sdf); "
                    f"model={self.model.name} trains a {self.task} field"
                )

    @property
    def role(self) -> Role:
        """What the algorithm makes of the team (``algorithms.Role``)."""
        return ALGORITHMS[self.algorithm.name].role

    @property
    def num_agents(self) -> int:
        """Agents that actually run: one, the server, for centralized training."""
        return 1 if self.role is Role.SERVER else self.agents

    @property
    def task(self) -> str:
        """The task that trains this run's field (``tasks.TASKS`` key): the field kind's."""
        return type(self.model).TASK


@dataclass(frozen=True)
class Resolved:
    """The values a run derives from its validated config and its data, kept beside the config
    (which never changes once validated) and recorded with it: results.json's and every
    checkpoint's ``resolved``.

    Attributes:
        rounds: K, the rounds the run trains: ``train.rounds``, or with it null (online RGB-D
            mapping) the rounds its frames take to arrive, and ``train.after_arrival`` times as
            many again (``tasks.MappingTask``).
        rho: C-ADMM's ρ at the first round: ``algorithm.rho``, or with it null the field kind's
            (``ModelConfig.RHO``); None for an algorithm without one.
    """

    rounds: int
    rho: float | None = None

    @classmethod
    def of(cls, cfg: Config, rounds: int) -> Resolved:
        """The resolved values of ``cfg``, with the task's round budget ``rounds``."""
        rho = getattr(cfg.algorithm, "rho", None)
        if hasattr(cfg.algorithm, "rho") and rho is None:
            rho = type(cfg.model).RHO
        return cls(rounds=rounds, rho=rho)

    def record(self, cfg: Config) -> dict[str, Any]:
        """``cfg`` as plain dicts with the resolved values in place of the nulls they resolve:
        the config as the run used it (results.json's and every checkpoint's ``config``)."""
        out = OmegaConf.to_container(OmegaConf.structured(cfg))
        out["train"]["rounds"] = self.rounds
        if self.rho is not None:
            out["algorithm"]["rho"] = self.rho
        return out


GROUPS = ("dataset", "model", "algorithm", "topology", "comm", "train", "fault")
"""The config groups: each a mapping of settings with its schema."""

KINDED = {"dataset": "name", "model": "kind", "algorithm": "name", "topology": "name"}
"""The groups that hold one of several kinds -> the key that names the kind."""


def schemas(group: str) -> dict[str, type]:
    """Kind -> schema of one of the ``KINDED`` groups, from that kind's registry."""
    if group == "dataset":
        return {name: kind.config for name, kind in DATASETS.items()}
    if group == "model":
        return {name: kind.config for name, kind in FIELDS.items()}
    if group == "topology":
        return dict(TOPOLOGY_SCHEMAS)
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
    names = f"its settings: {names}" if names else "it has no settings"
    what = group or "the run"
    if name_key is not None:
        known = isinstance(parent, DictConfig)
        what = (parent.get(name_key) if known else None) or schema.__name__
        if group == "model" and known and parent.get("name") not in (None, what):
            what = f"{what} (model={parent.get('name')})"
    return f"{full_key}: not a setting of {what} ({names})"
