"""Markdown and PNGs of the sparse-view benchmark from its run folders (see ``sparse.py``).

The study's fixed parts live here, beside the tables that report them: the scenes and their
view counts, the seeds, the agent counts of Table I, and the paper's numbers shown beside ours.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from common import REPO, machine_block

from ddnerf.eval.gradients import mean_norms, plot_gradients
from ddnerf.eval.metrics import lpips_metric, psnr
from ddnerf.eval.report import read_metrics

SKIP_LAYER = 2  # the trunk layer that γ(x) re-enters before (model.skips=[1])
SPARSE_VIEWS = {"lego": 4, "fern": 3}
SEEDS = (0, 1, 2)
TABLE1_VIEWS = 12
TABLE1_AGENTS = (1, 2, 3, 4)
# (PSNR, SSIM, LPIPS) from the paper's Table III (full-size NeRF, full resolution)
PAPER = {
    ("lego", 1): (7.93, 0.513, 0.742),
    ("lego", 2): (16.48, 0.644, 0.567),
    ("fern", 1): (17.39, 0.423, 0.564),
    ("fern", 2): (18.00, 0.436, 0.537),
}
# the paper's Table I (Eyeful Tower "Apartment", 12 views): PSNR per agent count, for the trend
PAPER_TABLE1 = {1: 17.25, 2: 16.93, 3: 15.95, 4: 15.79}
OUT = REPO / "benchmarks" / "results" / "sparse"
RUNS = REPO / "benchmarks" / "runs" / "sparse"


def _ms(values: list[float], spec: str) -> str:
    """mean ± sample std (± 0 with one value)."""
    if not values:
        return "—"
    std = float(np.std(values, ddof=1)) if len(values) > 1 else 0.0
    return f"{np.mean(values):{spec}} ± {std:{spec}}"


def _paper(key: tuple[str, int]) -> str:
    p = PAPER.get(key)
    return "—" if p is None else f"{p[0]:.2f} / {p[1]:.3f} / {p[2]:.3f}"


def table3(results: dict[str, dict]) -> tuple[list[str], dict[str, dict[int, list[float]]]]:
    """Markdown rows of Table III and the PSNRs per scene and agent count (for the verdict)."""
    lines = [
        "| scene | agents | views per agent | PSNR ↑ | SSIM ↑ | LPIPS ↓ | worst agent PSNR | "
        "PSNR per seed | paper PSNR / SSIM / LPIPS |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    psnrs: dict[str, dict[int, list[float]]] = {}
    for scene in SPARSE_VIEWS:
        for agents in (1, 2):
            runs = [results.get(f"t3-{scene}-{agents}agent-s{s}") for s in SEEDS]
            runs = [r for r in runs if r is not None]
            if not runs:
                continue
            p = [r["mean"]["psnr"] for r in runs]
            psnrs.setdefault(scene, {})[agents] = p
            s = [r["mean"]["ssim"] for r in runs]
            lp = [r["mean"]["lpips"] for r in runs]
            lp_txt = "unavailable" if any(x is None for x in lp) else _ms(lp, ".3f")
            worst = [min(a["psnr"] for a in r["per_agent"]) for r in runs]
            per_view = len(runs[0]["per_agent"][0]["train_views"])
            seeds = ", ".join(f"{x:.2f}" for x in p)
            lines.append(
                f"| {scene} | {agents} | {per_view} | {_ms(p, '.2f')} | {_ms(s, '.3f')} | "
                f"{lp_txt} | {_ms(worst, '.2f')} | {seeds} | {_paper((scene, agents))} |"
            )
    return lines, psnrs


def verdict(psnrs: dict[str, dict[int, list[float]]]) -> list[str]:
    """Plain sentences: does splitting the views between 2 agents beat one agent with all?"""
    out = []
    for scene, by in psnrs.items():
        if 1 not in by or 2 not in by:
            continue
        one, two = np.asarray(by[1]), np.asarray(by[2])
        diff = float(two.mean() - one.mean())
        n = min(len(one), len(two))
        paired = two[:n] - one[:n]  # same seed: same Θ⁰ and the same selected views
        wins = int((paired > 0).sum())
        spread = float(np.std(paired, ddof=1)) if n > 1 else float("nan")
        paper = PAPER[(scene, 2)][0] - PAPER[(scene, 1)][0]
        if wins == n:
            word = "appears: 2 agents are ahead in every seed"
        elif wins == 0:
            word = "does not appear: 1 agent is ahead in every seed"
        else:
            word = f"is not consistent: 2 agents are ahead in {wins} of {n} seeds only"
        line = (
            f"- {scene}, {SPARSE_VIEWS[scene]} views: 2 agents − 1 agent = {diff:+.2f} dB mean "
            f"PSNR (per-seed differences {', '.join(f'{d:+.2f}' for d in paired)}; their spread "
            f"{spread:.2f} dB). The regularisation effect {word}. The paper reports "
            f"{paper:+.2f} dB (no spread given)."
        )
        floor = white_floor(scene)
        if floor is not None:
            low = [f"seed {SEEDS[i]}" for i, x in enumerate(one) if x < floor + 0.5]
            line += f" An all-white image scores {floor:.2f} dB on these test views"
            collapsed = f"; the single agent collapsed to about that in {', '.join(low)}."
            line += collapsed if low else "."
        out.append(line)
    return out


def white_floor(scene: str) -> float | None:
    """Mean PSNR of an all-white image against the ground-truth test renders of seed 0 (lego's
    white background makes that the score of a field that renders nothing)."""
    if scene != "lego":
        return None
    gt = sorted((RUNS / f"t3-{scene}-1agent-s0" / "renders" / "gt").glob("*.png"))
    if not gt:
        return None
    images = [cv2.imread(str(p)).astype(np.float64) / 255.0 for p in gt]
    return float(np.mean([psnr(np.ones_like(g), g) for g in images]))


def controls(results: dict[str, dict]) -> list[str]:
    """Seed 0: the 2-agent result against one agent with twice the rays and against 2 agents
    that never communicate."""
    lines = [
        "| scene | run | PSNR per agent | mean PSNR | mean SSIM |",
        "|---|---|---|---|---|",
    ]
    for scene in SPARSE_VIEWS:
        for name, label in (
            (f"t3-{scene}-1agent-s0", "1 agent, all views, 512 rays per step"),
            (f"ctl-{scene}-1agent-2xbatch", "1 agent, all views, 1024 rays per step"),
            (f"ctl-{scene}-2independent", "2 agents, no communication"),
            (f"t3-{scene}-2agent-s0", "2 agents, C-ADMM"),
        ):
            r = results.get(name)
            if r is None:
                continue
            per = ", ".join(f"{a['psnr']:.2f}" for a in r["per_agent"])
            lines.append(
                f"| {scene} | {label} | {per} | {r['mean']['psnr']:.2f} | {r['mean']['ssim']:.3f} |"
            )
    return lines


def table1(results: dict[str, dict]) -> list[str]:
    lines = [
        "| agents | views per agent | mean PSNR ↑ | worst agent PSNR | mean SSIM ↑ | "
        "MB received per agent | wall s | paper PSNR (Eyeful Apartment) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for agents in TABLE1_AGENTS:
        r = results.get(f"t1-lego-{agents}agent")
        if r is None:
            continue
        per = [len(a["train_views"]) for a in r["per_agent"]]
        mb = np.mean([a["bytes_received"] for a in r["per_agent"]]) / 1e6
        worst = min(a["psnr"] for a in r["per_agent"])
        lines.append(
            f"| {agents} | {'/'.join(map(str, per))} | {r['mean']['psnr']:.2f} | {worst:.2f} | "
            f"{r['mean']['ssim']:.3f} | {mb:.1f} | {r['wall_s']:.0f} | {PAPER_TABLE1[agents]:.2f} |"
        )
    return lines


def render_grid(scene: str, results: dict[str, dict], out_path: Path, columns: int = 5) -> bool:
    """Rows: ground truth, centralized, C-ADMM agent 0 (seed 0); columns: test views."""
    one, two = RUNS / f"t3-{scene}-1agent-s0", RUNS / f"t3-{scene}-2agent-s0"
    if results.get(two.name) is None or results.get(one.name) is None:
        return False
    names = results[two.name]["test_views"]
    names = [names[int(i)] for i in np.linspace(0, len(names) - 1, min(columns, len(names)))]
    rows = []
    for label, folder in (
        ("ground truth", two / "renders" / "gt"),
        ("1 agent (all views)", one / "renders" / "agent_0"),
        ("2 agents: agent 0", two / "renders" / "agent_0"),
    ):
        tiles = [cv2.imread(str(folder / f"{Path(n).name}.png")) for n in names]
        if any(t is None for t in tiles):
            return False
        row = np.concatenate(tiles, axis=1)
        band = np.full((22, row.shape[1], 3), 255, np.uint8)
        cv2.putText(band, label, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
        rows.append(np.concatenate([band, row], axis=0))
    cv2.imwrite(str(out_path), np.concatenate(rows, axis=0))
    return True


def gradient_section(scene: str, results: dict[str, dict]) -> list[str]:
    """Fig. 6 analog for seed 0 of a Table III scene: plot and mean norms per layer."""
    one, two = RUNS / f"t3-{scene}-1agent-s0", RUNS / f"t3-{scene}-2agent-s0"
    if results.get(one.name) is None or results.get(two.name) is None:
        return []
    rows = {"1 agent (centralized)": read_metrics(one / "metrics.jsonl")}
    rows["2 agents (C-ADMM)"] = read_metrics(two / "metrics.jsonl")
    png = f"gradients-{scene}.png"
    if not plot_gradients(rows, OUT / png):
        return []
    out = [f"![per-layer gradient norms, {scene}]({png})", ""]
    out.append(
        "| layer | " + " | ".join(f"{t}: {k}" for t in rows for k in ("data", "objective")) + " |"
    )
    out.append("|---|" + "---|" * (2 * len(rows)))
    means = {
        t: {k: mean_norms(r, f"grad_{k}") for k in ("data", "objective")} for t, r in rows.items()
    }
    layers = list(next(iter(means.values()))["data"])
    for layer in layers:
        cells = [
            f"{means[t][k].get(layer, float('nan')):.3g}"
            for t in rows
            for k in ("data", "objective")
        ]
        out.append(f"| {layer} | " + " | ".join(cells) + " |")
    out += ["", _skip_sentence(scene, means)]
    return out


def _skip_sentence(scene: str, means: dict[str, dict[str, dict[str, float]]]) -> str:
    """How much gradient the layers after the input re-enters get, against those before it,
    for each run: the quantity the paper's Fig. 6 argument is about."""
    ratios = {}
    for title, kinds in means.items():
        norms = kinds["objective"]
        before = [v for k, v in norms.items() if int(k.split(".")[1]) < SKIP_LAYER]
        after = [v for k, v in norms.items() if int(k.split(".")[1]) >= SKIP_LAYER]
        ratios[title] = float(np.mean(after) / np.mean(before))
    parts = "; ".join(f"{t}: {r:.2f}" for t, r in ratios.items())
    objective = [m["objective"].values() for m in means.values()]
    spread = max(max(v) / min(v) for v in objective)
    first, last = list(ratios.values())[0], list(ratios.values())[-1]
    return (
        f"{scene}: mean objective-gradient norm of the layers after the input re-enters (layer "
        f"{SKIP_LAYER} on) over that of the layers before it — {parts}, so the multi-agent "
        f"ratio is {last / first:.2f}× the centralized one. The paper's argument expects it to "
        "be much larger (only the layers after input incorporation receive notable gradients); "
        f"here the largest layer norm is at most {spread:.1f}× the smallest in either run."
    )


