"""When agents talk and over which links: communication frequency, dropped links, moving robots.

Every agent evaluates the same pure functions of (seed, round), so both ends of a link always
agree whether it is up, without a single extra message, and no exchange can deadlock waiting
for a neighbour that decided otherwise.

Agents exchange only in communication rounds (``k % every == 0``); the graph a round reports
(``graph(k)``, for logs and metrics) is that of its communication round ``source_round(k)``.
What an algorithm does in between is its own: C-ADMM keeps the subproblem built from the last
weights it received, DSGD and DSGT take local steps.

# Shapes: n agents, T trajectory points, D position dimensions
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ddnerf.comm.codecs import CodecSpec
from ddnerf.comm.topology import (
    Graph,
    TopologyConfig,
    build_graph,
    complete_edges,
    components,
    within_radius,
)


@dataclass
class CommConfig(CodecSpec):
    """How often agents talk, how reliable their links are and what their messages go through
    (the ``comm`` config group): the codec's settings (``compress``, ``topk_fraction``,
    ``int8_chunk``, ``int_levels``, ``entropy``, ``zstd_level``, ``trigger``,
    ``trigger_threshold``) are those of :class:`~ddnerf.comm.codecs.CodecSpec`, documented there.

    Attributes:
        every: c, agents exchange only in rounds k with ``k % c == 0`` (the paper's 100 / 50 /
            25 % communication frequencies are c = 1 / 2 / 4). In between, C-ADMM keeps using
            the last weights it received and DSGD/DSGT take local steps.
        drop_prob: p in [0, 1), the probability that a link is down in a communication round,
            drawn independently per link and round from the run's seed (both ends agree). An agent
            uses only the neighbours it heard from.
        timeout_s: how long an agent waits for a neighbour's message, or for the other agents
            at a round's bookkeeping, before it stops with a message naming the agent that
            stalled (seconds).
        bandwidth_mbps: emulate a link of this many Mbit/s: each message arrives
            ``8 bytes / (bandwidth_mbps · 10⁶) + latency_ms / 10³`` seconds after it was posted
            (0: no emulation). For showing the effect of a robot's radio on one machine.
        latency_ms: the emulated link's latency per message (ms; 0: none).
        overlap: send this round's weights while the primal steps run, and use the neighbours'
            weights of the round before (one round old). Hides the link behind the compute;
            for cadmm and dsgd (DSGT's tracking needs this round's values).
        secret_file: a file holding the team's shared key (at least 16 bytes, e.g. from
            ``openssl rand -hex 32``); every agent must hold the same one. Every message and
            every entry in the group's store then carries an HMAC-SHA256 tag, and a process
            without the key is refused (``ddnerf.comm.auth``, docs/security.md). null: the
            ``DDNERF_SECRET_FILE`` environment variable, or no key. The path is recorded with
            the run's config; the key itself never is.
    """

    every: int = 1
    drop_prob: float = 0.0
    timeout_s: float = 120.0
    bandwidth_mbps: float = 0.0
    latency_ms: float = 0.0
    overlap: bool = False
    secret_file: str | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.every < 1:
            raise ValueError(f"comm.every={self.every} must be >= 1")
        if not 0.0 <= self.drop_prob < 1.0:
            raise ValueError(f"comm.drop_prob={self.drop_prob} must be in [0, 1)")
        if not 0 < self.timeout_s < 1e9:
            raise ValueError(f"comm.timeout_s={self.timeout_s} must be a finite number > 0")
        for name in ("bandwidth_mbps", "latency_ms"):
            value = getattr(self, name)
            if not 0.0 <= value < 1e12:
                raise ValueError(f"comm.{name}={value} must be a finite number >= 0")
        if self.secret_file is not None and not str(self.secret_file).strip():
            raise ValueError(f"comm.secret_file={self.secret_file!r} must be a path or null")


def link_up(seed: int, round: int, i: int, j: int, drop_prob: float) -> bool:
    """Whether link {i, j} is up in ``round``: a uniform draw from (seed, round, min, max) >= p.

    Symmetric in i and j, and the same in every process, so both ends agree.
    """
    if drop_prob <= 0.0:
        return True
    a, b = min(i, j), max(i, j)
    draw = np.random.default_rng([seed, round, a, b]).random()
    return bool(draw >= drop_prob)


def trajectory_position(trajectory: np.ndarray, round: int, period: int) -> np.ndarray:
    """Where a robot is at ``round``, moving along its camera path [T, D] and back.

    The robot goes from the first to the last camera centre in ``period / 2`` rounds and back in
    the next ``period / 2`` (a ping-pong, so it never jumps), linearly between centres:
    ``u = 1 − |2 s − 1|`` with ``s = (round mod period) / period``, position at path
    parameter ``u (T − 1)``.
    """
    traj = np.asarray(trajectory, dtype=np.float64)
    if len(traj) == 1:
        return traj[0]
    s = (round % period) / period
    t = (1.0 - abs(2.0 * s - 1.0)) * (len(traj) - 1)
    lo = min(int(np.floor(t)), len(traj) - 2)
    frac = t - lo
    return (1.0 - frac) * traj[lo] + frac * traj[lo + 1]


@dataclass
class Robots:
    """Robots moving along their camera trajectories (``topology=proximity``).

    Attributes:
        trajectories: each agent's camera centres in capture order, [T_i, D].
        radius: radio range; robots at most this far apart are linked.
        period: rounds to go along a trajectory and back (see ``trajectory_position``).
    """

    trajectories: list[np.ndarray]
    radius: float
    period: int

    def positions(self, round: int) -> np.ndarray:
        """Every robot's position at ``round``, [n, D]."""
        return np.stack([trajectory_position(t, round, self.period) for t in self.trajectories])

    def edges(self, round: int) -> list[tuple[int, int]]:
        """The pairs within radio range at ``round``."""
        return within_radius(self.positions(round), self.radius)


