"""Foundation benchmark: centralized vs independent vs C-ADMM, 3 agents, spatial split, ring.

    python benchmarks/foundation.py                      # lego (if found) and the procedural scene
    python benchmarks/foundation.py --data PATH --scenes lego

Every algorithm gets the same rounds × primal_steps optimiser steps per agent. Writes
benchmarks/results/foundation.md (and the run folders under benchmarks/runs/).
"""

from __future__ import annotations

import argparse
import shlex
import shutil
import sys
import time
from pathlib import Path

from common import REPO, default_data_root, machine, machine_block, run_job, scenes_of

ALGORITHMS = ("centralized", "independent", "cadmm")


def scene_overrides(scene: str, data: Path) -> list[str]:
    """lego at 100×100 (downscale 2 of the 200×200 copy) gets 200 rounds; the procedural scene
    runs its defaults (the run a new user gets from the bare command)."""
    if scene == "lego":
        root = data / "nerf_synthetic" / "lego"
        return [
            "dataset=blender",
            f"dataset.root={root}",
            "dataset.downscale=2",
            "train.rounds=200",
        ]
    return ["dataset=procedural"]


def rows_for(scene: str, algo: str, res: dict) -> list[str]:
    out = []
    ran = f"earlier run, {res['reused']}" if "reused" in res else "this run"
    for a in res["per_agent"]:
        out.append(
            f"| {scene} | {algo} | {a['rank']} | {len(a['train_views'])} | {a['psnr']:.2f} | "
            f"{a['ssim']:.3f} | {res['wall_s']:.0f} | {a['bytes_sent'] / 1e6:.1f} | "
            f"{a['bytes_received'] / 1e6:.1f} | {ran} |"
        )
    return out


def verdict(scene: str, res: dict[str, dict]) -> str:
    cen = res["centralized"]["mean"]["psnr"]
    ind = [a["psnr"] for a in res["independent"]["per_agent"]]
    cad = [a["psnr"] for a in res["cadmm"]["per_agent"]]
    lines = [
        f"**{scene}**: centralized {cen:.2f} dB; independent agents "
        f"{min(ind):.2f}–{max(ind):.2f} dB; C-ADMM agents {min(cad):.2f}–{max(cad):.2f} dB.",
        f"- worst C-ADMM agent minus best independent agent: {min(cad) - max(ind):+.2f} dB",
        f"- worst C-ADMM agent minus centralized: {min(cad) - cen:+.2f} dB "
        f"({'within' if cen - min(cad) <= 1.5 else 'NOT within'} 1.5 dB)",
    ]
    if "job_wall_s" in res["cadmm"]:
        lines.append(
            f"- the C-ADMM job end to end (start-up, training, evaluation, report): "
            f"{res['cadmm']['job_wall_s'] / 60:.1f} min"
        )
    return "\n".join(lines)


# What nerf-pytorch (the paper's NeRF base) gives on this machine class, as measured for
# DESIGN.md §6: lego 100×100, one process, all 100 views, 4×128 coarse + fine, 32+32 samples,
# 1024 rays, 2 threads, 0.48 s per iteration, PSNR on the same 8 test views r_0, r_25, …, r_175.
# Quoted, not re-measured by this script.
NERF_PYTORCH_REFERENCE = {500: 15.6, 1000: 19.7, 2000: 21.4, 2932: 22.2}
NERF_PYTORCH_S_PER_ITER = 0.48


