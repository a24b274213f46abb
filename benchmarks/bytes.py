"""Fewer bytes: what each wire stage saves against float32 C-ADMM, and what it costs in PSNR.

    python benchmarks/bytes.py                                   # procedural scene, fast + small
    python benchmarks/bytes.py --scenes procedural,lego --data PATH
    python benchmarks/bytes.py --reuse                           # keep finished runs
    python benchmarks/bytes.py --report-only --scenes procedural,lego   # rewrite the report from
                                                                 # finished runs, list the rest

Per scene and model, 3-agent C-ADMM on a ring, the same seeds with float32 messages and with
``comm=lean`` (int4 changes with error feedback, then zstd, then the event trigger); on the
first seed also int4 + zstd, which splits the saving into each stage's share (int4's own is
its fixed wire size, ``codecs.wire_bytes``, so it needs no run).
The cost is the mean over seeds of the PSNR difference to float32 with the same seed. Writes
benchmarks/results/bytes.md; run folders go under benchmarks/runs/bytes/.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path
from statistics import mean
from typing import Any

from common import (
    REPO,
    default_data_root,
    machine,
    machine_block,
    resolved,
    run_job,
    scenes_of,
)

from ddnerf.comm.codecs import wire_bytes
from ddnerf.comm.exchange import HEADER_BYTES
from ddnerf.eval.report import write_text_atomic
from ddnerf.eval.traffic import format_break_even, paper_scale

OUT = REPO / "benchmarks" / "results" / "bytes.md"
RUNS = REPO / "benchmarks" / "runs" / "bytes"
TARGET_RATIO, TARGET_DB = 16.0, 0.3

CONFIGS = {
    "float32": [],
    "lean": ["comm=lean"],
    "int4+zstd": ["comm.compress=int4", "comm.entropy=zstd"],
    "lean@0.3": ["comm=lean", "comm.trigger_threshold=0.3"],
}
"""Each wire setting by name; ``float32`` and ``lean`` run on every seed, ``int4+zstd`` on the
first seed only (each stage's share). ``lean@0.3`` is comm=lean's first threshold: its runs are
reported where their folders exist, and never started (0.3 cost more than 0.3 dB)."""
KEPT_ONLY = {"lean@0.3"}

MODELS = {"fast": ["+experiment=fast"], "small": ["model=small"]}


def scene_overrides(scene: str, data: Path) -> list[str]:
    """The procedural scene as built in, or lego at 100×100 (downscale 2 of the 200×200 copy)."""
    if scene == "procedural":
        return ["dataset=procedural"]
    root = data / "nerf_synthetic" / "lego"
    return ["dataset=blender", f"dataset.root={root}", "dataset.downscale=2"]


def jobs(scenes: list[str], models: list[str], seeds: list[int], common: list[str], data: Path):
    """``(name, scene, model, config, seed, overrides)`` of every run: model by model, scene by
    scene, seed by seed, so that the first model's table is whole first."""
    out = []
    for model in models:
        for scene in scenes:
            for seed in seeds:
                for config, extra in CONFIGS.items():
                    name = f"{scene}-{model}-{config}-s{seed}"
                    if config == "int4+zstd" and seed != seeds[0]:
                        continue
                    if config in KEPT_ONLY and not (RUNS / name / "results.json").exists():
                        continue
                    overrides = [
                        *MODELS[model], *scene_overrides(scene, data), *common, *extra,
                        f"seed={seed}",
                    ]
                    out.append((name, scene, model, config, seed, overrides))
    return out


def received(results: dict[str, Any]) -> float:
    """Bytes one agent received in the run, mean over agents (headers included)."""
    return mean(results["communication"]["total_received"])


def summarise(rows: list[tuple[str, str, str, int, dict]]) -> list[dict[str, Any]]:
    """One line per (scene, model, config): seeds, mean PSNR, the mean paired PSNR change and
    the byte ratio against float32 with the same seeds."""
    by_key: dict[tuple[str, str, str], dict[int, dict]] = {}
    for scene, model, config, seed, res in rows:
        by_key.setdefault((scene, model, config), {})[seed] = res
    out = []
    for (scene, model, config), runs in by_key.items():
        base = by_key.get((scene, model, "float32"), {})
        seeds = sorted(s for s in runs if s in base)
        if not seeds:
            continue
        psnr = [runs[s]["mean"]["psnr"] for s in seeds]
        delta = [runs[s]["mean"]["psnr"] - base[s]["mean"]["psnr"] for s in seeds]
        ratio = sum(received(base[s]) for s in seeds) / sum(received(runs[s]) for s in seeds)
        first = received(base[seeds[0]]) / received(runs[seeds[0]])
        out.append(
            {
                "scene": scene,
                "model": model,
                "config": config,
                "seeds": seeds,
                "psnr": mean(psnr),
                "delta_db": mean(delta),
                "received_mb": mean(received(runs[s]) for s in seeds) / 1e6,
                "ratio": ratio,
                "first_seed_ratio": first,
                "params": runs[seeds[0]]["model_bytes"] // 4,
            }
        )
    return out


def verdict(row: dict[str, Any]) -> str:
    if row["config"] == "float32":
        return "baseline"
    met = row["ratio"] >= TARGET_RATIO and row["delta_db"] >= -TARGET_DB
    return "met" if met else "not met"


def int4_ratio(params: int) -> float:
    """float32 message bytes over int4 message bytes, headers included (both fixed sizes)."""
    return (HEADER_BYTES + 4 * params) / (HEADER_BYTES + wire_bytes("int4", params))


def shares(summary: list[dict[str, Any]], scene: str, model: str, params: int) -> list[str]:
    """Each stage's factor on the first seed: int4 over float32, zstd over int4, the trigger
    over int4 + zstd (the product is lean's ratio on that seed)."""
    mine = [r for r in summary if (r["scene"], r["model"]) == (scene, model)]
    ratio = {r["config"]: r["first_seed_ratio"] for r in mine}
    if not all(k in ratio for k in ("int4+zstd", "lean")):
        return []
    ratio["int4"] = int4_ratio(params)
    return [
        f"- {scene}, {model}: int4 {ratio['int4']:.2f}×, then zstd "
        f"{ratio['int4+zstd'] / ratio['int4']:.2f}×, then the trigger "
        f"{ratio['lean'] / ratio['int4+zstd']:.2f}×: {ratio['lean']:.1f}× in all on the first "
        f"seed ({params} parameters; int4's factor is its fixed wire size)"
    ]


def report(
    rows,
    summary,
    commands: list[str],
    info: dict[str, str],
    common: list[str],
    missing: list[str] = (),
    invocation: str = "",
) -> str:
    lines = [
        "# Fewer bytes: the wire stages against float32 C-ADMM",
        "",
        "Generated by `benchmarks/bytes.py`; do not edit the numbers by hand.",
        "",
        "## Machine",
        "",
        machine_block(info),
        "- shared with other jobs (2 cores for several workers at once)",
        "",
        "## Protocol",
        "",
        "3-agent C-ADMM on a ring; every job: " + " ".join(f"`{c}`" for c in common) + ". ",
        f"Target: at least {TARGET_RATIO:.0f}× fewer bytes received than float32 messages at a "
        f"PSNR cost of at most {TARGET_DB} dB, the cost the mean over seeds of each seed's "
        "difference to float32 with the same seed. `lean` is `comm=lean` (conf/comm/lean.yaml).",
        "",
        "## Results",
        "",
        "| scene | model | config | seeds | PSNR dB | Δ vs float32 dB | received per agent MB "
        "| × fewer bytes | target |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in summary:
        lines.append(
            f"| {r['scene']} | {r['model']} | {r['config']} | {','.join(map(str, r['seeds']))} | "
            f"{r['psnr']:.2f} | {r['delta_db']:+.2f} | {r['received_mb']:.3f} | "
            f"{r['ratio']:.1f} | {verdict(r)} |"
        )
    lines += ["", "## Each stage's share (first seed)", ""]
    for r in summary:
        if r["config"] == "float32":
            lines += shares(summary, r["scene"], r["model"], r["params"])
    lines += ["", "## Break-even (lean, first seed, as every run prints it)", ""]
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


def finished(run_dir: Path, overrides: list[str]) -> bool:
    """Whether ``run_dir`` holds a finished run of exactly this job's config."""
    done = run_dir / "results.json"
    config = resolved([*overrides, "train.progress=false"])
    return done.exists() and json.loads(done.read_text())["config"] == config


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=default_data_root())
    parser.add_argument("--scenes", default="procedural", help="procedural,lego")
    parser.add_argument("--models", default="fast,small")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--rounds", type=int, default=30)
    parser.add_argument("--reuse", action="store_true", help="keep finished runs, same config")
    parser.add_argument(
        "--report-only", action="store_true", help="start no run: report the finished ones"
    )
    args = parser.parse_args()
    scenes, models = scenes_of(args), args.models.split(",")
    unknown = [m for m in models if m not in MODELS]
    if unknown:
        sys.exit(f"--models: {unknown[0]!r} is not one of {', '.join(MODELS)}")
    seeds = [int(s) for s in args.seeds.split(",")]
    common = [f"train.rounds={args.rounds}", "train.log_every=10"]
    rows, commands, missing = [], [], []
    invocation = shlex.join(["python", "benchmarks/bytes.py", *sys.argv[1:]])
    todo = jobs(scenes, models, seeds, common, args.data)
    for i, (name, scene, model, config, seed, overrides) in enumerate(todo):
        print(f"[{i + 1}/{len(todo)}] {name}", flush=True)
        if args.report_only and not finished(RUNS / name, overrides):
            missing.append(name)
            continue
        reuse = args.reuse or args.report_only or config in KEPT_ONLY
        res = run_job(overrides, RUNS / name, reuse=reuse)
        rows.append((scene, model, config, seed, res))
        commands.append(shlex.join(["python", "-m", "ddnerf.train", *overrides]))
        left = missing + [n for n, *_ in todo[i + 1 :]]
        text = report(rows, summarise(rows), commands, machine(), common, left, invocation)
        write_text_atomic(OUT, text.replace(str(args.data), "PATH"))  # after every run
    text = report(rows, summarise(rows), commands, machine(), common, missing, invocation)
    write_text_atomic(OUT, text.replace(str(args.data), "PATH"))
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
