"""Fault injection: make one agent crash, stall, send garbage, lie or diverge, on purpose.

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

import math
import os
import signal
import time
from dataclasses import dataclass, field

import torch

GARBAGE = ("nan", "size", "dtype")
BYZANTINE = ("scale", "random", "stale", "sign")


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
        byzantine: from ``byzantine_round`` on, every message it sends is a finite lie of the
            right size (``byzantine_message``): ``scale`` (Θ times ``byzantine_factor``),
            ``random`` (noise of Θ's norm), ``stale`` (the Θ of ``byzantine_round``, replayed)
            or ``sign`` (every change since ``byzantine_round`` reversed). Null: none. Acts on
            the buffer as sent, so use it with ``comm.compress=none``.
        byzantine_round: the first round it lies in (it lies in every round after, too).
        byzantine_factor: the factor of ``scale``.
        also_lying: more agents that lie like ``rank`` (``byzantine`` only; e.g. two liars on a
            ring).
    """

    rank: int = 0
    kill_round: int | None = None
    stall_round: int | None = None
    stall_s: float = 3600.0
    garbage_round: int | None = None
    garbage: str = "nan"
    nan_loss_round: int | None = None
    byzantine: str | None = None
    byzantine_round: int | None = None
    byzantine_factor: float = 10.0
    also_lying: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.rank < 0:
            raise ValueError(f"fault.rank={self.rank} must be >= 0")
        rounds = ("kill_round", "stall_round", "garbage_round", "nan_loss_round", "byzantine_round")
        for name in rounds:
            value = getattr(self, name)
            if value is not None and value < 0:
                raise ValueError(f"fault.{name}={value} must be >= 0 or null")
        if self.garbage not in GARBAGE:
            raise ValueError(f"fault.garbage={self.garbage!r} is unknown; valid: {list(GARBAGE)}")
        if not 0 < self.stall_s < 1e9:
            raise ValueError(f"fault.stall_s={self.stall_s} must be a finite number > 0")
        if self.byzantine is not None and self.byzantine not in BYZANTINE:
            raise ValueError(
                f"fault.byzantine={self.byzantine!r} is unknown; valid: {list(BYZANTINE)} or null"
            )
        if (self.byzantine is None) != (self.byzantine_round is None):
            raise ValueError(
                f"fault.byzantine={self.byzantine!r} and fault.byzantine_round="
                f"{self.byzantine_round!r}: set both or neither"
            )
        if any(r < 0 for r in self.also_lying) or (self.also_lying and self.byzantine is None):
            raise ValueError(
                f"fault.also_lying={list(self.also_lying)}: ranks >= 0, with fault.byzantine set"
            )
        if not (math.isfinite(self.byzantine_factor) and self.byzantine_factor != 1.0):
            raise ValueError(
                f"fault.byzantine_factor={self.byzantine_factor} must be a finite number other "
                "than 1"
            )

    @property
    def any(self) -> bool:
        """Whether some fault is configured."""
        rounds = (self.kill_round, self.stall_round, self.garbage_round, self.nan_loss_round)
        return any(r is not None for r in (*rounds, self.byzantine_round))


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


def byzantine_message(
    kind: str,
    theta: torch.Tensor,
    reference: torch.Tensor,
    factor: float,
    gen: torch.Generator,
) -> torch.Tensor:
    """A finite lie in place of ``theta`` [P] (a new tensor); ``reference`` is the Θ the agent
    sent in the first round it lied (Θ_r).

    - ``scale``: ``factor · Θ``;
    - ``random``: ``g · ||Θ|| / ||g||`` with g ~ N(0, I) drawn from ``gen``;
    - ``stale``: ``Θ_r``, whatever Θ has become since;
    - ``sign``: ``Θ_r − (Θ − Θ_r) = 2 Θ_r − Θ``, every change since round r reversed.
    """
    if kind == "scale":
        return theta * factor
    if kind == "random":
        g = torch.randn(theta.shape, generator=gen, dtype=theta.dtype)
        return g * (theta.norm() / g.norm().clamp_min(1e-30))
    if kind == "stale":
        return reference.clone()
    return 2.0 * reference - theta


class Faults:
    """The faults of one agent: inert until ``arm``, and for every agent but ``cfg.rank``.

    The agent calls ``at_round_start(k)`` before each round and routes its loss through
    ``loss(value)``; ``outgoing`` is installed as the exchange's outgoing hook.
    """

    def __init__(self, cfg: FaultConfig, rank: int) -> None:
        self.cfg = cfg
        self.rank = rank
        self.active = False
        self.lying = False  # one of the agents that lie (fault.rank, fault.also_lying)
        self.round = 0
        self._reference: torch.Tensor | None = None  # Θ of the first round it lied in

    def arm(self, resumed: bool) -> None:
        """Activates the faults of the chosen agent, in a run's first attempt only."""
        first = self.cfg.any and first_attempt(resumed)
        self.active = self.rank == self.cfg.rank and first
        self.lying = first and (self.active or self.rank in self.cfg.also_lying)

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
        """What is sent to ``peer``: garbage in the chosen round, lies from the Byzantine round."""
        if self.active and round == self.cfg.garbage_round:
            return corrupt(buf, self.cfg.garbage)
        cfg = self.cfg
        lying = cfg.byzantine is not None and round >= cfg.byzantine_round
        if self.lying and lying and buf.is_floating_point():
            if self._reference is None:
                self._reference = buf.detach().clone()
            gen = torch.Generator().manual_seed(1_000_003 * round + 7919 * self.rank + peer)
            return byzantine_message(cfg.byzantine, buf, self._reference, cfg.byzantine_factor, gen)
        return buf
