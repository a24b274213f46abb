"""Fewer bytes: what each wire stage saves against float32 C-ADMM, what it costs in PSNR, and
what a slow link costs in time.

    python benchmarks/bytes.py                                   # procedural scene, fast + small
    python benchmarks/bytes.py --scenes procedural,lego --data PATH
    python benchmarks/bytes.py --reuse                           # keep finished runs
    python benchmarks/bytes.py --report-only --scenes procedural,lego   # rewrite the report from
                                                                 # finished runs, list the rest

Per scene and model, 3-agent C-ADMM on a ring at each model's own round budget, the same seeds
with float32 messages, with int4 + zstd and with ``comm=lean``; on the procedural scene the
seed also draws the scene (``dataset.scene_seed``), so the seeds are different scenes. The
cost is the PSNR difference to float32 with the same seed, mean and worst over the seeds.
``--slow-link`` configs run again on an emulated link of 10 Mbit/s and 20 ms per message
(``comm.bandwidth_mbps=10 comm.latency_ms=20``): the report sets their wall time against the
same config's on loopback, seed by seed. Writes benchmarks/results/bytes.md (``--out`` names
another file); run folders go under benchmarks/runs/bytes/.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from statistics import mean
from typing import Any

from common import (
    REPO,
    default_data_root,
    finished,
    machine,
    machine_block,
    run_job,
    scenes_of,
)

from ddnerf.comm import HEADER_BYTES
from ddnerf.comm.codecs import CodecSpec, wire_bytes
from ddnerf.eval.traffic import format_break_even, paper_scale
from ddnerf.io import write_text

OUT = REPO / "benchmarks" / "results" / "bytes.md"
RUNS = REPO / "benchmarks" / "runs" / "bytes"
TARGET_RATIO, TARGET_DB = 16.0, 0.3
TARGET_SLOWDOWN = 1.2

CONFIGS = {
    "float32": [],
    "int4+zstd": ["comm.compress=int4", "comm.entropy=zstd"],
    "lean": ["comm=lean"],
}
"""Each wire setting by name. ``int4+zstd`` (int4's full range) runs on the first seed only:
against ``lean`` it is the share of what ``comm=lean`` adds (int4's own share is its fixed wire
size, so it needs no run)."""
FIRST_SEED_ONLY = {"int4+zstd"}

SLOW_LINK = ["comm.bandwidth_mbps=10", "comm.latency_ms=20"]
SLOW = ", slow link"
"""A config's name with this suffix runs on the emulated slow link."""

MODELS = {"fast": ["+experiment=fast"], "small": ["model=small"]}


def scene_overrides(scene: str, data: Path, seed: int) -> list[str]:
    """The procedural scene drawn from ``seed``, or lego at 100×100 (downscale 2 of the 200×200
    copy)."""
    if scene == "procedural":
        return ["dataset=procedural", f"dataset.scene_seed={seed}"]
    root = data / "nerf_synthetic" / "lego"
    return ["dataset=blender", f"dataset.root={root}", "dataset.downscale=2"]


def jobs(scenes, models, seeds, common, data: Path, slow: list[str], tag: str = ""):
    """``(name, scene, model, config, seed, overrides)`` of every run: model by model, scene by
    scene, seed by seed, so that the first model's table is whole first. ``tag`` ends every
    run's name (``-r80`` for ``--rounds 80``: a budget of its own, a folder of its own)."""
    configs = {**CONFIGS, **{c + SLOW: [*CONFIGS[c], *SLOW_LINK] for c in slow}}
    out = []
    for model in models:
        for scene in scenes:
            for seed in seeds:
                for config, extra in configs.items():
                    if config in FIRST_SEED_ONLY and seed != seeds[0]:
                        continue
                    name = f"{scene}-{model}-{config.replace(SLOW, '-slow')}-s{seed}{tag}"
                    overrides = [
                        *MODELS[model], *scene_overrides(scene, data, seed), *common, *extra,
                        f"seed={seed}",
                    ]
                    out.append((name, scene, model, config, seed, overrides))
    return out


def received(results: dict[str, Any]) -> float:
    """Bytes one agent received in the run, mean over agents (headers included)."""
    return mean(results["communication"]["total_received"])


def worst_psnr(results: dict[str, Any]) -> float:
    """The PSNR of the team's worst agent."""
    return min(a["psnr"] for a in results["per_agent"])


def summarise(rows: list[tuple[str, str, str, int, dict]], against=None) -> list[dict[str, Any]]:
    """One line per (scene, model, config): its seeds, mean PSNR, the PSNR change to the
    baseline with the same seed (mean and worst over seeds), the byte ratio and the wall-time
    ratio. The baseline is float32 on loopback, or with ``against=loopback`` the same config
    without the slow link."""
    by_key: dict[tuple[str, str, str], dict[int, dict]] = {}
    for scene, model, config, seed, res in rows:
        by_key.setdefault((scene, model, config), {})[seed] = res
    out = []
    for (scene, model, config), runs in by_key.items():
        if (against == "loopback") != config.endswith(SLOW):
            continue
        ref = config.removesuffix(SLOW) if against == "loopback" else "float32"
        base = by_key.get((scene, model, ref), {})
        seeds = sorted(s for s in runs if s in base)
        if not seeds:
            continue
        delta = [runs[s]["mean"]["psnr"] - base[s]["mean"]["psnr"] for s in seeds]
        slowdown = [runs[s]["wall_s"] / base[s]["wall_s"] for s in seeds]
        ratio = sum(received(base[s]) for s in seeds) / sum(received(runs[s]) for s in seeds)
        out.append(
            {
                "scene": scene,
                "model": model,
                "config": config,
                "seeds": seeds,
                "psnr": mean(runs[s]["mean"]["psnr"] for s in seeds),
                "worst_agent_psnr": min(worst_psnr(runs[s]) for s in seeds),
                "delta_db": mean(delta),
                "worst_delta_db": min(delta),
                "received_mb": mean(received(runs[s]) for s in seeds) / 1e6,
                "ratio": ratio,
                "first_seed_ratio": received(base[seeds[0]]) / received(runs[seeds[0]]),
                "wall_s": mean(runs[s]["wall_s"] for s in seeds),
                "slowdown": mean(slowdown),
                "worst_slowdown": max(slowdown),
                "params": runs[seeds[0]]["model_bytes"] // 4,
            }
        )
    return out


def verdict(row: dict[str, Any]) -> str:
    if row["config"] == "float32":
        return "baseline"
    met = row["ratio"] >= TARGET_RATIO and row["delta_db"] >= -TARGET_DB
    return "met" if met else "not met"


def slow_verdict(row: dict[str, Any]) -> str:
    met = row["slowdown"] <= TARGET_SLOWDOWN and row["delta_db"] >= -TARGET_DB
    return "met" if met else "not met"


def int4_ratio(params: int) -> float:
    """float32 message bytes over int4 message bytes, headers included (both fixed sizes)."""
    return (HEADER_BYTES + 4 * params) / (HEADER_BYTES + wire_bytes(CodecSpec("int4"), params))


def shares(summary: list[dict[str, Any]], scene: str, model: str, params: int) -> list[str]:
    """Each stage's factor on the first seed: int4 over float32, zstd over int4, comm=lean's
    narrower values over int4 + zstd (the product is lean's ratio on that seed)."""
    mine = [r for r in summary if (r["scene"], r["model"]) == (scene, model)]
    ratio = {r["config"]: r["first_seed_ratio"] for r in mine}
    if not all(k in ratio for k in ("int4+zstd", "lean")):
        return []
    ratio["int4"] = int4_ratio(params)
    return [
        f"- {scene}, {model}: int4 {ratio['int4']:.2f}×, then zstd "
        f"{ratio['int4+zstd'] / ratio['int4']:.2f}×, then comm=lean's five values "
        f"{ratio['lean'] / ratio['int4+zstd']:.2f}×: {ratio['lean']:.1f}× in all on the first "
        f"seed ({params} parameters; int4's factor is its fixed wire size)"
    ]


def results_table(summary: list[dict[str, Any]]) -> list[str]:
    lines = [
        "| scene | model | config | seeds | PSNR dB | worst agent dB | Δ vs float32 dB, mean "
        "/ worst seed | received per agent MB | × fewer bytes | target |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in summary:
        lines.append(
            f"| {r['scene']} | {r['model']} | {r['config']} | {','.join(map(str, r['seeds']))} "
            f"| {r['psnr']:.2f} | {r['worst_agent_psnr']:.2f} | {r['delta_db']:+.2f} / "
            f"{r['worst_delta_db']:+.2f} | {r['received_mb']:.3f} | {r['ratio']:.1f} | "
            f"{verdict(r)} |"
        )
    return lines


def slow_table(slow: list[dict[str, Any]]) -> list[str]:
    if not slow:
        return ["No slow-link run finished (`--slow-link CONFIGS`)."]
    lines = [
        f"Each config on `{' '.join(SLOW_LINK)}` against the same config on loopback, seed by "
        f"seed. Target: at most {TARGET_SLOWDOWN}× the wall time at a cost of at most "
        f"{TARGET_DB} dB. Wall time is the training loop's (`wall_s`).",
        "",
        "| scene | model | config | seeds | wall s | × loopback's, mean / worst seed | Δ vs "
        "loopback dB, mean / worst seed | target |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in slow:
        lines.append(
            f"| {r['scene']} | {r['model']} | {r['config']} | {','.join(map(str, r['seeds']))} "
            f"| {r['wall_s']:.0f} | {r['slowdown']:.2f} / {r['worst_slowdown']:.2f} | "
            f"{r['delta_db']:+.2f} / {r['worst_delta_db']:+.2f} | {slow_verdict(r)} |"
        )
    return lines


def report(rows, commands: list[str], info: dict[str, str], common: list[str], missing=(),
           invocation: str = "") -> str:
    summary, slow = summarise(rows), summarise(rows, against="loopback")
    lines = [
        "# Fewer bytes: the wire stages against float32 C-ADMM",
        "",
        "Generated by `benchmarks/bytes.py`; do not edit the numbers by hand.",
        "",
        "## Machine",
        "",
        machine_block(info),
        "- the jobs ran one at a time (3 agents on 2 cores); short test runs shared the machine "
        "at times, so a wall time is an upper bound",
        "",
        "## Protocol",
        "",
        "3-agent C-ADMM on a ring at each model's own round budget"
        + ("; every job: " + " ".join(f"`{c}`" for c in common) if common else "")
        + ". On the procedural scene each seed is also a different scene "
        "(`dataset.scene_seed`). "
        f"Target: at least {TARGET_RATIO:.0f}× fewer bytes received than float32 messages at a "
        f"PSNR cost of at most {TARGET_DB} dB, the cost the mean over seeds of each seed's "
        "difference to float32 with the same seed. `lean` is `comm=lean` (conf/comm/lean.yaml).",
        "",
        "## Results",
        "",
        *results_table(summary),
        "",
        "## Each stage's share (first seed)",
        "",
    ]
    for r in summary:
        if r["config"] == "float32":
            lines += shares(summary, r["scene"], r["model"], r["params"])
    lines += ["", "## A slow link", "", *slow_table(slow), ""]
    lines += ["## Break-even (lean, first seed, as every run prints it)", ""]
    first = {(r["scene"], r["model"], r["config"]): r["first_seed_ratio"] for r in summary}
    for scene, model, config, seed, res in rows:
        ratio = first.get((scene, model, config))
        if config == "lean" and seed == min(s for *_, s, _ in rows) and ratio:
            # the measured ratio against the float32 run of the same seed
            comm = {**res["communication"], "float32_ratio": ratio}
            comm["paper_scale"] = paper_scale(res["rounds"], ratio)
            lines += [f"{scene}, {model}:", "", "```", *format_break_even(comm), "```", ""]
    lines += ["## Not measured", ""]
    lines += [f"- {name}: not run yet" for name in missing] or ["- nothing: every job ran"]
    reused = sorted({res["reused"] for *_, res in rows if "reused" in res})
    lines += ["", "## Commands", ""]
    if invocation:
        lines += [f"This report: `{invocation}`.", ""]
    if reused:
        lines += [f"Runs kept from earlier calls finished at {', '.join(reused)}.", ""]
    lines += ["```", *commands, "```", ""]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=default_data_root())
    parser.add_argument("--scenes", default="procedural", help="procedural,lego")
    parser.add_argument("--models", default="fast,small")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument(
        "--rounds", type=int, default=None, help="train.rounds (default: each model's budget)"
    )
    parser.add_argument(
        "--slow-link", default="lean", help="configs to run on the slow link too ('' for none)"
    )
    parser.add_argument("--reuse", action="store_true", help="keep finished runs, same config")
    parser.add_argument(
        "--report-only", action="store_true", help="start no run: report the finished ones"
    )
    parser.add_argument("--out", type=Path, default=OUT, help=f"the report (default: {OUT.name})")
    args = parser.parse_args()
    scenes, models = scenes_of(args), args.models.split(",")
    slow = [c for c in args.slow_link.split(",") if c]
    for flag, names, known in (("--models", models, MODELS), ("--slow-link", slow, CONFIGS)):
        unknown = [n for n in names if n not in known]
        if unknown:
            sys.exit(f"{flag}: {unknown[0]!r} is not one of {', '.join(known)}")
    seeds = [int(s) for s in args.seeds.split(",")]
    common = [] if args.rounds is None else [f"train.rounds={args.rounds}"]
    rows, commands, missing = [], [], []
    invocation = shlex.join(["python", "benchmarks/bytes.py", *sys.argv[1:]])
    tag = "" if args.rounds is None else f"-r{args.rounds}"
    todo = jobs(scenes, models, seeds, common, args.data, slow, tag)

    def write(left) -> None:
        text = report(rows, commands, machine(), common, left, invocation)
        write_text(args.out, text.replace(str(args.data), "PATH"))

    for i, (name, scene, model, config, seed, overrides) in enumerate(todo):
        print(f"[{i + 1}/{len(todo)}] {name}", flush=True)
        if args.report_only and not finished(RUNS / name, overrides):
            missing.append(name)
            continue
        res = run_job(overrides, RUNS / name, reuse=args.reuse or args.report_only)
        rows.append((scene, model, config, seed, res))
        commands.append(shlex.join(["python", "-m", "ddnerf.train", *overrides]))
        write(missing + [n for n, *_ in todo[i + 1 :]])  # after every run
    write(missing)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
