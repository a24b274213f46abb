"""Process groups, communication graphs and the counted neighbour exchange.

Bytes cross between agents in one place, :class:`Exchange` (``exchange.py``), with two
implementations: ``gloo.py`` (processes) and ``loopback.py`` (threads, for tests). What a
message is: ``message.py``; what it goes through: ``codecs/``; its signature: ``auth.py``; how
a neighbour fails: ``errors.py``; what was sent: ``ledger.py``. The process group itself:
``dist.py`` (set-up, bookkeeping collectives), ``checkin.py`` (check-ins, stop notices, the key
check), ``rendezvous.py`` (agreeing through a store). Who talks to whom and when:
``topology.py``, ``schedule.py``.
"""

from ddnerf.comm.dist import DistInfo, init_from_env, init_group
from ddnerf.comm.errors import PeerError, PeerLost, PeerRefused, PeerTimeout
from ddnerf.comm.exchange import Exchange
from ddnerf.comm.gloo import GlooExchange
from ddnerf.comm.ledger import ByteLedger
from ddnerf.comm.loopback import LoopbackHub
from ddnerf.comm.message import HEADER_BYTES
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
    "PeerRefused",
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
