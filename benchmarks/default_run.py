"""The default run, as a new user types it, over several scene seeds.

    python benchmarks/default_run.py                        # seeds 0,1,2
    python benchmarks/default_run.py --seeds 0,1 --out benchmarks/results/default_run.md

Each seed is one ``torchrun --nproc_per_node 3 -m ddnerf.train dataset.scene_seed=<seed>``
(the default config otherwise: the fast field and its step sizes, the procedural scene, C-ADMM
on a ring), timed end to end from the launch to the exit, wall clock and CPU seconds of every
process it started (user + system, from ``getrusage`` of the children). The report gives every
agent's held-out PSNR and SSIM per seed, their mean and the worst agent, against the targets
(end to end <= 180 s on 2 cores, every agent >= 25 dB and >= 0.90 SSIM). The Markdown is written
atomically; a run that fails stops the script with its exit code.
"""

from __future__ import annotations

import argparse
import json
import resource
import shlex
import subprocess
import sys
import time
from pathlib import Path

from common import REPO, machine, machine_block

from ddnerf.io import write_atomic

TARGET_S, TARGET_PSNR, TARGET_SSIM = 180.0, 25.0, 0.90


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="0,1,2", help="comma-separated dataset.scene_seed values")
    p.add_argument("--work", type=Path, default=REPO / "outputs" / "default_run")
    p.add_argument(
        "--report-only", action="store_true", help="report the finished runs under --work"
    )
    p.add_argument(
        "--locked",
        action="store_true",
        help="say in the report that it ran under flock /tmp/ddnerf-timing.lock",
    )
    p.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "default_run.md")
    return p.parse_args(argv)


def children_cpu_s() -> float:
    """User + system CPU seconds of every finished child process so far."""
    use = resource.getrusage(resource.RUSAGE_CHILDREN)
    return use.ru_utime + use.ru_stime


def run_seed(seed: int, work: Path) -> dict:
    """One default run of scene ``seed``: its results.json plus ``wall_s`` and ``cpu_s``."""
    run_dir = work / f"seed{seed}"
    if (run_dir / "results.json").exists():
        (run_dir / "results.json").unlink()  # a finished folder would be refused, not rerun
    cmd = ["torchrun", "--nproc_per_node", "3", "-m", "ddnerf.train"]
    cmd += [f"dataset.scene_seed={seed}", "train.progress=false", f"hydra.run.dir={run_dir}"]
    print("$", shlex.join(cmd), flush=True)
    cpu0, t0 = children_cpu_s(), time.perf_counter()
    code = subprocess.run(cmd, cwd=REPO, check=False).returncode
    wall, cpu = time.perf_counter() - t0, children_cpu_s() - cpu0
    if code:
        sys.exit(f"seed {seed}: the run failed with exit code {code}")
    timing = {"seed": seed, "wall_s": wall, "cpu_s": cpu, "cmd": shlex.join(cmd)}
    text = json.dumps(timing)
    write_atomic(run_dir / "timing.json", lambda f: f.write(text.encode()))
    return read_seed(run_dir)


def read_seed(run_dir: Path) -> dict:
    """A finished seed's results.json with its timing.json (``--report-only``)."""
    timing = json.loads((run_dir / "timing.json").read_text())
    return {**json.loads((run_dir / "results.json").read_text()), **timing}  # timing: end to end


def public_command(cmd: str) -> str:
    """The command as a user types it: without the run folder, which is this machine's."""
    return shlex.join(a for a in shlex.split(cmd) if not a.startswith("hydra.run.dir="))


def agents_of(run: dict) -> list[dict]:
    return sorted(run["per_agent"], key=lambda a: a["rank"])


def summary(runs: list[dict]) -> dict[str, float]:
    """Mean and worst over every agent of every seed, and mean and worst end-to-end time."""
    psnr = [a["psnr"] for r in runs for a in agents_of(r)]
    ssim = [a["ssim"] for r in runs for a in agents_of(r)]
    wall = [r["wall_s"] for r in runs]
    return {
        "psnr_mean": sum(psnr) / len(psnr),
        "psnr_worst": min(psnr),
        "ssim_mean": sum(ssim) / len(ssim),
        "ssim_worst": min(ssim),
        "wall_mean": sum(wall) / len(wall),
        "wall_worst": max(wall),
        "cpu_mean": sum(r["cpu_s"] for r in runs) / len(runs),
    }


