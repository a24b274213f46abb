"""Tables and plots of benchmarks/throughput.py, from its record of finished runs.

python benchmarks/throughput_report.py      # rewrite the report from benchmarks/runs/throughput
"""

from __future__ import annotations

import json
import shlex
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from common import REPO, machine_block  # noqa: E402

from ddnerf.eval.report import read_metrics  # noqa: E402
from ddnerf.io import write_text  # noqa: E402

STEADY_FROM = 20  # throughput is measured over the rounds after this one


def per_round(res: dict) -> dict:
    """Mean over agents of seconds per round (compute, comm, wait, the rest) and of rays per
    second per agent, over the rounds after STEADY_FROM (the fast field's occupancy grid has
    settled by then)."""
    rows = read_metrics(Path(res["dir"]) / "metrics.jsonl")
    cfg, agents = res["config"], res["agents"]
    last = max(r["round"] for r in rows)
    rounds = last - STEADY_FROM
    after = [r for r in rows if r["round"] > STEADY_FROM]
    times = {
        k: sum(r[k] for r in after) / agents / rounds for k in ("compute_s", "comm_s", "wait_s")
    }
    clock = {(r["round"], r["agent"]): r["train_s"] for r in rows}
    wall = sum(clock[last, a] - clock[STEADY_FROM, a] for a in range(agents)) / agents / rounds
    times["other_s"] = max(wall - sum(times.values()), 0.0)
    steps = cfg["algorithm"]["primal_steps"]
    times["rays_per_s"] = steps * cfg["train"]["batch_rays"] / times["compute_s"]
    times["step_s"] = times["compute_s"] / steps
    return times


