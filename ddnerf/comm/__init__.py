"""Process groups, communication graphs and the counted neighbour exchange."""

from ddnerf.comm.dist import DistInfo, init_from_env, init_group
from ddnerf.comm.exchange import (
    HEADER_BYTES,
    ByteLedger,
    Exchange,
    GlooExchange,
    LoopbackHub,
    PeerError,
    PeerLost,
    PeerTimeout,
)
from ddnerf.comm.topology import (
    MIXING_WEIGHTS,
    TOPOLOGIES,
    Graph,
    TopologyConfig,
    TopologyError,
    build_graph,
    metropolis_weights,
    uniform_weights,
    validate_graph,
)

__all__ = [
    "HEADER_BYTES",
    "MIXING_WEIGHTS",
    "TOPOLOGIES",
    "ByteLedger",
    "DistInfo",
    "Exchange",
    "GlooExchange",
    "Graph",
    "LoopbackHub",
    "PeerError",
    "PeerLost",
    "PeerTimeout",
    "TopologyConfig",
    "TopologyError",
    "build_graph",
    "init_from_env",
    "init_group",
    "metropolis_weights",
    "uniform_weights",
    "validate_graph",
]
