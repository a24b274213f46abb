"""Decentralised optimisers. One file each; ``ALGORITHMS`` maps config names to classes."""

from ddnerf.algorithms.base import OPTIMIZERS, Algorithm, RoundStats
from ddnerf.algorithms.cadmm import CADMM, CADMMConfig
from ddnerf.algorithms.config import AlgorithmConfig
from ddnerf.algorithms.dsgd import DSGD, DSGDConfig
from ddnerf.algorithms.dsgt import DSGT, DSGTConfig
from ddnerf.algorithms.local import LocalTraining

ALGORITHMS: dict[str, type[Algorithm]] = {
    "cadmm": CADMM,
    "dsgd": DSGD,
    "dsgt": DSGT,
    "centralized": LocalTraining,
    "independent": LocalTraining,
}

__all__ = [
    "ALGORITHMS",
    "OPTIMIZERS",
    "Algorithm",
    "AlgorithmConfig",
    "CADMM",
    "CADMMConfig",
    "DSGD",
    "DSGDConfig",
    "DSGT",
    "DSGTConfig",
    "LocalTraining",
    "RoundStats",
]
