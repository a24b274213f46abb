"""Consensus ADMM (C-ADMM): the paper's Algorithm 1, eq. (6).

Round k of agent i with neighbours N_i:
  1. send Θ_i^k to N_i, receive Θ_j^k (N_i: the neighbours whose links are up; see ``CADMM``
     for links that are down and rounds without communication);
  2. dual:   p_i ← p_i + ρ Σ_j (Θ_i^k − Θ_j^k);
  3. primal: B optimiser steps on  L_i(Θ) + Θᵀ p_i + ρ Σ_j ||Θ − (Θ_i^k + Θ_j^k)/2||².
All agents start from the same Θ⁰ and p⁰ = 0. The consensus terms are added to the gradient
in closed form, so autograd only ever sees the data loss.

# Shapes: P flat parameters, K neighbours
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ddnerf.algorithms import robust
from ddnerf.algorithms.base import Algorithm
from ddnerf.algorithms.config import AlgorithmConfig, check_positive

PRIMALS = ("adam", "prox")
"""How C-ADMM's primal steps treat the consensus terms (``algorithm.primal``)."""


@dataclass
class CADMMConfig(AlgorithmConfig):
    """C-ADMM's settings (``algorithm=cadmm``).

    Attributes:
        rho: ρ, the penalty and dual step. The data loss is the batch mean of
            ``||Ĉ(r) − C(r)||²``, so ρ does not depend on the batch size; it does depend on the
            loss scale and the parameter count, so null takes the field kind's own value
            (``ModelConfig.RHO``: 1e-3 for the NeRF MLP, 1e-5 for the hash grid, 1e-2 for the
            SDF map), in the run's ``config.Resolved``.
        rho_growth: ρ is multiplied by this after every round (DiNNO uses 1.0003–1.0004).
        primal: how the primal steps treat the consensus terms, one of ``PRIMALS`` (module
            docstring): ``prox`` (the default: one persistent Adam on the data gradient, the
            consensus terms solved exactly in its metric; ``reset_optimizer`` does not apply)
            or ``adam`` (a fresh Adam on data and consensus gradients each round, as before
            but for ``momentum_warmup``, which applies to it too: set 0 for the old steps).
            Single runs (``python -m ddnerf.train +experiment=fast ... algorithm.primal=adam``
            against the default, fast field, 3 agents, seed 0; not a committed benchmark):
            lego 100×100 28.2 dB against 26.8, chair 32.1 against 30.5, the built-in scene
            28.0 against 27.1; ``benchmarks/results/validation.md`` has ``prox`` on every scene.
        momentum_warmup: as ``AlgorithmConfig``'s; 0.3 here, for the persistent Adam of
            ``primal=prox`` (``model=tiny``, 20 rounds, single runs: 16.0 dB against 12.8
            without it).
        robust: the defence against a neighbour that sends finite but wrong weights
            (``algorithms.robust``), one of ``robust.ROBUST_RULES``: ``none`` or ``drop``
            (``auto``, the recommended rule): from the first message, a neighbour that has
            moved from the team's Θ⁰ by over 3x as much or as little as oneself, or away from
            one's own direction, or by over 3x a different step since its last message, or
            whose direction turns away (0.02 below the cosine floor of its last 5 used
            messages), is down for the round and its link forgotten.
    """

    name: str = "cadmm"
    rho: float | None = None
    rho_growth: float = 1.0
    primal: str = "prox"
    momentum_warmup: float = 0.3
    robust: str = "none"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.primal not in PRIMALS:
            raise ValueError(
                f"algorithm.primal={self.primal!r} is unknown; valid: {', '.join(PRIMALS)}"
            )
        if self.rho is not None:
            check_positive("rho", self.rho)
        check_positive("rho_growth", self.rho_growth)
        robust.resolve(self.robust)  # an unknown rule: one line naming it


