"""ddnerf: a team of robots learns one NeRF with consensus ADMM, sharing weights, never images."""

__version__ = "0.1.0"