class CommSchedule:
    """The graph of links that are up in each round, identical on every agent.

    Args:
        graph: The fixed communication graph, or (with ``robots``) every link that can ever be up.
        comm: Frequency and drop probability.
        seed: The run's seed; the drop schedule is drawn from it.
        robots: For moving robots: the graph of round k is the pairs within range at round k.
    """

    def __init__(
        self,
        graph: Graph,
        comm: CommConfig | None = None,
        seed: int = 0,
        robots: Robots | None = None,
    ) -> None:
        self.potential = graph
        self.comm = comm or CommConfig()
        self.seed = seed
        self.robots = robots
        if robots is not None and len(robots.trajectories) != graph.n:
            raise ValueError(
                f"{len(robots.trajectories)} trajectories for a graph of {graph.n} agents"
            )
        self._graphs: dict[int, Graph] = {}  # a few recent rounds: every call site asks again

    @property
    def n(self) -> int:
        return self.potential.n

    def communicates(self, round: int) -> bool:
        """Whether round ``round`` exchanges (every c-th round, starting with round 0)."""
        return bool(self.potential.edges) and round % self.comm.every == 0

    def source_round(self, round: int) -> int:
        """The communication round whose values round ``round`` uses."""
        return round - round % self.comm.every

    def _links(self, round: int) -> list[tuple[int, int]]:
        """The links that would be up in ``round`` if nothing dropped."""
        return self.robots.edges(round) if self.robots else list(self.potential.edges)

    def graph(self, round: int) -> Graph:
        """The links up in ``source_round(round)``: the topology's (or the robots') links minus
        the dropped ones. May be disconnected."""
        k = self.source_round(round)
        if k not in self._graphs:
            if len(self._graphs) > 8:
                self._graphs.clear()
            up = [e for e in self._links(k) if link_up(self.seed, k, *e, self.comm.drop_prob)]
            self._graphs[k] = Graph(self.n, tuple(up))
        return self._graphs[k]

    def peers(self, round: int, rank: int) -> list[int]:
        """The neighbours ``rank`` exchanges with (or last exchanged with) in ``round``."""
        return self.graph(round).neighbors(rank)

    def links_dropped(self, round: int) -> int:
        """Links of the round's underlying graph that the drop schedule took down."""
        return len(self._links(self.source_round(round))) - len(self.graph(round).edges)

    def components(self, round: int) -> list[list[int]]:
        """Connected components of the round's graph (one component: connected)."""
        return components(self.n, self.graph(round).edges)

    def connectivity_change(self, round: int) -> tuple[bool, str] | None:
        """``(is_split, line)`` in the rounds where the graph falls apart or is whole again
        (None otherwise): a run's log says so once, not every round."""
        if not self.communicates(round):
            return None
        parts = self.components(round)
        before = None if round == 0 else len(self.components(round - 1))
        if len(parts) > 1 and before != len(parts):
            groups = " ".join("{" + ", ".join(map(str, c)) + "}" for c in parts)
            return True, (
                f"round {round}: the communication graph is disconnected: {groups}; agents go "
                "on with the neighbours they can reach"
            )
        if len(parts) == 1 and before not in (None, 1):
            return False, f"round {round}: the communication graph is connected again"
        return None

    def edges_used(self, rounds: int) -> list[list[int]]:
        """The graph's edges; for moving robots, every link that was up in some round."""
        if self.robots is None:
            return self.potential.edge_list()
        up = {e for k in range(rounds) if self.communicates(k) for e in self.graph(k).edges}
        return [list(e) for e in sorted(up)]


def build_schedule(
    topology: TopologyConfig,
    comm: CommConfig,
    n_agents: int,
    seed: int,
    trajectories: list[np.ndarray],
    communicates: bool = True,
) -> CommSchedule:
    """The schedule of a run: the configured graph, or moving robots for ``proximity``, or no
    links at all for algorithms that never communicate.

    Args:
        trajectories: each agent's camera centres in capture order, [T_i, 3] (proximity only).

    Raises:
        TopologyError: the configured static graph is invalid.
    """
    if not communicates:
        return CommSchedule(Graph(n_agents, ()), comm, seed)
    if topology.name == "proximity":
        robots = Robots(list(trajectories), topology.radius, topology.period)
        everyone = Graph(n_agents, tuple(complete_edges(n_agents, topology)))
        return CommSchedule(everyone, comm, seed, robots)
    return CommSchedule(build_graph(topology, n_agents), comm, seed)
