"""Communication graphs between agents and the mixing matrices built from them.

A topology is an undirected, connected graph on the agents ``0..n-1``. Graphs are built from a
:class:`TopologyConfig` (one schema per family, ``comm.topology_config``) through the ``TOPOLOGIES``
registry and always pass through :func:`validate_graph`, so every algorithm sees a clean edge
list: pairs ``(i, j)`` with ``i < j``, sorted, without duplicates or self-loops.

Duplicate edges (including ``(i, j)`` next to ``(j, i)``) are merged silently: an undirected
link is either there or not, and a hand-written custom list often names a link from both ends.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, fields
from functools import cached_property

import numpy as np

from ddnerf.comm.topology_config import (
    SHARED,
    TOPOLOGY_SCHEMAS,
    CustomConfig,
    DiskConfig,
    ErdosRenyiConfig,
    GridConfig,
    ProximityConfig,
    TopologyConfig,
    topology_config,
)

__all__ = [  # the schemas, with the graphs built from them
    "TOPOLOGY_SCHEMAS",
    "CustomConfig",
    "DiskConfig",
    "ErdosRenyiConfig",
    "Graph",
    "GridConfig",
    "ProximityConfig",
    "TopologyConfig",
    "TopologyError",
    "build_graph",
    "topology_config",
]


class TopologyError(ValueError):
    """A communication graph that cannot be used (bad edge, bad size or not connected)."""


@dataclass(frozen=True)
class Graph:
    """An undirected communication graph on nodes ``0..n-1`` (connected when it comes from
    ``validate_graph``; a round's graph in ``comm.schedule`` may not be).

    Attributes:
        n: Number of nodes (agents).
        edges: Undirected edges ``(i, j)`` with ``i < j``, sorted and unique.
        positions: Node positions in the unit square, ``((x, y), ...)``; only set for disk.
    """

    n: int
    edges: tuple[tuple[int, int], ...]
    positions: tuple[tuple[float, float], ...] | None = None

    @cached_property
    def _adjacency(self) -> tuple[tuple[int, ...], ...]:
        adj: list[list[int]] = [[] for _ in range(self.n)]
        for i, j in self.edges:
            adj[i].append(j)
            adj[j].append(i)
        return tuple(tuple(sorted(a)) for a in adj)

    def neighbors(self, i: int) -> list[int]:
        """Sorted neighbours of node ``i``."""
        return list(self._adjacency[i])

    def degree(self, i: int) -> int:
        """Number of neighbours of node ``i``."""
        return len(self._adjacency[i])

    def edge_list(self) -> list[list[int]]:
        """Edges as plain lists, e.g. for JSON: ``[[0, 1], [1, 2]]``."""
        return [[i, j] for i, j in self.edges]


Edges = list[tuple[int, int]]


def ring_edges(n: int, cfg: TopologyConfig) -> Edges:
    """Cycle ``0-1-...-(n-1)-0``; one edge for n=2, none for n=1."""
    return sorted({tuple(sorted((i, (i + 1) % n))) for i in range(n) if n > 1})


def line_edges(n: int, cfg: TopologyConfig) -> Edges:
    """Path ``0-1-...-(n-1)``."""
    return [(i, i + 1) for i in range(n - 1)]


def star_edges(n: int, cfg: TopologyConfig) -> Edges:
    """Every node linked to the centre 0."""
    return [(0, i) for i in range(1, n)]


def complete_edges(n: int, cfg: TopologyConfig) -> Edges:
    """Every pair of nodes linked."""
    return [(i, j) for i in range(n) for j in range(i + 1, n)]


def _grid_rows(n: int, rows: int | None) -> tuple[int, int]:
    """Rows and columns of the grid layout of n nodes (see ``GridConfig.rows``)."""
    if rows is None:
        rows = max(r for r in range(1, math.isqrt(n) + 1) if n % r == 0)
    cols = math.ceil(n / rows)
    if math.ceil(n / cols) != rows:
        valid = sorted({math.ceil(n / c) for c in range(1, n + 1)})
        raise TopologyError(
            f"grid rows={rows} leaves an empty row for {n} agents; use one of {valid}"
        )
    return rows, cols


def grid_edges(n: int, cfg: GridConfig) -> Edges:
    """Row-major grid: node k sits at (k // cols, k % cols), linked right and down."""
    _, cols = _grid_rows(n, cfg.rows)
    right = [(k, k + 1) for k in range(n - 1) if (k + 1) % cols != 0]
    down = [(k, k + cols) for k in range(n - cols)]
    return sorted(right + down)


def erdos_renyi_edges(n: int, cfg: ErdosRenyiConfig) -> Edges:
    """Each pair linked independently with probability ``p`` (numpy generator from ``seed``)."""
    rng = np.random.default_rng(cfg.seed)
    draws = rng.random((n, n))
    return [(i, j) for i in range(n) for j in range(i + 1, n) if draws[i, j] < cfg.p]


def disk_positions(n: int, seed: int) -> np.ndarray:
    """Uniform random node positions in the unit square, shape (n, 2)."""
    return np.random.default_rng(seed).random((n, 2))


def within_radius(positions: np.ndarray, radius: float) -> Edges:
    """Pairs of nodes at most ``radius`` apart; positions [n, D]."""
    pos = np.asarray(positions, dtype=np.float64)
    dist = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
    n = len(pos)
    return [(i, j) for i in range(n) for j in range(i + 1, n) if dist[i, j] <= radius]


def disk_edges(n: int, cfg: DiskConfig) -> Edges:
    """Nodes at seeded random positions, linked when ``||x_i - x_j|| <= radius``."""
    return within_radius(disk_positions(n, cfg.seed), cfg.radius)


def custom_edges(n: int, cfg: CustomConfig) -> Edges:
    """The configured edge list; its node count ``max id + 1`` must equal the number of agents."""
    edges = _as_pairs(cfg.edges or [])
    nodes = max((max(e) for e in edges), default=0) + 1
    if nodes != n:
        noun = "node" if nodes == 1 else "nodes"
        raise TopologyError(f"custom topology has {nodes} {noun} but agents={n}")
    return edges


TOPOLOGIES: dict[str, Callable[[int, TopologyConfig], Edges]] = {  # the static families
    "ring": ring_edges,
    "line": line_edges,
    "star": star_edges,
    "complete": complete_edges,
    "grid": grid_edges,
    "erdos_renyi": erdos_renyi_edges,
    "disk": disk_edges,
    "custom": custom_edges,
}


DYNAMIC_TOPOLOGIES = ("proximity",)
"""Graphs that change from round to round; ``comm.schedule.CommSchedule`` builds them."""


def _as_pairs(edges: Iterable) -> Edges:
    """Edges as a list of int pairs; raises TopologyError on anything that is not a pair."""
    pairs = []
    for e in edges:
        e = list(e)
        if len(e) != 2 or not all(isinstance(v, (int, np.integer)) for v in e):
            raise TopologyError(f"edge {e} is not a pair of integer node ids")
        pairs.append((int(e[0]), int(e[1])))
    return pairs


def components(n: int, edges: Iterable[tuple[int, int]]) -> list[list[int]]:
    """Connected components of the graph, each sorted, ordered by smallest node."""
    parent = list(range(n))

    def root(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for i, j in edges:
        parent[root(i)] = root(j)
    groups: dict[int, list[int]] = {}
    for a in range(n):
        groups.setdefault(root(a), []).append(a)
    return sorted(groups.values())


def _describe_components(comps: list[list[int]]) -> str:
    names = ["{" + ", ".join(map(str, c)) + "}" for c in comps]
    return ", ".join(names[:-1]) + " and " + names[-1]


def validate_graph(n: int, edges: Iterable, positions=None) -> Graph:
    """Checks an undirected edge list and returns the canonical :class:`Graph`.

    Duplicates (also ``(j, i)`` next to ``(i, j)``) are merged silently.

    Raises:
        TopologyError: n < 1, an edge that is not a pair, a self-loop, a node id outside
            ``0..n-1``, or a disconnected graph; the message names the offending item.
    """
    if n < 1:
        raise TopologyError(f"a communication graph needs at least one agent, got n={n}")
    canon = set()
    for i, j in _as_pairs(edges):
        for v in (i, j):
            if not 0 <= v < n:
                raise TopologyError(
                    f"edge ({i}, {j}) names node {v}, but valid node ids are 0..{n - 1}"
                )
        if i == j:
            raise TopologyError(f"edge ({i}, {j}) is a self-loop")
        canon.add((min(i, j), max(i, j)))
    comps = components(n, canon)
    if len(comps) > 1:
        raise TopologyError(f"graph is disconnected: components {_describe_components(comps)}")
    pos = None if positions is None else tuple((float(x), float(y)) for x, y in positions)
    return Graph(n=n, edges=tuple(sorted(canon)), positions=pos)


def _describe(cfg: TopologyConfig, n: int) -> str:
    """``<name> topology (agents=n, <its settings>)``: the family's own settings but edges."""
    settings = [f"{f.name}={getattr(cfg, f.name)}" for f in fields(cfg) if f.name not in SHARED]
    return f"{cfg.name} topology ({', '.join([f'agents={n}', *settings])})"


def build_graph(cfg: TopologyConfig, n_agents: int) -> Graph:
    """Builds the configured graph on ``n_agents`` nodes and validates it.

    Raises:
        TopologyError: the graph cannot be built or is invalid. Validation messages start with
            the topology and its parameters (e.g. the seed and p of a disconnected erdos_renyi).
    """
    if n_agents < 1:
        raise TopologyError(f"a communication graph needs at least one agent, got n={n_agents}")
    if cfg.name in DYNAMIC_TOPOLOGIES:
        raise TopologyError(f"topology {cfg.name!r} changes every round; use CommSchedule")
    edges = TOPOLOGIES[cfg.name](n_agents, cfg)
    pos = disk_positions(n_agents, cfg.seed) if cfg.name == "disk" else None
    try:
        return validate_graph(n_agents, edges, pos)
    except TopologyError as err:
        raise TopologyError(f"{_describe(cfg, n_agents)}: {err}") from None


def metropolis_weights(g: Graph) -> np.ndarray:
    """Metropolis mixing matrix, symmetric and doubly stochastic, shape (n, n).

    ``W_ij = 1 / (1 + max(deg_i, deg_j))`` for each edge, ``W_ii = 1 - Σ_j W_ij``, 0 elsewhere.
    """
    w = np.zeros((g.n, g.n))
    for i, j in g.edges:
        w[i, j] = w[j, i] = 1.0 / (1.0 + max(g.degree(i), g.degree(j)))
    w[np.diag_indices(g.n)] = 1.0 - w.sum(axis=1)
    return w


def uniform_weights(g: Graph) -> np.ndarray:
    """Max-degree mixing matrix, symmetric and doubly stochastic, shape (n, n).

    Every edge gets the same weight ``W_ij = 1 / (1 + d_max)`` with ``d_max = max_i deg_i``,
    and ``W_ii = 1 - deg_i / (1 + d_max)`` (at least ``1 / (1 + d_max)``), 0 elsewhere.
    """
    d_max = max((g.degree(i) for i in range(g.n)), default=0)
    w = np.zeros((g.n, g.n))
    for i, j in g.edges:
        w[i, j] = w[j, i] = 1.0 / (1.0 + d_max)
    w[np.diag_indices(g.n)] = 1.0 - w.sum(axis=1)
    return w


MIXING_WEIGHTS: dict[str, Callable[[Graph], np.ndarray]] = {
    "metropolis": metropolis_weights,
    "uniform": uniform_weights,
}