def report(
    results: dict[str, dict],
    commands: list[str],
    m: dict[str, str],
    wall_s: float,
    common: list[str],
) -> str:
    """The whole report.md: ``common`` is the overrides every job shared."""
    t3, psnrs = table3(results)
    lp_note = lpips_metric()[1]
    lines = [
        "# Sparse views (paper Table III, Fig. 6) and agent count (Table I analog)",
        "",
        machine_block(m),
        f"- jobs: {len(results)}, {wall_s / 60:.1f} min in all (sum of the jobs' wall times)",
        "",
        "Command:",
        "",
        "```",
        "python benchmarks/sparse.py --data PATH",
        "```",
        "",
        "Settings, the same for every job (library defaults, tuned for neither side): "
        f"`{' '.join(common)}`, B = 5 steps per round, Adam at lr 5e-3 decaying to 5e-4, "
        "C-ADMM ρ = 1e-3, ring topology. Each agent takes rounds × B steps whatever the agent "
        "count. Differences from the paper: a 4×64 trunk (the paper: NeRF's 8×256) with one "
        "skip, 32 samples per ray and no hierarchical pass, 3000 steps of 512 rays, and "
        "images at 100×100 (lego) and 252×189 (fern) rather than 800×800 and 504×378 or "
        "larger.",
        "",
        "## Table III analog: sparse views, 1 agent against 2",
        "",
        f"Views: lego {SPARSE_VIEWS['lego']}, fern {SPARSE_VIEWS['fern']}, chosen by "
        "farthest-point sampling of camera centres; 2 agents split them without overlap "
        "(spatial partition). Test: lego 10 evenly spaced test-split views, fern its 3 "
        f"held-out images. Mean ± sample std over seeds {', '.join(map(str, SEEDS))}; for 2 "
        "agents each seed's value is the mean of the two agents.",
        "",
        *t3,
        "",
    ]
    if any(r is not None and r["mean"]["lpips"] is None for r in results.values()):
        lines += [f"LPIPS unavailable: {lp_note}", ""]
    lines += verdict(psnrs) + [""]
    lines += [
        "Controls (seed 0): is it the consensus, the team's double compute, or having fewer "
        "views per agent? One agent gets the rays of both agents per step; two agents train on "
        "their halves without ever talking.",
        "",
        *controls(results),
        "",
    ]
    for scene in SPARSE_VIEWS:
        png = f"renders-{scene}.png"
        if render_grid(scene, results, OUT / png):
            lines += [f"![test renders, {scene}, seed 0]({png})", ""]
    lines += ["## Fig. 6 analog: per-layer gradient norms (seed 0)", ""]
    lines += [
        "Norms per density (trunk) layer, agent 0, mean over each logged round's steps; "
        "`data` is ∇L_i, `objective` the gradient of the whole local objective (C-ADMM adds "
        "p_i + 2ρ Σ_j (Θ − m_j)). The table gives the mean over the run. γ(x) re-enters "
        "before layer 2.",
        "",
    ]
    for scene in SPARSE_VIEWS:
        lines += gradient_section(scene, results) + [""]
    lines += [
        f"## Table I analog: lego, {TABLE1_VIEWS} views, 1–4 agents",
        "",
        "Same settings, seed 0; the views are split evenly (spatial partition). The paper's "
        "Table I is on Eyeful Tower scenes; its Apartment column is given for the trend only. "
        "Wall seconds are training time on this shared 2-core machine, where all agents share "
        "the two cores.",
        "",
        *table1(results),
        "",
        "## Commands of every job",
        "",
        "```",
        *commands,
        "```",
        "",
    ]
    return "\n".join(lines)
