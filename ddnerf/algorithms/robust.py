"""Defences against a neighbour that lies: finite, well-formed weights that are wrong.

The exchange rejects what is malformed (NaN, wrong size, forged tags); a compromised or faulty
robot can still send finite weights of the right size (``fault.byzantine``). C-ADMM would
average them in: the link's dual ``p_ij ← p_ij + ρ (Θ_i − Θ_j)`` and proximal centre
``m_ij = (Θ_i + Θ_j)/2`` follow whatever Θ_j says. ``algorithm.robust=drop`` (``auto``) screens
each link's message before C-ADMM uses it, from the first message on, with nothing but what
both ends of the link hold.

Every agent starts from the same Θ⁰ (the same seed) and takes the same optimiser's steps with
the same schedule, every round, on views of one scene. An honest neighbour has therefore moved
about as far from Θ⁰ as oneself, in a similar direction, and by a similar amount since any
earlier round. With ``a = Θ − Θ⁰`` the displacement, and ``Δ`` the change since an earlier
message of the link, the pair (Θ_i, Θ_j) is refused when

- ``size``: ``ratio(|a_i|, |a_j|) > size``, over the whole vector or over one layer of at least
  ``LAYER_MIN`` values (a scaled Θ, noise, a Θ from elsewhere, one that stopped moving);
- ``direction``: ``cos(a_i, a_j) < cos_min`` (a reversed change: ``2Θ⁰ − Θ`` has the size of
  an honest displacement but points away from it);
- ``step``: ``ratio(|Δ_i|, |Δ_j|) > step`` for the change since the link's previous message
  (a replayed Θ does not move; noise drawn afresh moves far too much);
- ``turn``: once the link has ``window`` cosines, ``cos(a_i, a_j)`` falls more than ``turn``
  below the highest of the last ``window`` (the link's recent peak). Between honest agents
  that cosine only rises once the first rounds are over (C-ADMM draws them together); a lie
  that began late and moves a little every round (a reversed change from round r,
  ``2Θ_r − Θ``) keeps the size and the step of an honest Θ, but turns its displacement away
  from the team's a little more every round. Against the peak, what it turned over the
  window adds up: a lie that turns by more than ``turn / window`` a round is refused, while
  an honest cosine that falls once (a liar forgotten) passes if it fell by less than
  ``turn``. A message this test refused still joins the cosines, so the peak follows it down:
  a lie that keeps turning is refused again, an honest link that a sudden change turned is
  used again once ``window`` rounds have passed and its cosine steadies, instead of being
  locked out for good. (Against the smallest of the window instead, a lie turning by 0.004 a
  round passed: only one round's fall counted.)

``ratio(x, y) = max(x, y) / min(x, y)``: 1 when both are zero (round 0: everyone sends Θ⁰), inf
when one alone is. A refused message counts as a dropped link for the round, and C-ADMM forgets
the link's terms (``CADMM``). What the screen assumes, and so what it cannot cover, is in
docs/security.md; the margins honest links kept on the benchmark's runs are in
benchmarks/results/trust.md, and every run's own are in its results.json (``screen``).

Consistency with the per-link duals: on a link between two honest agents both ends see the same
pair (Θ_i as j decoded it, Θ_j; ``Received.own``) and the same earlier pairs, hence the same
numbers bit for bit: every test is symmetric in the two ends (a ratio of the larger to the
smaller, a cosine), computed in float64 on the same tensors. Both make the same decision, so
``p_ij = −p_ji`` holds as in plain C-ADMM. Only a link to the liar loses the symmetry, which the
liar broke already.

# Shapes: P flat parameters
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

ROBUST_RULES = ("none", "auto", "drop")
"""Values of ``algorithm.robust``; ``auto`` is ``drop``."""
TESTS = ("size", "direction", "step", "turn")
"""The screen's tests, in the order they are tried; a refusal names the first that failed."""
LAYER_MIN = 1024
"""The smallest layer whose displacement the size test judges on its own: a bias of a few
values moves by a few steps' noise, so its ratio says little (honest pairs reach 4 on a 3-value
output bias)."""


@dataclass
class RobustSettings:
    """Limits of the screen (``algorithm.robust``).

    Attributes:
        size: the largest ratio of the two ends' displacements from Θ⁰.
        step: the largest ratio of their changes since the link's previous message.
        cos_min: the smallest cosine between the two ends' displacements.
        turn: how far the cosine may fall below the highest of the link's last ``window``.
        window: how many cosines ``turn`` looks back over (and waits for).
    """

    size: float = 3.0
    step: float = 3.0
    cos_min: float = 0.0
    turn: float = 0.02
    window: int = 5

    def __post_init__(self) -> None:
        for name in ("size", "step"):
            value = getattr(self, name)
            if not (value > 1.0 and math.isfinite(value)):
                raise ValueError(f"robust {name}={value} must be a finite number > 1")
        if not -1.0 <= self.cos_min < 1.0:
            raise ValueError(f"robust cos_min={self.cos_min} must be in [-1, 1)")
        if not 0.0 < self.turn < 2.0:
            raise ValueError(f"robust turn={self.turn} must be in (0, 2)")
        if self.window < 1:
            raise ValueError(f"robust window={self.window} must be >= 1")


