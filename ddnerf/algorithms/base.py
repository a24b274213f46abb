"""What every algorithm shares: B optimiser steps per round on the flat parameters.

An algorithm is built from the agent's model, a closure that returns the data loss on a fresh
ray batch, the agent's exchange (its only way to talk to neighbours) and the communication
schedule (which rounds talk, over which links). ``round(k)`` runs round k and returns the
numbers worth logging.

A new algorithm is one file with a subclass that overrides some of ``communicate`` (talk and
update its own state before the steps), ``adjust_grad`` (turn the data gradient into its step
direction), ``extra_objective`` and ``end_round``, plus one entry in ``ALGORITHMS``.

# Shapes: P flat parameters
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import torch
from torch import nn

from ddnerf.algorithms.config import OPTIMIZERS, AlgorithmConfig, momentum_beta1
from ddnerf.algorithms.flat import FlatParameters
from ddnerf.comm.codecs import wire_bytes
from ddnerf.comm.exchange import Exchange, Pending, Received
from ddnerf.comm.schedule import CommSchedule


class Role(enum.Enum):
    """What an algorithm makes of the team (``Algorithm.role``)."""

    TEAM = "team"
    """Agents that each hold their own views and exchange with their neighbours."""
    SERVER = "server"
    """One process, the team's server, holding every robot's views; it exchanges nothing."""
    ALONE = "alone"
    """Agents that each hold their own views and exchange nothing."""


class NonFiniteLoss(ArithmeticError):
    """The data loss or its gradient is not finite; the step was not taken.

    Attributes:
        step: The optimiser step (counted from the start of training) that failed.
        what: ``"loss"`` or ``"gradient"``.
    """

    def __init__(self, what: str, value: float, step: int) -> None:
        super().__init__(f"non-finite {what} ({value}) at optimiser step {step}")
        self.what, self.value, self.step = what, value, step


def clone_state(value: Any, into: Any = None) -> Any:
    """A deep copy of nested dicts, lists and tuples of tensors and numbers.

    With ``into``, an earlier copy of the same structure, tensors of matching shape and dtype
    are copied into its tensors instead of new ones (no allocation: cheap every round).
    """
    if isinstance(value, torch.Tensor):
        fits = isinstance(into, torch.Tensor) and into.shape == value.shape
        if fits and into.dtype == value.dtype:
            return into.copy_(value.detach())
        return value.detach().clone()
    if isinstance(value, dict):
        old = into if isinstance(into, dict) else {}
        return {k: clone_state(v, old.get(k)) for k, v in value.items()}
    if isinstance(value, list | tuple):
        old = into if isinstance(into, list | tuple) and len(into) == len(value) else ()
        return type(value)(clone_state(v, old[i] if old else None) for i, v in enumerate(value))
    return value


def to_device(value: Any, device: torch.device | str) -> Any:
    """Nested dicts, lists and tuples of tensors and numbers with every tensor on ``device``
    (a checkpoint read onto the CPU, restored into an agent on a GPU)."""
    if isinstance(value, torch.Tensor):
        return value.to(device)
    if isinstance(value, dict):
        return {k: to_device(v, device) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(to_device(v, device) for v in value)
    return value


LossFn = Callable[[], torch.Tensor]
"""Samples a fresh batch and returns the (differentiable) data loss L_i on it."""

def log_linear_lr(lr: float, lr_final: float, step: int, total_steps: int) -> float:
    """``lr_t = lr · (lr_final / lr)^(t / T)``: straight on a log scale from lr to lr_final."""
    frac = min(step / max(total_steps - 1, 1), 1.0)
    return lr * math.exp(frac * math.log(lr_final / lr))


@dataclass
class RoundStats:
    """What one round reports.

    ``loss`` is the data loss averaged over the round's B steps; ``objective`` adds the
    algorithm's own terms (C-ADMM's Θᵀp + ρ Σ_j ||Θ − m_j||²) evaluated after the last step.
    ``compute_s`` is the primal steps' time, ``wait_s`` the time blocked until a neighbour's
    message arrived, ``comm_s`` the rest of ``communicate`` (posting, encoding, decoding, the
    emulated link, the algorithm's own update). ``grad_norms``, when asked for, holds per
    watched layer the L2 norm of the data gradient (``"data"``) and of the direction the
    optimiser is given (``"objective"``: the gradient of the whole local objective for C-ADMM,
    ∇L_i for DSGD, the tracker for DSGT), each averaged over the round's steps.
    """

    loss: float
    objective: float
    compute_s: float
    comm_s: float
    wait_s: float
    bytes_sent: int
    bytes_received: int
    grad_norms: dict[str, dict[str, float]] | None = None


def layer_norms(grad: torch.Tensor, spans: dict[str, list[tuple[int, int]]]) -> dict[str, float]:
    """``||g[spans of layer]||₂`` for every named layer of the flat gradient [P]."""
    return {
        name: math.sqrt(sum(float(grad[a:b].square().sum()) for a, b in parts))
        for name, parts in spans.items()
    }


class LocalVariables(Protocol):
    """What ``Algorithm.local`` must offer: its own optimiser's two calls (and, optionally,
    ``heard(k, fields)``: the neighbours' weights used in round k, ``Algorithm.tell_local``)."""

    def zero_grad(self) -> None: ...

    def step(self) -> None: ...


class Algorithm:
    """B steps of the chosen optimiser per round; subclasses add the communication.

    Subclasses override ``communicate`` (exchange and update their own state before the steps)
    and ``adjust_grad`` (add the gradient of whatever they add to the data loss, or replace the
    direction altogether).

    Args:
        cfg: The algorithm's settings.
        model: The agent's field; its parameters become views of ``self.flat``.
        loss_fn: Returns the data loss on a fresh batch.
        exchange: The agent's end of the neighbour exchange.
        total_rounds: K, for the learning-rate schedule.
        schedule: Which rounds communicate over which links (default: every round, every link
            of the exchange's graph).
    """

    Config: type[AlgorithmConfig] = AlgorithmConfig
    """The schema of this algorithm's settings (the ``algorithm`` config group)."""
    role: ClassVar[Role] = Role.TEAM
    """What the algorithm makes of the team: which agents run and which views each holds."""
    communicates = True
    """False for algorithms that never talk (every role but ``Role.TEAM``)."""
    overlaps = True
    """Whether it can use its neighbours' one-round-old weights (``comm.overlap``)."""
    state_fields: tuple[str, ...] = ()
    """The subclass's own attributes that a checkpoint must hold to continue exactly."""

    def __init__(
        self,
        cfg: AlgorithmConfig,
        model: nn.Module,
        loss_fn: LossFn,
        exchange: Exchange,
        total_rounds: int,
        schedule: CommSchedule | None = None,
    ) -> None:
        self.cfg = cfg
        self.model = model
        self.loss_fn = loss_fn
        self.exchange = exchange
        self.schedule = schedule or CommSchedule(exchange.graph)
        self.flat = FlatParameters(model)
        self.total_steps = total_rounds * cfg.primal_steps
        self.step_count = 0
        self.optimizer = self._new_optimizer()
        self._pending: Pending | None = None  # messages travelling under comm.overlap
        self._watched: dict[str, list[tuple[int, int]]] = {}
        self._norm_sums: dict[str, dict[str, float]] | None = None
        self.links_refused: list[tuple[int, int, str]] = []
        """Messages a defence judged lies (C-ADMM's ``algorithm.robust``), as (round,
        neighbour, the test it failed)."""
        self.screen: dict[str, float] = {}
        """The defence's worst number per test among the messages it used (its margins)."""
        self.local: LocalVariables | None = None
        """Variables of this agent alone, stepped with Θ in every primal step and never sent
        (the task's pose refinement, ``tasks.refine``); their gradients come from the same
        loss."""

    def watch(self, layers: dict[str, list[nn.Parameter]]) -> None:
        """Layers whose gradient norms ``round(k, grad_norms=True)`` reports."""
        self._watched = {name: [self.flat.span(p) for p in ps] for name, ps in layers.items()}

    @property
    def message_numel(self) -> int:
        """Values of one message to one neighbour: the flat parameters."""
        return self.flat.numel

    @property
    def message_bytes(self) -> int:
        """Bytes of one message to one neighbour as sent (``comm.compress``), header included;
        with ``comm.entropy`` or ``comm.trigger``, the most one message can take."""
        if not self.communicates:
            return 0
        comm = self.exchange.comm
        if not comm.encoded:
            payload = self.message_numel * self.flat.data.element_size()
        else:
            payload = wire_bytes(self.exchange.codec, self.message_numel)
        return payload + self.exchange.header_bytes

    def state_dict(self, into: dict[str, Any] | None = None) -> dict[str, Any]:
        """Everything needed to continue exactly from here: Θ, the step count, the optimiser's
        state and ``state_fields``; copies, not views of the live tensors (written into the
        tensors of ``into``, an earlier result, where they fit)."""
        state = {
            "params": self.flat.data,
            "step_count": self.step_count,
            "optimizer": self.optimizer.state_dict(),
        }
        state.update({name: getattr(self, name) for name in self.state_fields})
        return clone_state(state, into)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores what ``state_dict`` returned (of an algorithm built the same way)."""
        params = state["params"]
        if params.shape != self.flat.data.shape or params.dtype != self.flat.data.dtype:
            raise ValueError(
                f"the state holds {params.numel()} {params.dtype} parameters; this model has "
                f"{self.flat.numel} {self.flat.data.dtype}"
            )
        with torch.no_grad():
            self.flat.data.copy_(params)
        self.step_count = int(state["step_count"])
        self.optimizer = self._new_optimizer()
        self.optimizer.load_state_dict(clone_state(state["optimizer"]))
        for name in self.state_fields:  # on the parameters' device, whatever the file's
            setattr(self, name, to_device(clone_state(state[name]), self.flat.data.device))

    @property
    def resets_optimizer(self) -> bool:
        """Whether every round starts with a fresh optimiser (``algorithm.reset_optimizer``)."""
        return self.cfg.reset_optimizer

    def optimizer_lr(self) -> float:
        """The learning rate of the next step."""
        return log_linear_lr(self.cfg.lr, self.cfg.lr_final, self.step_count, self.total_steps)

    def _new_optimizer(self) -> torch.optim.Optimizer:
        options = {"betas": tuple(self.cfg.betas)} if self.cfg.optimizer == "adam" else {}
        return OPTIMIZERS[self.cfg.optimizer](self.flat.params, lr=self.optimizer_lr(), **options)

    def heard(self, k: int, buf: torch.Tensor) -> Received | None:
        """Sends ``buf`` [P] to the peers whose links are up in round k; returns what they sent.

        Returns ``{rank: tensor}`` (empty when every link is down), valid until the next call,
        with ``.own`` (``buf`` as each peer decodes it) and ``.round``; or None when nothing new
        is heard: round k does not communicate (``comm.every``). Under ``comm.overlap`` the
        call returns what the peers sent in the round before (None in round 0) and leaves this
        round's messages travelling while the primal steps run.
        """
        rank, schedule = self.exchange.rank, self.schedule
        if not schedule.comm.overlap:
            if not schedule.communicates(k):
                return None
            return self.exchange.exchange(buf, k, schedule.peers(k, rank))
        got = self.finish_pending()
        if schedule.communicates(k):  # buf must not change while it travels
            self._pending = self.exchange.start(buf.detach().clone(), k, schedule.peers(k, rank))
        return got

    def finish_pending(self) -> Received | None:
        """Waits for the messages still travelling (``comm.overlap``) and returns them."""
        pending, self._pending = self._pending, None
        return None if pending is None else self.exchange.finish(pending)

    def communicate(self, k: int) -> None:
        """Exchange with neighbours and update algorithm state for round k (default: nothing)."""

    def tell_local(self, k: int, used: dict[int, torch.Tensor]) -> None:
        """Hands the neighbours' weights used in round k ({rank: Θ_j [P]}, as decoded) to the
        agent's own variables, where they take them (a robot registering its frame against its
        neighbours' maps, ``tasks.register``). Nothing is sent."""
        heard = getattr(self.local, "heard", None)
        if heard is not None and used:
            heard(k, used)

    def adjust_grad(self, grad: torch.Tensor) -> None:
        """Turns the data gradient [P] into the step direction, in place (default: as is)."""

    def extra_objective(self) -> float:
        """Value of the non-data part of the objective at the current Θ (default: 0)."""
        return 0.0

    def end_round(self, k: int) -> None:
        """Hook after the primal steps of round k (e.g. ρ growth)."""

    def round(self, k: int, grad_norms: bool = False) -> RoundStats:
        """Runs round k; with ``grad_norms``, also measures the watched layers' gradients."""
        ledger = self.exchange.ledger
        sent0, recv0, wait0 = ledger.sent, ledger.received, ledger.wait_s
        self._norm_sums = {"data": {}, "objective": {}} if grad_norms and self._watched else None
        t0 = time.perf_counter()
        self.communicate(k)
        t1 = time.perf_counter()
        if self.resets_optimizer:
            self.optimizer = self._new_optimizer()
        total = 0.0
        for _ in range(self.cfg.primal_steps):
            total += self._step()
        objective = total / self.cfg.primal_steps + self.extra_objective()
        self.end_round(k)
        t2 = time.perf_counter()
        norms = None
        if self._norm_sums is not None:
            steps = self.cfg.primal_steps
            sums = self._norm_sums
            norms = {kind: {n: v / steps for n, v in d.items()} for kind, d in sums.items()}
            self._norm_sums = None
        return RoundStats(
            loss=total / self.cfg.primal_steps,
            objective=objective,
            compute_s=t2 - t1,
            comm_s=t1 - t0 - (ledger.wait_s - wait0),
            wait_s=ledger.wait_s - wait0,
            bytes_sent=ledger.sent - sent0,
            bytes_received=ledger.received - recv0,
            grad_norms=norms,
        )

    def _step(self) -> float:
        lr = self.optimizer_lr()
        for group in self.optimizer.param_groups:
            group["lr"] = lr
            if "betas" in group:
                beta1, beta2 = self.cfg.betas
                warmup = self.cfg.momentum_warmup
                group["betas"] = (
                    momentum_beta1(beta1, warmup, self.step_count, self.total_steps), beta2
                )
        self.flat.zero_grad()
        if self.local is not None:
            self.local.zero_grad()
        loss = self.loss_fn()
        value = float(loss.detach())
        if not math.isfinite(value):
            raise NonFiniteLoss("loss", value, self.step_count)
        if loss.requires_grad:  # a batch can miss every occupied cell: then only penalties act
            loss.backward()
        if not bool(torch.isfinite(self.flat.grad).all()):
            bad = int((~torch.isfinite(self.flat.grad)).sum())
            raise NonFiniteLoss("gradient", float(bad), self.step_count)
        self._add_norms("data")
        self.adjust_grad(self.flat.grad)
        self._add_norms("objective")
        self.optimizer.step()
        if self.local is not None:
            self.local.step()
        self.step_count += 1
        return value

    def objective_grad(self) -> torch.Tensor:
        """The gradient [P] of the whole objective at Θ, for the gradient-norm diagnostics
        (default: the step direction, as ``adjust_grad`` left it)."""
        return self.flat.grad

    def _add_norms(self, kind: str) -> None:
        if self._norm_sums is None:
            return
        sums = self._norm_sums[kind]
        grad = self.flat.grad if kind == "data" else self.objective_grad()
        for name, value in layer_norms(grad, self._watched).items():
            sums[name] = sums.get(name, 0.0) + value
