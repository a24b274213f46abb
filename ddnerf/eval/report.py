"""What a run leaves in its folder: metrics.jsonl, results.json, the printed table and plots."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ddnerf.io import jsonable, write_figure, write_png, write_text


class MetricsLog:
    """Appends one JSON line per logged round per agent to ``metrics.jsonl``.

    Args:
        path: The file; a new run starts it afresh.
        keep_through: A resumed run keeps the rows of rounds up to this one (dropping later
            rows, and a line cut short by a crash) and appends after them.
    """

    def __init__(self, path: Path, keep_through: int | None = None) -> None:
        self.path = path
        if keep_through is not None and path.exists():
            kept = [r for r in _readable_rows(path) if r.get("round", 0) <= keep_through]
            write_text(path, "".join(json.dumps(r) + "\n" for r in kept))
            self._file = path.open("a", buffering=1)
        else:
            self._file = path.open("w", buffering=1)

    def write(self, rows: list[dict[str, Any]]) -> None:
        for row in rows:
            self._file.write(json.dumps(_finite(row), default=jsonable) + "\n")

    def close(self) -> None:
        self._file.close()


def _finite(row: dict[str, Any]) -> dict[str, Any]:
    """JSON has no NaN or infinity: such values become null."""
    return {
        k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in row.items()
    }


def _readable_rows(path: Path) -> list[dict[str, Any]]:
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except ValueError:
            continue  # the last line of a killed run may be cut short
    return rows


def read_metrics(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def mean_of(values: list[float | None]) -> float | None:
    """Mean of the values, or None when any is missing (a mean of some agents would mislead)."""
    if not values or any(v is None for v in values):
        return None
    return float(np.mean(values))


def format_table(results: dict[str, Any], lpips_note: str) -> str:
    """The per-agent table printed at the end of a run."""
    head = f"{'agent':>5}  {'views':>5}  {'PSNR dB':>8}  {'SSIM':>6}  {'LPIPS':>8}  "
    head += f"{'sent MB':>8}  {'recv MB':>8}"
    lines = [
        f"{results['algorithm']} · {results['agents']} agent(s) · topology "
        f"{results['topology']['name']} · {results['iterations']} steps per agent · "
        f"{results['wall_s']:.0f} s",
        head,
        "-" * len(head),
    ]
    for a in results["per_agent"]:
        lp = "n/a" if a["lpips"] is None else f"{a['lpips']:.4f}"
        lines.append(
            f"{a['rank']:>5}  {len(a['train_views']):>5}  {a['psnr']:>8.2f}  {a['ssim']:>6.3f}  "
            f"{lp:>8}  {a['bytes_sent'] / 1e6:>8.2f}  {a['bytes_received'] / 1e6:>8.2f}"
        )
    m = results["mean"]
    lp = "n/a" if m["lpips"] is None else f"{m['lpips']:.4f}"
    lines.append(f"{'mean':>5}  {'':>5}  {m['psnr']:>8.2f}  {m['ssim']:>6.3f}  {lp:>8}")
    lines.append(f"consensus distance {results['consensus_distance']:.3e}")
    if m["lpips"] is None:
        lines.append(f"LPIPS unavailable: {lpips_note}")
    return "\n".join(lines)


def plot_curves(metrics_path: Path, out_path: Path) -> None:
    """Loss and consensus distance against round, one line per agent."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_metrics(metrics_path)
    agents = sorted({r["agent"] for r in rows})
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for a in agents:
        mine = [r for r in rows if r["agent"] == a]
        axes[0].plot([r["round"] for r in mine], [r["loss"] for r in mine], label=f"agent {a}")
    axes[0].set(xlabel="round", ylabel="data loss (MSE)", yscale="log", title="training loss")
    axes[0].legend()
    cd = [r for r in rows if r["agent"] == agents[0] and r.get("consensus_distance") is not None]
    axes[1].plot([r["round"] for r in cd], [r["consensus_distance"] for r in cd])
    axes[1].set(xlabel="round", ylabel="mean ||Θ_i − Θ̄|| / ||Θ̄||", title="consensus distance")
    if cd and min(r["consensus_distance"] for r in cd) > 0:
        axes[1].set_yscale("log")
    fig.tight_layout()
    write_figure(out_path, fig, dpi=110)
    plt.close(fig)


def render_grid(render_root: Path, agents: int, names: list[str], out_path: Path) -> None:
    """One row per agent (plus ground truth on top), one column per test view."""
    import cv2

    rows = []
    for sub in ["gt"] + [f"agent_{a}" for a in range(agents)]:
        tiles = [cv2.imread(str(render_root / sub / f"{Path(n).name}.png")) for n in names]
        if any(t is None for t in tiles):
            return
        rows.append(np.concatenate(tiles, axis=1))
    write_png(out_path, np.concatenate(rows, axis=0))