def resolve(rule: str) -> str:
    """The rule ``rule`` stands for (``auto`` → ``drop``)."""
    if rule not in ROBUST_RULES:
        raise ValueError(f"algorithm.robust={rule!r} is unknown; valid: {', '.join(ROBUST_RULES)}")
    return "drop" if rule == "auto" else rule


def ratio(x: float, y: float) -> float:
    """``max(x, y) / min(x, y)`` of two norms: 1 when both are zero, inf when one alone is."""
    low, high = min(x, y), max(x, y)
    if high == 0.0:
        return 1.0
    return math.inf if low == 0.0 else high / low


@dataclass(frozen=True)
class Pair:
    """What both ends of a link hold alike about one message: ``own``, Θ_i as j decoded it,
    and ``theirs``, Θ_j as received (the same two tensors at j, swapped)."""

    own: torch.Tensor
    theirs: torch.Tensor


def step_ratio(pair: Pair, earlier: Pair | None) -> float:
    """``ratio(|Θ_i − Θ_i'|, |Θ_j − Θ_j'|)`` against an earlier pair (1 without one)."""
    if earlier is None:
        return 1.0
    own = float((pair.own.double() - earlier.own.double()).norm())
    return ratio(own, float((pair.theirs.double() - earlier.theirs.double()).norm()))


@dataclass
class LinkMemory:
    """What the screen remembers of one link: the previous message's pair (``last``) and the
    cosines of the last ``window`` messages used or turned."""

    last: Pair | None = None
    cosines: list[float] = field(default_factory=list)

    def state(self) -> dict:
        """Plain tensors and numbers, for a checkpoint."""
        last = [self.last.own, self.last.theirs] if self.last else []
        return {"last": last, "cosines": list(self.cosines)}

    @classmethod
    def of_state(cls, state: dict) -> LinkMemory:
        """The memory ``state()`` described."""
        return cls(Pair(*state["last"]) if state["last"] else None, list(state["cosines"]))

    def remember(
        self, pair: Pair, cosine: float | None, test: str | None, window: int
    ) -> None:
        """Takes a message's pair in after it was judged (``test``: the test that refused it,
        or None), and its cosine if it was used or refused by ``turn`` alone (the peak then
        follows a turned message down) and is defined (None: a displacement was zero, as in
        round 0, when everyone sends Θ⁰)."""
        self.last = pair
        if cosine is not None and test in (None, "turn"):
            self.cosines = [*self.cosines, cosine][-window:]


def measure(
    origin: torch.Tensor,
    pair: Pair,
    memory: LinkMemory,
    layers: list[tuple[int, int]],
    window: int,
) -> tuple[dict[str, float], float | None]:
    """The screen's numbers for one pair, and the cosine the link remembers (None where a
    displacement is zero): ``size`` (the larger of the whole vector's and the worst layer's
    ratio), ``direction`` (the cosine; 1 where it is not defined), ``step`` (the ratio) and
    ``turn`` (how far the cosine fell below the highest of the link's last ``window``; -inf
    before there are ``window``).

    Args:
        origin: Θ⁰ [P], the team's shared starting point.
        pair: this message's pair.
        memory: what the screen remembers of the link.
        layers: the ``(start, stop)`` spans of the layers judged on their own.
        window: ``RobustSettings.window``.
    """
    a_i, a_j = pair.own.double() - origin.double(), pair.theirs.double() - origin.double()
    n_i, n_j = float(a_i.norm()), float(a_j.norm())
    size = ratio(n_i, n_j)
    for start, stop in layers:
        size = max(size, ratio(float(a_i[start:stop].norm()), float(a_j[start:stop].norm())))
    cos = float(torch.dot(a_i, a_j)) / (n_i * n_j) if n_i > 0.0 and n_j > 0.0 else None
    direction = 1.0 if cos is None else cos
    numbers = {
        "size": size,
        "direction": direction,
        "step": step_ratio(pair, memory.last),
        "turn": max(memory.cosines) - direction if len(memory.cosines) >= window else -math.inf,
    }
    return numbers, cos


def verdict(numbers: dict[str, float], settings: RobustSettings) -> str | None:
    """The first test (``TESTS``) that ``measure``'s numbers fail, or None when they pass."""
    for test in TESTS:
        value = numbers[test]
        if value < settings.cos_min if test == "direction" else value > getattr(settings, test):
            return test
    return None