def verdict(ok: bool) -> str:
    return "met" if ok else "NOT met"


def report(runs: list[dict], info: dict[str, str], locked: bool) -> str:
    s = summary(runs)
    cfg = runs[0]["config"]
    lines = [
        "# The default run over scene seeds",
        "",
        f"Produced by `python benchmarks/default_run.py --seeds "
        f"{','.join(str(r['seed']) for r in runs)}`"
        + (
            ", under `flock /tmp/ddnerf-timing.lock`. Each seed ran"
            if locked
            else ", not under the timing lock (other timed jobs may have run too). Each seed ran"
        ),
        "",
        f"    {public_command(runs[0]['cmd'])}",
        "",
        "with the seed changed. Other jobs may have shared the machine, so the wall-clock times",
        "are upper bounds of what 2 free cores give; the CPU seconds (all processes of the run,",
        "user + system) depend less on the other jobs. A run's time includes building the fused",
        "kernel where no build for this environment was cached (tens of seconds, once).",
        "",
        machine_block(info),
        "",
        f"Config: model={cfg['model']['name']} (lr {cfg['algorithm']['lr']} -> "
        f"{cfg['algorithm']['lr_final']}, rho {cfg['algorithm']['rho']}), "
        f"train.rounds={cfg['train']['rounds']}, algorithm.primal_steps="
        f"{cfg['algorithm'].get('primal_steps')}, train.batch_rays={cfg['train']['batch_rays']}, "
        f"dataset.resolution={cfg['dataset']['resolution']}, "
        f"dataset.train_views={cfg['dataset']['train_views']}.",
        "",
        "| seed | end to end s | CPU s | PSNR dB per agent | SSIM per agent |",
        "|---:|---:|---:|---|---|",
    ]
    for r in runs:
        psnr = " / ".join(f"{a['psnr']:.2f}" for a in agents_of(r))
        ssim = " / ".join(f"{a['ssim']:.3f}" for a in agents_of(r))
        lines.append(f"| {r['seed']} | {r['wall_s']:.0f} | {r['cpu_s']:.0f} | {psnr} | {ssim} |")
    lines += [
        "",
        f"- PSNR: mean {s['psnr_mean']:.2f} dB, worst agent {s['psnr_worst']:.2f} dB "
        f"(target every agent >= {TARGET_PSNR} dB: {verdict(s['psnr_worst'] >= TARGET_PSNR)})",
        f"- SSIM: mean {s['ssim_mean']:.3f}, worst agent {s['ssim_worst']:.3f} "
        f"(target >= {TARGET_SSIM}: {verdict(s['ssim_worst'] >= TARGET_SSIM)})",
        f"- end to end: mean {s['wall_mean']:.0f} s, worst {s['wall_worst']:.0f} s; "
        f"CPU {s['cpu_mean']:.0f} s per run on average "
        f"(target <= {TARGET_S:.0f} s: {verdict(s['wall_worst'] <= TARGET_S)} on this "
        "machine)",
        "",
        f"The test views of the worst seed ({worst_seed(runs)}), each agent's render under the "
        "ground truth:",
        "",
        f"![renders of seed {worst_seed(runs)}]({RENDERS})",
        "",
    ]
    return "\n".join(lines)


RENDERS = "default_run_renders.png"


def worst_seed(runs: list[dict]) -> int:
    """The seed whose worst agent has the lowest PSNR."""
    return min(runs, key=lambda r: min(a["psnr"] for a in r["per_agent"]))["seed"]


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    try:
        seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError:
        sys.stderr.write(f"--seeds={args.seeds!r}: expected comma-separated integers\n")
        return 2
    if args.report_only:
        runs = [read_seed(args.work / f"seed{seed}") for seed in seeds]
    else:
        runs = [run_seed(seed, args.work) for seed in seeds]
    text = report(runs, machine(), args.locked)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    image = (args.work / f"seed{worst_seed(runs)}" / "renders.png").read_bytes()
    write_atomic(args.out.parent / RENDERS, lambda f: f.write(image))
    write_atomic(args.out, lambda f: f.write(text.encode()))
    print(args.out.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
