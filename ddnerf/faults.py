"""Fault injection: make one agent crash, stall, send garbage or diverge, on purpose.

Robots crash, links stall and neighbours send garbage; ddnerf's answers to each (checkpoints
and restart, ``comm.timeout_s``, rejected messages, the non-finite-loss stop) are only as good
as the tests that provoke them. The ``fault`` config block makes one agent misbehave at a
chosen round, so that tests and ``benchmarks/reliability.py`` inject real faults through the
normal entry point:

    torchrun --nproc_per_node 3 --max-restarts 1 -m ddnerf.train fault.kill_round=40 ...

A fault fires only in the first attempt of a run: a run resumed from a checkpoint (or restarted
by torchrun) goes on without it, as a robot that was rebooted would.
"""

from __future__ import annotations

import os
import signal
import time
from dataclasses import dataclass

import torch

GARBAGE = ("nan", "size", "dtype")


@dataclass
class FaultConfig:
    """One agent's injected fault (the ``fault`` config block; all off by default).

    Attributes:
        rank: the agent that misbehaves.
        kill_round: it SIGKILLs itself at the start of this round.
        stall_round: it stops answering for ``stall_s`` seconds at the start of this round.
        stall_s: how long the stall lasts.
        garbage_round: in this round it sends its neighbours ``garbage``: ``nan`` (every value
            NaN), ``size`` (two values too many) or ``dtype`` (float64 instead of float32).
        garbage: what it sends.
        nan_loss_round: its data loss is NaN in this round.
    """

    rank: int = 0
    kill_round: int | None = None
    stall_round: int | None = None
    stall_s: float = 3600.0
    garbage_round: int | None = None
    garbage: str = "nan"
    nan_loss_round: int | None = None

    def __post_init__(self) -> None:
        if self.rank < 0:
            raise ValueError(f"fault.rank={self.rank} must be >= 0")
        for name in ("kill_round", "stall_round", "garbage_round", "nan_loss_round"):
            value = getattr(self, name)
            if value is not None and value < 0:
                raise ValueError(f"fault.{name}={value} must be >= 0 or null")
        if self.garbage not in GARBAGE:
            raise ValueError(f"fault.garbage={self.garbage!r} is unknown; valid: {list(GARBAGE)}")
        if not 0 < self.stall_s < 1e9:
            raise ValueError(f"fault.stall_s={self.stall_s} must be a finite number > 0")

    @property
    def any(self) -> bool:
        """Whether some fault is configured."""
        rounds = (self.kill_round, self.stall_round, self.garbage_round, self.nan_loss_round)
        return any(r is not None for r in rounds)


def first_attempt(resumed: bool) -> bool:
    """True unless the run resumed from a checkpoint or torchrun restarted it."""
    return not resumed and os.environ.get("TORCHELASTIC_RESTART_COUNT", "0") == "0"


def corrupt(buf: torch.Tensor, garbage: str) -> torch.Tensor:
    """``buf`` turned into the chosen kind of garbage (a new tensor). ``nan`` on a compressed
    (byte) buffer sets every byte to 0xFF: NaN scales and values, indices out of range."""
    if garbage == "nan":
        return torch.full_like(buf, float("nan") if buf.is_floating_point() else 255)
    if garbage == "size":
        return torch.cat([buf, buf[:2]])
    return buf.to(torch.float64 if buf.dtype != torch.float64 else torch.float32)


class Faults:
    """The faults of one agent: inert until ``arm``, and for every agent but ``cfg.rank``.

    The agent calls ``at_round_start(k)`` before each round and routes its loss through
    ``loss(value)``; ``outgoing`` is installed as the exchange's outgoing hook.
    """

    def __init__(self, cfg: FaultConfig, rank: int) -> None:
        self.cfg = cfg
        self.rank = rank
        self.active = False
        self.round = 0

    def arm(self, resumed: bool) -> None:
        """Activates the faults of the chosen agent, in a run's first attempt only."""
        self.active = self.rank == self.cfg.rank and self.cfg.any and first_attempt(resumed)

    def at_round_start(self, k: int) -> None:
        """Kill or stall this process if round k is the chosen one."""
        self.round = k
        if not self.active:
            return
        if k == self.cfg.kill_round:
            os.kill(os.getpid(), signal.SIGKILL)
        if k == self.cfg.stall_round:
            time.sleep(self.cfg.stall_s)

    def loss(self, value: torch.Tensor) -> torch.Tensor:
        """The data loss, NaN in the chosen round."""
        if self.active and self.round == self.cfg.nan_loss_round:
            return value * float("nan")
        return value

    def outgoing(self, round: int, peer: int, buf: torch.Tensor) -> torch.Tensor:
        """What is sent to ``peer``: garbage in the chosen round."""
        if self.active and round == self.cfg.garbage_round:
            return corrupt(buf, self.cfg.garbage)
        return buf
