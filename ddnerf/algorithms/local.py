"""Training alone: ``centralized`` (one agent, every view) and ``independent`` (no communication).

Both are plain B-steps-per-round optimisation with no exchange; they differ only in which views
the agent holds, which the training driver decides. They bracket C-ADMM: centralized is the upper
bound it should approach, independent the lower bound it must beat.
"""

from __future__ import annotations

from ddnerf.algorithms.base import Algorithm


class LocalTraining(Algorithm):
    """Minimises the agent's own data loss; never calls the exchange."""

    communicates = False
