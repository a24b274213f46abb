"""The PNG plots of ``ddnerf report``: test PSNR against round and against MB received, and
consensus distance against round."""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ddnerf.algorithms import Role
from ddnerf.eval.report import mean_of
from ddnerf.eval.sweep import CENTRAL_SETTING, Run, comparison_groups
from ddnerf.eval.sweep_tables import condition_groups, display_name
from ddnerf.io import write_figure


def psnr_curve(rows: Sequence[dict[str, Any]]) -> list[tuple[int, float | None, float | None]]:
    """(round, mean test PSNR, mean MB received so far) at each round where PSNR was logged.

    Means are over the agents' rows of that round; None when an agent's value is null.
    """
    by_round: dict[int, list[dict[str, Any]]] = {}
    for row in rows:
        if "psnr" in row:
            by_round.setdefault(row["round"], []).append(row)
    curve = []
    for k, mine in sorted(by_round.items()):
        received = mean_of([r.get("bytes_received_total") for r in mine])
        mb = None if received is None else received / 1e6
        curve.append((k, mean_of([r["psnr"] for r in mine]), mb))
    return curve


def consensus_curve(rows: Sequence[dict[str, Any]]) -> list[tuple[int, float]]:
    """(round, consensus distance averaged over the agents' non-null values) per logged round."""
    by_round: dict[int, list[float]] = {}
    for row in rows:
        if row.get("consensus_distance") is not None:
            by_round.setdefault(row["round"], []).append(row["consensus_distance"])
    return [(k, sum(v) / len(v)) for k, v in sorted(by_round.items())]


def slug(text: str) -> str:
    """``3 agents, ring`` -> ``3-agents-ring``: safe in a file name and a Markdown link."""
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")


def _nan(x: float | None) -> float:
    return math.nan if x is None else x


def _has_psnr(runs: Sequence[Run]) -> bool:
    return any(p is not None for run in runs for _, p, _ in psnr_curve(run.rows))


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _draw_psnr(ax_round: Any, ax_mb: Any, run: Run, label: str, **style: Any) -> None:
    """PSNR against round, and against MB received. Silent runs get one marker: independent at
    0 MB, centralized at the raw training data (float32) its server would have to receive."""
    curve = psnr_curve(run.rows)
    rounds = [k for k, _, _ in curve]
    psnr = [_nan(p) for _, p, _ in curve]
    ax_round.plot(rounds, psnr, label=label, **style)
    final = [p for p in psnr if not math.isnan(p)]
    if run.role is not Role.TEAM:  # no weights received: one marker each
        server = run.role is Role.SERVER
        mb = run.comm("raw_float32_bytes") / 1e6 if server else 0.0
        where = "all images" if server else "nothing"
        if final:
            ax_mb.plot([mb], final[-1:], marker="*", linestyle="none", label=f"{label} ({where})")
    else:
        ax_mb.plot([_nan(m) for _, _, m in curve], psnr, label=label, **style)


def plot_setting(runs: Sequence[Run], central: Run | None, title: str, out_path: Path) -> bool:
    """PSNR vs round, PSNR vs MB received per agent, consensus distance vs round.

    Returns:
        False, writing nothing, when no run has PSNR rows.
    """
    everyone = [*runs, central] if central is not None else list(runs)
    if not _has_psnr(everyone):
        return False
    plt = _pyplot()
    fig, (ax_round, ax_mb, ax_cd) = plt.subplots(1, 3, figsize=(15, 4))
    positive = True
    for run in everyone:
        style = {"linestyle": "--", "color": "black"} if run is central else {}
        _draw_psnr(ax_round, ax_mb, run, display_name(run), **style)
        cd = consensus_curve(run.rows)
        if run.role is not Role.SERVER and cd:
            ax_cd.plot([k for k, _ in cd], [v for _, v in cd], label=display_name(run))
            positive = positive and min(v for _, v in cd) > 0
    ax_round.set(xlabel="round", ylabel="mean test PSNR (dB)", title=title)
    ax_mb.set(xlabel="MB received per agent", ylabel="mean test PSNR (dB)")
    ax_cd.set(xlabel="round", ylabel="consensus distance")
    if positive and ax_cd.lines:
        ax_cd.set_yscale("log")
    for ax in (ax_round, ax_mb, ax_cd):
        if ax.lines:
            ax.legend(fontsize="small")
    fig.tight_layout()
    write_figure(out_path, fig, dpi=100)
    plt.close(fig)
    return True


def plot_conditions(runs: Sequence[Run], title: str, out_path: Path) -> bool:
    """C-ADMM's PSNR against round and against MB, one line per (every, drop); False if no PSNR."""
    if not _has_psnr(runs):
        return False
    plt = _pyplot()
    fig, (ax_round, ax_mb) = plt.subplots(1, 2, figsize=(10, 4))
    for run in runs:
        _draw_psnr(ax_round, ax_mb, run, f"every={run.every}, drop={run.drop:g}")
    ax_round.set(xlabel="round", ylabel="mean test PSNR (dB)", title=title)
    ax_mb.set(xlabel="MB received per agent", ylabel="mean test PSNR (dB)")
    ax_round.legend(fontsize="small")
    fig.tight_layout()
    write_figure(out_path, fig, dpi=100)
    plt.close(fig)
    return True


def plot_lines(scene: str, runs: Sequence[Run], out_dir: Path) -> list[str]:
    """Draws the scene's figures into out_dir; returns their Markdown links (or why not)."""
    groups, lines = comparison_groups(runs), []
    central = groups.get(CENTRAL_SETTING, [None])[0]
    figures = [(s, g, False) for s, g in groups.items() if s != CENTRAL_SETTING]
    figures += [(s, g, True) for s, g in condition_groups(runs).items()]
    for setting, group, conditions in figures:
        name = f"{slug(scene)}-{slug(setting)}{'-comm' if conditions else ''}.png"
        title = f"{scene}, {setting}{' (C-ADMM conditions)' if conditions else ''}"
        if conditions:
            drawn = plot_conditions(group, title, out_dir / name)
        else:
            drawn = plot_setting(group, central, title, out_dir / name)
        lines.append(f"![{title}]({name})" if drawn else f"_{title}: no run logged PSNR; no plot._")
        lines.append("")
    return lines