def dual_update(
    p: torch.Tensor, theta: torch.Tensor, neighbor_sum: torch.Tensor, degree: int, rho: float
) -> torch.Tensor:
    """``p_i ← p_i + ρ Σ_j (Θ_i − Θ_j) = p_i + ρ (|N_i| Θ_i − Σ_j Θ_j)``; returns a new [P]."""
    return p + rho * (degree * theta - neighbor_sum)


def penalty_grad(
    theta: torch.Tensor, p: torch.Tensor, anchors: torch.Tensor, degree: int, rho: float
) -> torch.Tensor:
    """∇ of ``Θᵀp + ρ Σ_j ||Θ − m_j||²`` = ``p + 2ρ (|N_i| Θ − Σ_j m_j)``."""
    return p + 2.0 * rho * (degree * theta - anchors)


def penalty_value(
    theta: torch.Tensor,
    p: torch.Tensor,
    anchors: torch.Tensor,
    anchor_sq: float,
    degree: int,
    rho: float,
) -> float:
    """``Θᵀp + ρ Σ_j ||Θ − m_j||² = Θᵀp + ρ (|N_i| ||Θ||² − 2 Θᵀ Σ_j m_j + Σ_j ||m_j||²)``."""
    quad = degree * theta.square().sum() - 2.0 * torch.dot(theta, anchors) + anchor_sq
    return float(torch.dot(theta, p) + rho * quad)


def prox_step(
    theta: torch.Tensor,
    step: torch.Tensor,
    metric: torch.Tensor,
    p: torch.Tensor,
    anchors: torch.Tensor,
    degree: int,
    rho: float,
) -> torch.Tensor:
    """One primal step with the consensus terms solved exactly; returns the new Θ [P].

    Minimises, per value, ``stepᵀ(Θ' − Θ) + ½ ||Θ' − Θ||²_metric + Θ'ᵀp + ρ Σ_j ||Θ' − m_j||²``
    (``step`` Adam's bias-corrected first moment of the data gradient, ``metric`` its
    ``(√v̂ + ε) / lr``): ``Θ' = (metric Θ − step − p + 2ρ Σ_j m_j) / (metric + 2ρ |N_i|)``.
    With no neighbour it is Adam's own step ``Θ − step / metric``; where the data gradient has
    been 0 (metric → 0) Θ' goes to the minimiser of the consensus terms alone.
    """
    return (metric * theta - step - p + 2.0 * rho * anchors) / (metric + 2.0 * rho * degree)


class Proximal:
    """The primal optimiser of ``primal=prox``: steps the flat parameters in place on the data
    gradient and solves C-ADMM's consensus terms exactly (``prox_step``).

    With Adam, ``step`` is its bias-corrected first moment and ``metric`` ``(√v̂ + ε) / lr``,
    moments kept over the whole run; with SGD, ``step`` is the gradient and ``metric`` 1 / lr
    (a proximal gradient step). ``terms()`` gives the round's ``(p_i, Σ_j m_j, |N_i|, ρ)``; with
    no neighbour (``|N_i| = 0``) the step is the optimiser's own. Has what the primal loop and
    the checkpoints use of a torch optimiser: ``param_groups[0]`` (``lr``, Adam's ``betas``),
    ``step``, ``state_dict`` and ``load_state_dict``.
    """

    def __init__(self, flat, lr: float, betas: tuple[float, float] | None, terms,
                 eps: float = 1e-8) -> None:
        self.flat, self.eps, self.terms = flat, eps, terms
        self.param_groups = [{"lr": lr} if betas is None else {"lr": lr, "betas": betas}]
        self.state = {"step": 0}
        if betas is not None:
            self.state["exp_avg"] = torch.zeros_like(flat.data)
            self.state["exp_avg_sq"] = torch.zeros_like(flat.data)

    @torch.no_grad()
    def step(self) -> None:
        group, state, grad = self.param_groups[0], self.state, self.flat.grad
        state["step"] += 1
        if "betas" in group:
            (b1, b2), t = group["betas"], state["step"]
            state["exp_avg"].lerp_(grad, 1.0 - b1)
            state["exp_avg_sq"].mul_(b2).addcmul_(grad, grad, value=1.0 - b2)
            step = state["exp_avg"] / (1.0 - b1**t)
            metric = ((state["exp_avg_sq"] / (1.0 - b2**t)).sqrt_() + self.eps) / group["lr"]
        else:
            step, metric = grad, torch.full_like(grad, 1.0 / group["lr"])
        p, anchors, degree, rho = self.terms()
        theta = self.flat.data
        if degree == 0:  # no link heard yet, or every link forgotten: the optimiser's own step
            theta.sub_(step / metric)
        else:
            theta.copy_(prox_step(theta, step, metric, p, anchors, degree, rho))

    def state_dict(self) -> dict:
        return {"state": dict(self.state), "group": dict(self.param_groups[0])}

    def load_state_dict(self, state: dict) -> None:
        self.state = dict(state["state"])
        self.param_groups[0].update(state["group"])


