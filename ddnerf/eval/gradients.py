"""Per-layer gradient norms of the density layers (paper Fig. 6), read from metrics.jsonl rows.

Every logged row carries ``grad_data`` (norm of ∇L_i per layer) and ``grad_objective`` (norm of
the direction the optimiser is given: ∇ of the whole local objective for C-ADMM), each the mean
over the round's B steps (see ``algorithms.base.RoundStats``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ddnerf.io import write_figure

KINDS = {"grad_data": "data-loss gradient", "grad_objective": "full objective's gradient"}


def grad_series(
    rows: Sequence[dict[str, Any]], kind: str, agent: int = 0
) -> dict[str, tuple[list[int], list[float]]]:
    """``{layer: (rounds, norms)}`` of one agent for ``kind`` ("grad_data" or "grad_objective")."""
    out: dict[str, tuple[list[int], list[float]]] = {}
    for row in rows:
        if row.get("agent") != agent or kind not in row:
            continue
        for layer, value in row[kind].items():
            rounds, norms = out.setdefault(layer, ([], []))
            rounds.append(int(row["round"]))
            norms.append(float(value))
    return out


def mean_norms(rows: Sequence[dict[str, Any]], kind: str, agent: int = 0) -> dict[str, float]:
    """Mean over the logged rounds of each layer's norm."""
    return {k: float(np.mean(v)) for k, (_, v) in grad_series(rows, kind, agent).items()}


def plot_gradients(
    panels: dict[str, Sequence[dict[str, Any]]], out_path: Path, agent: int = 0
) -> bool:
    """One column per panel (title -> metrics rows), rows "data" and "objective"; a line per layer.

    The y axes are shared along each row (log scale), so panels compare at a glance. Returns
    False, writing nothing, when no panel has gradient norms.
    """
    series = {t: {k: grad_series(r, k, agent) for k in KINDS} for t, r in panels.items()}
    if not any(s for per in series.values() for s in per.values()):
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = len(panels)
    fig, axes = plt.subplots(2, cols, figsize=(4.2 * cols, 6.4), sharey="row", squeeze=False)
    for c, (title, per_kind) in enumerate(series.items()):
        for r, (kind, label) in enumerate(KINDS.items()):
            ax = axes[r][c]
            layers = per_kind[kind]
            cmap = plt.get_cmap("viridis", max(len(layers), 2))
            for i, (layer, (rounds, norms)) in enumerate(layers.items()):
                ax.plot(rounds, norms, color=cmap(i), label=layer)
            ax.set(yscale="log", xlabel="round", title=f"{title}\n{label}" if r == 0 else label)
            if c == 0:
                ax.set_ylabel(f"per-layer L2 norm (agent {agent})")
    axes[0][-1].legend(fontsize=7, title="density layer", loc="best")
    fig.tight_layout()
    write_figure(out_path, fig, dpi=110)
    plt.close(fig)
    return True
