"""The ``topology`` config group: one schema per graph family (``TOPOLOGY_SCHEMAS``).

A family's schema holds only the settings that family reads, so ``topology=ring
topology.p=0.3`` is refused; ``comm.topology`` builds the graphs from them.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class TopologyConfig:
    """Which communication graph the agents use (the ``topology`` config group): the schema of
    the kinds without settings of their own (ring, line, star, complete) and the base of the
    others' (``TOPOLOGY_SCHEMAS``), so that a setting of one kind is refused for another.

    Attributes:
        name: Graph family, a key of ``TOPOLOGY_SCHEMAS``: ring, line, star (centre 0),
            complete, grid, erdos_renyi, disk or custom; or ``proximity``: robots that move
            along their own camera trajectories and are linked while they are within range of
            each other (the graph changes every round and may be disconnected; see
            ``comm.schedule``).
    """

    name: str = "ring"

    def __post_init__(self) -> None:
        schema = TOPOLOGY_SCHEMAS.get(self.name)
        if schema is None:
            raise ValueError(
                f"topology.name={self.name!r} is unknown; valid names: {sorted(TOPOLOGY_SCHEMAS)}"
            )
        if type(self) is not schema:
            raise ValueError(
                f"topology.name={self.name!r} takes the settings of {schema.__name__}, not of "
                f"{type(self).__name__}: build it with topology_config({self.name!r}, ...)"
            )


@dataclass
class GridConfig(TopologyConfig):
    """A row-major grid (``topology=grid``).

    Attributes:
        rows: number of rows. Default: the most square exact factorisation ``rows x cols = n``
            (so a prime n gives one row, i.e. a line). A ``rows`` that does not divide n gives
            ``ceil(n / rows)`` columns and a shorter last row.
    """

    name: str = "grid"
    rows: int | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.rows is not None and self.rows < 1:
            raise ValueError(f"topology.rows={self.rows} must be >= 1")


@dataclass
class ErdosRenyiConfig(TopologyConfig):
    """Each pair of agents linked at random (``topology=erdos_renyi``).

    Attributes:
        p: edge probability in (0, 1]. 0.5 keeps small graphs connected for most seeds.
        seed: the same seed always gives the same graph.
    """

    name: str = "erdos_renyi"
    p: float = 0.5
    seed: int = 0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.0 < self.p <= 1.0:
            raise ValueError(f"topology.p={self.p} must be in (0, 1]")


@dataclass
class DiskConfig(TopologyConfig):
    """Agents at random points of the unit square, linked when close (``topology=disk``).

    Attributes:
        radius: connection radius in the unit square (> 0); nodes closer than this are linked.
            0.6 connects most layouts of a handful of agents.
        seed: seeds the positions; the same seed always gives the same graph.
    """

    name: str = "disk"
    radius: float = 0.6
    seed: int = 0

    def __post_init__(self) -> None:
        super().__post_init__()
        check_radius(self.radius)


@dataclass
class CustomConfig(TopologyConfig):
    """Your own graph (``topology=custom``).

    Attributes:
        edges: the undirected edge list, e.g. ``[[0, 1], [1, 2]]`` (node ids 0..agents-1).
    """

    name: str = "custom"
    edges: list[list[int]] | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.edges is None:
            raise ValueError("topology.edges must be given when topology.name='custom'")


@dataclass
class ProximityConfig(TopologyConfig):
    """Moving robots, linked while within radio range (``topology=proximity``;
    ``comm.schedule.Robots``).

    Attributes:
        radius: radio range in scene units (> 0): robots at most this far apart are linked
            (lego's and the procedural scene's cameras are about 4 units from the centre).
        period: rounds for a robot to go along its camera trajectory and back.
    """

    name: str = "proximity"
    radius: float = 0.6
    period: int = 50

    def __post_init__(self) -> None:
        super().__post_init__()
        check_radius(self.radius)
        if self.period < 1:
            raise ValueError(f"topology.period={self.period} must be >= 1")


def check_radius(radius: float) -> None:
    """Refuses a ``topology.radius`` that is not > 0."""
    if not radius > 0.0:
        raise ValueError(f"topology.radius={radius} must be > 0")


SHARED = ("name", "edges")
"""The settings ``build_graph``'s messages leave out (the family, and a custom edge list)."""

SHARED = ("name", "edges")
"""The settings ``build_graph``'s messages leave out (the family, and a custom edge list)."""

TOPOLOGY_SCHEMAS: dict[str, type[TopologyConfig]] = {
    "ring": TopologyConfig,
    "line": TopologyConfig,
    "star": TopologyConfig,
    "complete": TopologyConfig,
    "grid": GridConfig,
    "erdos_renyi": ErdosRenyiConfig,
    "disk": DiskConfig,
    "custom": CustomConfig,
    "proximity": ProximityConfig,
}
"""Each graph family's schema: ``conf/topology/<name>.yaml`` starts from ``schema_<name>``."""


def topology_config(name: str, **settings) -> TopologyConfig:
    """The validated settings of the graph family ``name`` (e.g. ``topology_config("disk",
    radius=0.8)``); a setting the family does not have is refused (TypeError)."""
    if name not in TOPOLOGY_SCHEMAS:
        TopologyConfig(name=name)  # the unknown name, in one line
    return TOPOLOGY_SCHEMAS[name](name=name, **settings)
