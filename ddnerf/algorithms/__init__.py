"""Decentralised optimisers. One file each; ``ALGORITHMS`` maps config names to classes."""

from ddnerf.algorithms.base import Algorithm, Role, RoundStats
from ddnerf.algorithms.cadmm import CADMM, CADMMConfig
from ddnerf.algorithms.config import OPTIMIZERS, AlgorithmConfig
from ddnerf.algorithms.dsgd import DSGD, DSGDConfig
from ddnerf.algorithms.dsgt import DSGT, DSGTConfig
from ddnerf.algorithms.local import Centralized, Independent, LocalTraining

ALGORITHMS: dict[str, type[Algorithm]] = {
    "cadmm": CADMM,
    "dsgd": DSGD,
    "dsgt": DSGT,
    "centralized": Centralized,
    "independent": Independent,
}


def role_of(name: str) -> Role | None:
    """The role of the algorithm called ``name`` in ``ALGORITHMS`` (None for an unknown name)."""
    cls = ALGORITHMS.get(name)
    return None if cls is None else cls.role


__all__ = [
    "ALGORITHMS",
    "OPTIMIZERS",
    "Algorithm",
    "AlgorithmConfig",
    "CADMM",
    "CADMMConfig",
    "Centralized",
    "DSGD",
    "DSGDConfig",
    "DSGT",
    "DSGTConfig",
    "Independent",
    "LocalTraining",
    "Role",
    "RoundStats",
    "role_of",
]
