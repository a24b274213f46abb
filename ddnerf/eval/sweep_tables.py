"""The Markdown tables of ``ddnerf report``: each function takes runs and returns lines."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from ddnerf.eval.report import mean_of
from ddnerf.eval.sweep import CENTRAL_SETTING, DECENTRALISED, Run, best_by, order


def display_name(run: Run) -> str:
    """``dsgd (lr=0.005)`` for a tuned algorithm, else the algorithm name."""
    return run.algorithm if run.lr is None else f"{run.algorithm} (lr={run.lr:g})"


def _fmt(x: float | None, spec: str) -> str:
    return "n/a" if x is None else format(x, spec)


def _agent_psnrs(run: Run) -> list[float | None]:
    return [a["psnr"] for a in run.results["per_agent"]]


def _extreme(values: list[float | None], pick: Callable[..., float]) -> float | None:
    return None if any(v is None for v in values) else pick(values)


def mb_received(run: Run) -> float | None:
    """Bytes received per agent over the run, mean over agents, in MB (1e6 bytes)."""
    mean = mean_of([a["bytes_received"] for a in run.results["per_agent"]])
    return None if mean is None else mean / 1e6


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return lines + ["| " + " | ".join(row) + " |" for row in rows]


def tuning_table(runs: Sequence[Run]) -> list[str]:
    """Every lr of DSGD/DSGT with full communication and its final mean PSNR; the best in bold."""
    tuned = [r for r in runs if r.nominal]
    if not tuned:
        return []
    best = best_by(tuned, lambda r: (r.setting, r.algorithm))
    rows = []
    for run in sorted(tuned, key=lambda r: (order(r), r.algorithm, r.lr)):
        cells = [f"{run.lr:g}", _fmt(run.psnr, ".2f")]
        if best[(run.setting, run.algorithm)] is run:
            cells = [f"**{c}**" for c in cells]
        rows.append([run.setting, run.algorithm, *cells])
    return _table(["setting", "algorithm", "lr", "mean PSNR dB"], rows)


def comparison_table(groups: dict[str, list[Run]]) -> list[str]:
    """One row per compared run: PSNR (mean, worst and best agent), SSIM, consensus, MB, time."""
    header = ["setting", "algorithm", "mean PSNR dB", "min agent PSNR", "max agent PSNR"]
    header += ["mean SSIM", "consensus distance", "MB received per agent", "wall s"]
    rows = []
    for setting, group in groups.items():
        for run in group:
            res, psnrs = run.results, _agent_psnrs(run)
            rows.append([setting, display_name(run), _fmt(run.psnr, ".2f")])
            rows[-1] += [_fmt(_extreme(psnrs, min), ".2f"), _fmt(_extreme(psnrs, max), ".2f")]
            rows[-1] += [_fmt(res["mean"]["ssim"], ".3f"), _fmt(res["consensus_distance"], ".2e")]
            rows[-1] += [_fmt(mb_received(run), ".3f"), f"{res['wall_s']:.1f}"]
    return _table(header, rows)


def comparison_sentences(groups: dict[str, list[Run]]) -> list[str]:
    """Per setting: the decentralised winner, its margin over the runner-up and to centralized."""
    central = groups.get(CENTRAL_SETTING, [None])[0]
    lines = []
    for setting, group in groups.items():
        ranked = [r for r in group if r.algorithm in DECENTRALISED and r.psnr is not None]
        ranked.sort(key=lambda r: -r.psnr)
        if not ranked:
            continue
        top = ranked[0]
        text = f"{setting}: {display_name(top)} has the highest mean PSNR, {top.psnr:.2f} dB"
        if len(ranked) > 1:
            second = ranked[1]
            text += f", {top.psnr - second.psnr:.2f} dB above {display_name(second)}"
            text += f" at {second.psnr:.2f} dB"
        else:
            text += " (the only decentralised algorithm run)"
        if central is not None and central.psnr is not None:
            gap = central.psnr - top.psnr
            text += f"; it is {abs(gap):.2f} dB {'below' if gap >= 0 else 'above'} centralized"
            text += f" at {central.psnr:.2f} dB."
        else:
            text += "; there is no centralized run to compare with."
        lines.append(text)
    return lines


def condition_groups(runs: Sequence[Run]) -> dict[str, list[Run]]:
    """``"<setting>, lr=<lr>"`` -> its C-ADMM runs, one per (every, drop), for each setting and
    learning rate that was run under other conditions (compared at the same learning rate)."""
    cadmm = [r for r in runs if r.algorithm == "cadmm"]
    varied = {(r.setting, r.lr) for r in cadmm if not r.nominal}
    best = best_by(
        [r for r in cadmm if (r.setting, r.lr) in varied],
        lambda r: (r.setting, r.lr, r.every, r.drop),
    )
    groups: dict[str, list[Run]] = {}
    for run in sorted(best.values(), key=lambda r: (order(r), r.every, r.drop)):
        groups.setdefault(f"{run.setting}, lr={run.lr:g}", []).append(run)
    return groups


def conditions_table(groups: dict[str, list[Run]]) -> list[str]:
    """C-ADMM under each communication condition: PSNR, MB received, dropped links."""
    header = ["setting", "every", "drop prob", "mean PSNR dB", "min agent PSNR"]
    header += ["MB received per agent", "links dropped", "disconnected rounds"]
    rows = [
        [setting, str(r.every), f"{r.drop:g}", _fmt(r.psnr, ".2f")]
        + [_fmt(_extreme(_agent_psnrs(r), min), ".2f"), _fmt(mb_received(r), ".3f")]
        + [str(r.comm("links_dropped")), str(r.comm("disconnected_rounds"))]
        for setting, group in groups.items()
        for r in group
    ]
    return _table(header, rows)


def traffic_table(runs: Sequence[Run]) -> list[str]:
    """Table II for one setting's C-ADMM runs (no drops): raw data against weights, in MB.

    The per-round and total rows come from the actual runs with every = 1, 2, 4 (and any other
    every that was run); a row whose run is missing says ``not run``.
    """
    best = best_by([r for r in runs if r.drop == 0], lambda r: r.every)
    ref = best[min(best)]
    raw, one, topo = ref.comm("raw_float32_bytes"), best.get(1), ref.results["topology"]["name"]
    views = f"{ref.comm('raw_views')} views" + (", with depth" if ref.comm("raw_has_depth") else "")
    per_round = mean_of(one.comm("per_round_received")) if one else None
    rows: list[tuple[str, float | None]] = [
        (f"Centralised: all raw training data as float32 tensors ({views})", raw),
        ("Centralised: the same data as the image files on disk", ref.comm("raw_files_bytes")),
        (f"Per communication round, per agent (C-ADMM, {ref.agents} agents, {topo})", per_round),
    ]
    for every in sorted({1, 2, 4} | set(best)):
        run = best.get(every)
        total = mean_of(run.comm("total_received")) if run else None
        rows.append((f"Total per agent at {100 / every:.3g}% frequency (every={every})", total))
    cells = [
        [name, "not run" if b is None else f"{b / 1e6:.3f}", f"{raw / b:.1f}×" if b else "—"]
        for name, b in rows
    ]
    return _table(["", "MB", "× less than raw float32"], cells)


def traffic_tables(runs: Sequence[Run]) -> list[str]:
    """Table II for each C-ADMM setting run at several frequencies (else every C-ADMM setting)."""
    by_setting: dict[str, list[Run]] = {}
    for run in sorted(runs, key=order):
        if run.algorithm == "cadmm" and run.drop == 0:
            by_setting.setdefault(run.setting, []).append(run)
    chosen = [s for s, rs in by_setting.items() if any(r.every != 1 for r in rs)] or by_setting
    lines: list[str] = []
    for setting in chosen:
        lines += [f"C-ADMM, {setting}:", "", *traffic_table(by_setting[setting]), ""]
    return lines