def reference(res: dict) -> str:
    iters, psnr, wall = res["iterations"], res["mean"]["psnr"], res["wall_s"]
    ref = NERF_PYTORCH_REFERENCE
    at = max(k for k in ref if k <= iters)
    reach = min((k for k, v in ref.items() if v >= psnr), default=None)
    lines = [
        f"ddnerf centralized on lego: **{psnr:.2f} dB after {iters} iterations in {wall:.0f} s** "
        f"({wall / iters:.2f} s per iteration; model `{res['config']['model']['name']}`).",
        f"- nerf-pytorch reference (DESIGN.md §6, quoted): {ref[at]:.1f} dB after {at} "
        f"iterations ({at * NERF_PYTORCH_S_PER_ITER:.0f} s); "
        + (
            f"it needs {reach} iterations ({reach * NERF_PYTORCH_S_PER_ITER / 60:.0f} min) to "
            f"reach {ref[reach]:.1f} dB, {reach * NERF_PYTORCH_S_PER_ITER / wall:.1f}× "
            "ddnerf's wall time to this PSNR."
            if reach
            else "it never reaches this PSNR within its 25-minute run."
        ),
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=default_data_root())
    parser.add_argument("--scenes", default="lego,procedural")
    parser.add_argument(
        "--out", type=Path, default=REPO / "benchmarks" / "results" / "foundation.md"
    )
    parser.add_argument(
        "--reuse",
        action="store_true",
        help="read finished run folders whose resolved config is the same",
    )
    parser.add_argument("extra", nargs="*", help="more Hydra overrides for every job")
    args = parser.parse_args()
    scenes = scenes_of(args)
    info = machine()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    table = [
        "| scene | algorithm | agent | views | PSNR dB | SSIM | wall s | MB sent | MB recv | ran |"
    ]
    table.append("|---|---|---|---|---|---|---|---|---|---|")
    verdicts, commands, pictures, budgets = [], [], [], {}
    t0 = time.perf_counter()
    for scene in scenes:
        results = {}
        for algo in ALGORITHMS:
            overrides = scene_overrides(scene, args.data) + [f"algorithm={algo}", *args.extra]
            run_dir = REPO / "benchmarks" / "runs" / f"foundation-{scene}-{algo}"
            results[algo] = run_job(overrides, run_dir, args.reuse)
            commands.append("python -m ddnerf.train " + shlex.join(overrides))
            table += rows_for(scene, algo, results[algo])
            grid = args.out.parent / f"foundation-{scene}-{algo}.png"
            shutil.copyfile(run_dir / "renders.png", grid)
            pictures.append(f"![{scene} {algo}]({grid.name})  \n*{scene}, {algo}*")
        verdicts.append(verdict(scene, results))
        cfg = results["cadmm"]["config"]
        budgets[scene] = (cfg["train"]["rounds"], cfg["algorithm"]["primal_steps"])
        if scene == "lego":
            verdicts.append(reference(results["centralized"]))
    cfg = results["cadmm"]["config"]
    text = [
        "# Foundation benchmark: centralized vs independent vs C-ADMM",
        "",
        "Produced by `python benchmarks/foundation.py " + shlex.join(sys.argv[1:]) + "`"
        " (do not edit by hand).",
        "",
        machine_block(info),
        "",
        "3 agents, spatial partition of the training cameras (each agent sees one third of the "
        "azimuths), ring topology. Within a scene every algorithm takes the same rounds × B "
        "steps per agent ("
        + ", ".join(f"{sc}: {r} rounds × {b}" for sc, (r, b) in budgets.items())
        + "); centralized is one agent with every view. Test PSNR/SSIM are means over the same "
        f"{len(results['cadmm']['test_views'])} held-out test views for every agent. "
        "`wall s` runs from an agent's start to the end of its training (3 agents share the "
        "2 cores). DATA is the folder given as `--data`.",
        "",
        *table,
        "",
        *verdicts,
        "",
        f"This invocation took {(time.perf_counter() - t0) / 60:.1f} min.",
        "",
        "## Renders (top row: ground truth; then one row per agent, test views left to right)",
        "",
        *pictures,
        "",
        "## Commands",
        "",
        *[f"    {c}" for c in commands],
        "",
        "## Resolved config of the last C-ADMM job",
        "",
        "```json",
        __import__("json").dumps(cfg, indent=1),
        "```",
    ]
    # the data folder is the reader's own: write it as DATA, not as this machine's path
    args.out.write_text("\n".join(text).replace(str(args.data), "DATA") + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
