"""Defences against a neighbour that lies: finite, well-formed weights that are wrong.

The exchange rejects what is malformed (NaN, wrong size, forged tags); a compromised or faulty
robot can still send finite weights of the right size (``fault.byzantine``). C-ADMM would
average them in: the link's dual ``p_ij ← p_ij + ρ (Θ_i − Θ_j)`` and proximal centre
``m_ij = (Θ_i + Θ_j)/2`` follow whatever Θ_j says. A rule here judges each link's message
before C-ADMM uses it (``algorithm.robust``):

- ``drop``: the link's consensus distance ``d_ij^k = ||Θ_j^k − Θ_i^k||`` is judged against the
  distances this link had in the last ``window`` rounds its message was used (its history
  ``H_ij``) by two tests. A jump: ``d_ij^k > τ · median(H_ij)``, which catches a blatant lie at
  once. A rise above the peak: ``d_ij^k > max(H_ij)``, armed once the link is past its peak
  (the largest distance of ``H_ij`` is older than its last ``settle`` entries). Between honest
  agents the distances grow while the agents leave the common Θ⁰, then C-ADMM contracts them;
  a link that climbs back above its recent peak is moving away from the consensus, which is
  what a lie that moves a little every round does (a reversed change, a replayed old Θ). A
  moving median follows such a lie, the peak does not: a refused distance never joins
  ``H_ij``. The limit is ``L_ij = min(τ · median(H_ij), max(H_ij))`` (the first term alone
  before the peak); with ``d_ij^k > L_ij`` the message is an outlier: the link counts as down
  this round, so C-ADMM keeps its last ``p_ij`` and ``m_ij`` frozen (as for a dropped link).
  Otherwise it is used and ``d_ij^k`` joins the history. The first ``warmup`` messages of a
  link are used unjudged (the history has to exist first), and so is every message while
  ``L_ij = 0``. Under stationary noise at convergence a used distance exceeds the largest of
  the ``window`` before it about once in ``window + 1`` rounds: such a link is down for a
  round, with its terms frozen at a near-consensus value.
- ``clip``: the same limit, but an outlier is pulled in instead of dropped:
  ``Θ_j' = Θ_i + c (Θ_j − Θ_i)`` with ``c = L_ij / d_ij^k < 1``, so the link moves the
  dual by ``ρ c (Θ_i − Θ_j)`` and the centre to ``Θ_i + (c/2)(Θ_j − Θ_i)``; the history records
  ``L_ij``. A persistent liar still pulls by up to ``τ d̃_ij`` every round.
- ``auto``: the recommended rule, ``drop``.

Consistency with the per-link duals: on a link between two honest agents both ends see the same
pair (Θ_i as j decoded it, Θ_j; ``Received.own``), hence the same distance bit for bit
(``||a − b|| = ||b − a||``) and, by induction, the same history. Both make the same decision:
both drop (both duals frozen) or both use the link with the same c, so ``p_ij = −p_ji`` holds
as in plain C-ADMM. Only a link to the liar loses the symmetry, which the liar broke already.

# Shapes: P flat parameters
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass

import torch

ROBUST_RULES = ("none", "auto", "drop", "clip")
"""Values of ``algorithm.robust``; ``auto`` is ``drop``."""


@dataclass
class RobustSettings:
    """Constants of the link rules (``algorithm.robust``).

    Attributes:
        tau: τ, how many times its median distance a link's distance may be before the
            message is an outlier. 3 keeps an honest link's rounds (whose distances change by
            well under 3x from one round to the next once training is under way) in use.
        window: how many of a link's last used distances the median and the peak are taken
            over. 10: on the trust benchmark a window of 20 kept the peak of the agents' first
            rounds, and a reversed change passed under it for up to 17 rounds; with 10 it is
            refused within 3 rounds on every seed, and on the quadratic of the tests an
            honest link is still never refused.
        settle: how many of a link's last used distances must all be below the largest of
            its history before that peak is a limit too.
        warmup: the first messages of each link used unjudged, to build the history (and to
            let the distances grow from 0: every agent starts from the same Θ⁰).
    """

    tau: float = 3.0
    window: int = 10
    settle: int = 5
    warmup: int = 10

    def __post_init__(self) -> None:
        if not (self.tau > 1.0 and math.isfinite(self.tau)):
            raise ValueError(f"robust tau={self.tau} must be a finite number > 1")
        if self.window < 1 or not 1 <= self.settle < self.window:
            raise ValueError(
                f"robust window={self.window} and settle={self.settle}: need 1 <= settle < window"
            )
        if self.warmup < 1:
            raise ValueError(f"robust warmup={self.warmup} must be >= 1")


def resolve(rule: str) -> str:
    """The rule ``rule`` stands for (``auto`` → ``drop``)."""
    if rule not in ROBUST_RULES:
        raise ValueError(f"algorithm.robust={rule!r} is unknown; valid: {', '.join(ROBUST_RULES)}")
    return "drop" if rule == "auto" else rule


def link_distance(theta_i: torch.Tensor, theta_j: torch.Tensor) -> float:
    """``d_ij = ||Θ_j − Θ_i||₂`` (in float64, so that both ends get the same number)."""
    return float((theta_j.double() - theta_i.double()).norm())


def threshold(history: list[float], settings: RobustSettings) -> float:
    """``L = τ · median(H)``, or ``min(τ · median(H), max(H))`` once the link is past its peak:
    the largest distance the link accepts as is (``H``: the last ``window`` distances used).

    Past its peak means that the largest distance of ``H`` is older than its last ``settle``
    entries: the agents have left the common Θ⁰ and C-ADMM has started to pull them together.
    """
    jump = settings.tau * statistics.median(history)
    peak = max(history)
    if len(history) <= settings.settle or max(history[-settings.settle :]) >= peak:
        return jump
    return min(jump, peak)


def clip_toward(theta_i: torch.Tensor, theta_j: torch.Tensor, c: float) -> torch.Tensor:
    """``Θ_i + c (Θ_j − Θ_i)``: Θ_j pulled to c times its distance from Θ_i (a new tensor)."""
    return theta_i + c * (theta_j - theta_i)


def judge(
    rule: str,
    history: list[float],
    theta_i: torch.Tensor,
    theta_j: torch.Tensor,
    settings: RobustSettings,
) -> tuple[torch.Tensor | None, list[float]]:
    """What C-ADMM uses of one link's message, and the link's new history.

    Returns ``(Θ_j to use, or None to treat the link as down this round, history)``; the
    history is the last ``settings.window`` distances used. ``rule`` is already resolved.
    """
    if rule == "none":
        return theta_j, history
    d = link_distance(theta_i, theta_j)
    if len(history) < settings.warmup:
        return theta_j, (history + [d])[-settings.window :]
    limit = threshold(history, settings)
    if d <= limit or limit <= 0.0:  # a link that never moved has no scale to judge by
        return theta_j, (history + [d])[-settings.window :]
    if rule == "drop":
        return None, history
    return clip_toward(theta_i, theta_j, limit / d), (history + [limit])[-settings.window :]