def throughput_table(runs: list[dict]) -> tuple[str, list[dict]]:
    lines = [
        "| model | agents | threads each | rays/s per agent | compute s/round | comm s/round | "
        "wait s/round | other s/round | field GFLOP/s | matmul GFLOP/s | field / matmul |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    rows = []
    for res in runs:
        t = per_round(res)
        fl = res["flops"]
        field = fl["flops_per_step"] / t["step_s"] / 1e9
        mm = sum(fl["matmul_gflops"]) / len(fl["matmul_gflops"])
        rows.append({"model": res["model_name"], "n": res["n"], **t, "field": field, "mm": mm})
        lines.append(
            f"| {res['model_name']} | {res['n']} | {fl['threads']} | {t['rays_per_s']:.0f} | "
            f"{t['compute_s']:.3f} | {t['comm_s']:.3f} | {t['wait_s']:.3f} | {t['other_s']:.3f} | "
            f"{field:.2f} | {mm:.2f} | {field / mm:.0%} |"
        )
    return "\n".join(lines), rows


def plot_throughput(rows: list[dict], path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for model in dict.fromkeys(r["model"] for r in rows):
        mine = [r for r in rows if r["model"] == model]
        axes[0].plot([r["n"] for r in mine], [r["rays_per_s"] for r in mine], "o-", label=model)
    axes[0].set(xlabel="agents on 2 cores", ylabel="rays/s per agent", yscale="log")
    axes[0].legend()
    labels = [f"{r['model']}\n{r['n']}" for r in rows]
    bottom = [0.0] * len(rows)
    for key, colour in (("compute_s", "C0"), ("comm_s", "C1"), ("wait_s", "C3"), ("other_s", "C7")):
        values = [r[key] for r in rows]
        axes[1].bar(labels, values, bottom=bottom, color=colour, label=key.removesuffix("_s"))
        bottom = [b + v for b, v in zip(bottom, values)]
    axes[1].set(ylabel="seconds per round", yscale="log")
    axes[1].legend(fontsize=7)
    axes[1].tick_params(axis="x", labelsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def profile_section(profiles: dict) -> str:
    out = []
    for model, prof in profiles.items():
        out.append(
            f"**{model}**: {prof['ms_per_step']:.1f} ms per step under the profiler "
            f"({prof['threads']} threads)\n"
        )
        out.append("| operator | self ms per step | share | calls per step |")
        out.append("|---|---|---|---|")
        for name, ms, pct, calls in prof["top"]:
            out.append(f"| `{name}` | {ms:.2f} | {pct:.1f} % | {calls} |")
        out.append("")
    return "\n".join(out)


def curve(res: dict) -> list[tuple[float, float]]:
    """(train seconds, worst agent's test PSNR) at every evaluated round."""
    rows = [r for r in read_metrics(Path(res["dir"]) / "metrics.jsonl") if "psnr" in r]
    by_round: dict[int, list[dict]] = {}
    for r in rows:
        by_round.setdefault(r["round"], []).append(r)
    return [
        (max(r["train_s"] for r in rs), min(r["psnr"] for r in rs))
        for _, rs in sorted(by_round.items())
    ]


def time_to(points: list[tuple[float, float]], target: float) -> float | None:
    """The first training time at which the PSNR reached ``target`` (None: never)."""
    return next((t for t, p in points if p >= target), None)


def time_section(runs: list[dict], path: Path) -> str:
    by = {(r["model_name"], r["n"]): r for r in runs}
    lines = [
        "| agents | small: final PSNR (worst agent) | small: train s | fast: s to that PSNR | "
        "speed-up | fast: final PSNR | fast: train s |",
        "|---|---|---|---|---|---|---|",
    ]
    gaps = {}
    fig, ax = plt.subplots(figsize=(6, 3.8))
    for n in (1, 3):
        small, fast = by.get(("small", n)), by.get(("fast", n))
        if small is None or fast is None:
            continue
        s_pts, f_pts = curve(small), curve(fast)
        target, s_time = s_pts[-1][1], s_pts[-1][0]
        hit = time_to(f_pts, target)
        speed = f"{s_time / hit:.1f}x" if hit else "not reached"
        lines.append(
            f"| {n} | {target:.2f} | {s_time:.0f} | {hit:.0f} | {speed} | "
            f"{f_pts[-1][1]:.2f} | {f_pts[-1][0]:.0f} |"
            if hit
            else f"| {n} | {target:.2f} | {s_time:.0f} | – | {speed} | {f_pts[-1][1]:.2f} | "
            f"{f_pts[-1][0]:.0f} |"
        )
        gaps[n] = {"small": s_pts[-1][1], "fast": f_pts[-1][1]}
        style = "-" if n == 1 else "--"
        name = "centralized" if n == 1 else "3 C-ADMM agents (worst)"
        ax.plot(*zip(*s_pts), "C0" + style, marker=".", label=f"small, {name}")
        ax.plot(*zip(*f_pts), "C1" + style, marker=".", label=f"fast, {name}")
    ax.set(xlabel="training seconds (evaluations excluded)", ylabel="test PSNR dB", xscale="log")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    if 1 in gaps and 3 in gaps:
        lines.append("")
        for model in ("small", "fast"):
            gap = gaps[3][model] - gaps[1][model]
            lines.append(
                f"- {model}: worst C-ADMM agent minus centralized at the end of its budget: "
                f"{gap:+.2f} dB"
            )
    return "\n".join(lines)


def codec_section(runs: list[dict], path: Path) -> str:
    base = {r["seed"]: r for r in runs if r["codec"] == "none"}
    lines = [
        "| codec | seed | bytes per message | MB sent per agent | fewer bytes than none | "
        "mean PSNR | ΔPSNR vs none (same seed) | worst agent |",
        "|---|---|---|---|---|---|---|---|",
    ]
    points = []
    for res in runs:
        ref = base.get(res["seed"])
        sent = sent_per_agent(res)
        psnr = res["mean"]["psnr"]
        delta = f"{psnr - ref['mean']['psnr']:+.2f}" if ref else "–"
        worst = min(a["psnr"] for a in res["per_agent"])
        ratio = sent_per_agent(ref) / sent if ref else float("nan")
        lines.append(
            f"| {res['codec']} | {res['seed']} | {res['communication']['message_bytes']} | "
            f"{sent / 1e6:.1f} | {ratio:.2f}x | {psnr:.2f} | {delta} | {worst:.2f} |"
        )
        points.append((sent / 1e6, psnr, res["codec"], res["seed"]))
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for mb, psnr, name, seed in points:
        ax.scatter(mb, psnr, marker="o" if seed == 0 else "x", color="C0" if seed == 0 else "C1")
        if seed == 0:
            ax.annotate(name, (mb, psnr), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set(xlabel="MB sent per agent (log)", ylabel="mean test PSNR dB", xscale="log")
    ax.set_title("o: seed 0, x: seed 1", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return "\n".join(lines)


def sent_per_agent(res: dict) -> float:
    return sum(a["bytes_sent"] for a in res["per_agent"]) / len(res["per_agent"])


def overlap_section(runs: list[dict]) -> str:
    lines = [
        "| comm.overlap | train s | s per round | compute s/round | comm s/round | "
        "wait s/round | mean PSNR |",
        "|---|---|---|---|---|---|---|",
    ]
    for res in runs:
        agents, rounds = res["per_agent"], res["rounds"]
        split = {
            k: sum(a[k] for a in agents) / len(agents) / rounds
            for k in ("compute_s", "comm_s", "wait_s")
        }
        lines.append(
            f"| {str(res['overlap']).lower()} | {res['wall_s']:.0f} | "
            f"{res['wall_s'] / rounds:.2f} | "
            f"{split['compute_s']:.2f} | {split['comm_s']:.2f} | {split['wait_s']:.2f} | "
            f"{res['mean']['psnr']:.2f} |"
        )
    if len(runs) == 2:
        off, on = runs
        lines.append("")
        lines.append(
            f"Overlap saves {1 - on['wall_s'] / off['wall_s']:.0%} of the training time "
            f"({off['wall_s']:.0f} s -> {on['wall_s']:.0f} s) for "
            f"{on['mean']['psnr'] - off['mean']['psnr']:+.2f} dB."
        )
    return "\n".join(lines)


def commands(runs: list[dict], data: str) -> list[str]:
    out = []
    for res in runs:
        overrides = [o.replace(data, "DATA") if data else o for o in res["overrides"]]
        out.append("    python -m ddnerf.train " + shlex.join(overrides))
    return out


def write_report(record: dict, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    data = record.get("data", "")
    parts = [
        "# Speed: throughput, profile, small vs fast, codecs, overlap",
        "",
        "Produced by `python benchmarks/throughput.py --data DATA` (do not edit by hand; "
        "`python benchmarks/throughput_report.py` rewrites it from the runs). DATA holds "
        "nerf_synthetic/lego; every job trains on lego at 100×100 on this machine's cores, "
        "each agent a process with its share of the threads. The parts can run in separate "
        "invocations (`--parts`); the machine block is the last one's, and the list at the end "
        "names every invocation.",
        "",
        machine_block(record["machine"]),
        "",
    ]
    sections = []
    if record.get("throughput"):
        table, rows = throughput_table(record["throughput"])
        plot_throughput(rows, out / "throughput.png")
        sections += [
            "## Throughput per agent",
            "",
            "40 rounds × 5 steps × 1024 rays per agent, measured over rounds "
            f"{STEADY_FROM + 1}–40. "
            "1 agent is centralized, 2–4 are C-ADMM on a ring. *wait*: blocked until a "
            "neighbour's message arrived; *comm*: the rest of the exchange (encoding, copies, "
            "the dual update); *other*: bookkeeping and the per-round snapshot. *field GFLOP/s*: "
            "the matrix FLOPs of one training step of agent 0's trained field (forward and "
            "backward, torch FlopCounterMode) over the measured step time; *matmul GFLOP/s*: "
            "the same matrix shapes multiplied in as many concurrent processes as agents, "
            "with the same threads each, in the same invocation.",
            "",
            table,
            "",
            "![throughput](throughput.png)",
            "",
        ]
    if record.get("profile"):
        sections += ["## Where a step's time goes (torch.profiler, 10 steps)", "",
                     profile_section(record["profile"])]
    if record.get("time"):
        sections += [
            "## Time to PSNR: small vs fast",
            "",
            "Both at the foundation benchmark's lego budget, 200 rounds × 5 steps of 1024 rays "
            "per agent. small: Adam 5e-3 → 5e-4, C-ADMM ρ 1e-3; fast: `+experiment=fast`, Adam "
            "1e-2 → 1e-3, ρ 1e-4. Test PSNR on 8 views every 20 (small) or 5 (fast) rounds, "
            "of the worst agent; training seconds exclude those evaluations.",
            "",
            time_section(record["time"], out / "time_to_psnr.png"),
            "",
            "![time to PSNR](time_to_psnr.png)",
            "",
        ]
    if record.get("codecs"):
        sections += [
            "## Codecs (3 C-ADMM agents, model=fast, 100 rounds)",
            "",
            codec_section(record["codecs"], out / "codecs.png"),
            "",
            "![codecs](codecs.png)",
            "",
        ]
    if record.get("overlap"):
        sections += [
            "## Overlap under a 10 Mbit/s, 20 ms emulated link (3 C-ADMM agents, model=fast)",
            "",
            overlap_section(record["overlap"]),
            "",
        ]
    runs = [r for key in ("throughput", "time", "codecs", "overlap") for r in record.get(key, [])]
    sections += ["## Commands", "", *commands(runs, data), ""]
    minutes = record.get("minutes", {})
    sections.append(
        "Invocations: " + "; ".join(f"{k}: {v:.1f} min" for k, v in minutes.items()) + "."
    )
    write_text(out / "report.md", "\n".join(parts + sections) + "\n")


if __name__ == "__main__":
    saved = REPO / "benchmarks" / "runs" / "throughput" / "record.json"
    if not saved.exists():
        sys.exit(f"{saved} not found: run benchmarks/throughput.py first")
    write_report(json.loads(saved.read_text()), REPO / "benchmarks" / "results" / "throughput")