class CADMM(Algorithm):
    """C-ADMM on the flat parameter vector; the exchange is its only link to neighbours.

    The dual and the proximal centre are kept per link: ``p_i = Σ_j p_ij`` with
    ``p_ij ← p_ij + ρ (Θ_i^k − Θ_j^k)`` and centre ``m_ij = (Θ_i^k + Θ_j^k)/2``. With every
    link up this is exactly eq. (6). A round updates the links it heard from; a link that is down
    (``comm.drop_prob``, robots out of range) keeps its last ``p_ij`` and ``m_ij`` in the
    objective, frozen rather than forgotten. On the quadratic of the tests the alternatives fail:
    per-link terms summed over the links that are up only stall about 1 away from the optimum
    under drop_prob 0.5, and one node dual with the proximal term over the links that are up
    diverges once robots stay out of range for a few rounds (Θᵀp_i with nothing holding Θ). Between
    communication rounds (``comm.every``) nothing new is heard: the primal steps go on with the
    same subproblem. With ``comm.compress``, Θ_i^k and Θ_j^k of a link are the values as
    decoded at the other end; with ``comm.overlap``, they are those of round k − 1. With
    ``algorithm.robust``, each message is screened first (``ddnerf.algorithms.robust``): a
    refused message counts as a dropped link, but the link's terms are forgotten rather than
    frozen (frozen, a liar's last centre would go on pulling Θ_i towards it, a stale liar of its
    own), and a message used later starts the link afresh from p_ij = 0. Both ends of an honest
    link see the same numbers, so they forget alike and ``p_ij = −p_ji`` still holds.
    """

    Config = CADMMConfig
    state_fields = (
        "rho", "link_duals", "link_anchors", "dual", "degree", "anchors", "anchor_sq",
        "links_refused", "screen", "origin", "memory",
    )
    robust_settings = robust.RobustSettings()

    def __init__(self, *args, rho: float | None = None, **kwargs) -> None:
        """Takes ``Algorithm``'s arguments, and ``rho``, the ρ of the first round when the
        settings leave it null (``config.Resolved.rho``)."""
        super().__init__(*args, **kwargs)
        rho = self.cfg.rho if rho is None else rho
        if rho is None:
            raise ValueError("algorithm.rho is null: give CADMM the run's rho (config.Resolved)")
        self.rho = rho
        self.link_duals: dict[int, torch.Tensor] = {}
        self.link_anchors: dict[int, torch.Tensor] = {}
        self.dual = torch.zeros_like(self.flat.data)
        self.degree = 0
        self.anchors = torch.zeros_like(self.flat.data)
        self.anchor_sq = 0.0
        self.rule = robust.resolve(self.cfg.robust)
        self.origin = self.flat.data.detach().clone() if self.rule != "none" else None  # Θ⁰
        self.link_memory: dict[int, robust.LinkMemory] = {}
        self.layers = [
            span for span in map(self.flat.span, self.flat.params)
            if span[1] - span[0] >= robust.LAYER_MIN
        ]

    def communicate(self, k: int) -> None:
        received = self.heard(k, self.flat.data.detach().clone())
        if received is None:
            return
        used: dict[int, torch.Tensor] = {}
        for j, theta_j in received.items():
            # Θ_i as j decoded it: both ends build the link's dual from the same pair, so
            # p_ij = −p_ji holds under a lossy codec and one-round-old weights too
            theta_i = received.own[j]
            test = self._screen(j, theta_i, theta_j)
            if test is not None:  # a lie: the link is down this round, and forgotten
                self.links_refused.append((k, j, test))
                self.link_duals.pop(j, None)
                self.link_anchors.pop(j, None)
                continue
            p_ij = self.link_duals.get(j, torch.zeros_like(theta_i))
            self.link_duals[j] = dual_update(p_ij, theta_i, theta_j, 1, self.rho)
            self.link_anchors[j] = 0.5 * (theta_i + theta_j)
            used[j] = theta_j
        self.tell_local(received.round, used)
        self.degree = len(self.link_duals)
        if self.degree:
            self.dual = torch.stack(list(self.link_duals.values())).sum(0)
            self.anchors = torch.stack(list(self.link_anchors.values())).sum(0)
            self.anchor_sq = sum(float(m.square().sum()) for m in self.link_anchors.values())

    @property
    def memory(self) -> dict[int, dict]:
        """Each link's earlier pairs (``robust.LinkMemory``) as plain state, for checkpoints."""
        return {j: m.state() for j, m in self.link_memory.items()}

    @memory.setter
    def memory(self, state: dict[int, dict]) -> None:
        self.link_memory = {j: robust.LinkMemory.of_state(s) for j, s in state.items()}

    def _screen(self, j: int, theta_i: torch.Tensor, theta_j: torch.Tensor) -> str | None:
        """The test link j's message fails (``robust.verdict``), or None; keeps its pair."""
        if self.rule == "none":
            return None
        pair = robust.Pair(theta_i.detach().clone(), theta_j.detach().clone())
        memory = self.link_memory.setdefault(j, robust.LinkMemory())
        window = self.robust_settings.window
        numbers, cosine = robust.measure(self.origin, pair, memory, self.layers, window)
        test = robust.verdict(numbers, self.robust_settings)
        memory.remember(pair, cosine, test, window)
        if test is None:  # the closest the messages used came to each limit
            for name, value in numbers.items():
                if not math.isfinite(value):
                    continue
                worse = min if name == "direction" else max
                self.screen[name] = worse(self.screen.get(name, value), value)
        return test

    def _new_optimizer(self):
        if self.cfg.primal != "prox":
            return super()._new_optimizer()
        betas = tuple(self.cfg.betas) if self.cfg.optimizer == "adam" else None
        return Proximal(self.flat, self.optimizer_lr(), betas, self._terms)

    def _terms(self) -> tuple[torch.Tensor, torch.Tensor, int, float]:
        return self.dual, self.anchors, self.degree, self.rho

    @property
    def resets_optimizer(self) -> bool:
        return self.cfg.primal == "adam" and self.cfg.reset_optimizer

    def objective_grad(self) -> torch.Tensor:
        if self.cfg.primal == "adam" or not self.degree:  # adjust_grad added the terms
            return self.flat.grad
        return self.flat.grad + penalty_grad(
            self.flat.data, self.dual, self.anchors, self.degree, self.rho
        )

    def adjust_grad(self, grad: torch.Tensor) -> None:
        if self.degree and self.cfg.primal == "adam":
            grad.add_(penalty_grad(self.flat.data, self.dual, self.anchors, self.degree, self.rho))

    def extra_objective(self) -> float:
        if self.degree == 0:
            return 0.0
        return penalty_value(
            self.flat.data, self.dual, self.anchors, self.anchor_sq, self.degree, self.rho
        )

    def end_round(self, k: int) -> None:
        self.rho *= self.cfg.rho_growth
