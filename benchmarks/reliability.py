"""Reliability benchmark: inject each fault into a real 3-agent run and compare with a clean run.

    python benchmarks/reliability.py --data PATH     # PATH holds nerf_synthetic/lego

Every job runs under ``torchrun --standalone --nproc_per_node 3 --max-restarts 1`` with the same
seed and settings (lego 100×100, ``model=small``, C-ADMM on a ring, 60 rounds, a checkpoint
every 10); ``ddnerf.faults`` makes one agent misbehave:

- killed: agent 1 SIGKILLs itself at round 35; torchrun restarts the group, which resumes.
- stalled: agent 2 stops answering at round 25 for 600 s; with ``comm.timeout_s=10`` its
  neighbours stop, torchrun restarts the group, which resumes.
- garbage: agent 1 sends NaNs (or two values too many) to its neighbours in round 20.
- non-finite loss: agent 1's loss is NaN in round 43; the run stops (a restart refuses it),
  then the same command without the fault, once ``stopped.json`` is removed, resumes.
- corrupt input: one training PNG cut in half.

Writes benchmarks/results/reliability.md; run folders go to benchmarks/runs/reliability/.
"""

from __future__ import annotations

import argparse
import json
import re
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import torch
from common import REPO, default_data_root, machine, machine_block

from ddnerf import checkpoint

ROUNDS = 60
TORCHRUN = ["-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "3"]
TORCHRUN += ["--max-restarts", "1", "-m", "ddnerf.train"]


def common(lego: Path) -> list[str]:
    return [
        "agents=3", "dataset=blender", f"dataset.root={lego}", "dataset.downscale=2",
        "model=small", f"train.rounds={ROUNDS}", "train.batch_rays=512",
        "train.checkpoint_every=10", "train.log_every=5", "train.progress=false",
    ]


JOBS = {
    "clean": [],
    "killed": ["fault.rank=1", "fault.kill_round=35"],
    "stalled": ["fault.rank=2", "fault.stall_round=25", "fault.stall_s=600", "comm.timeout_s=10"],
    "garbage-nan": ["fault.rank=1", "fault.garbage_round=20", "fault.garbage=nan"],
    "garbage-size": ["fault.rank=1", "fault.garbage_round=20", "fault.garbage=size"],
    "non-finite": ["fault.rank=1", "fault.nan_loss_round=43"],
}
WHAT = {
    "clean": "no fault",
    "killed": "agent 1 SIGKILLed at round 35",
    "stalled": "agent 2 silent for 600 s from round 25 (comm.timeout_s=10)",
    "garbage-nan": "agent 1 sends all-NaN weights in round 20",
    "garbage-size": "agent 1 sends 2 values too many in round 20",
    "non-finite": "agent 1's loss is NaN in round 43",
    "non-finite, resumed": "the same command without the fault, stopped.json removed",
    "corrupt": "one training PNG cut in half",
}


def run(name: str, overrides: list[str], run_dir: Path, fresh: bool = True) -> dict:
    """Runs one job and records its exit code, time and output beside its run folder."""
    if fresh:
        shutil.rmtree(run_dir, ignore_errors=True)
    cmd = [sys.executable, *TORCHRUN, *overrides, f"hydra.run.dir={run_dir}"]
    print("$", shlex.join(["python", *cmd[1:]]), flush=True)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    record = {"rc": proc.returncode, "wall_s": time.perf_counter() - t0}
    record["output"] = proc.stdout + proc.stderr
    run_dir.mkdir(parents=True, exist_ok=True)
    job_file(run_dir, name).write_text(json.dumps(record))
    return read_job(name, run_dir)


def job_file(run_dir: Path, name: str) -> Path:
    return run_dir.parent / f"{run_dir.name}.{name.replace(' ', '').replace(',', '-')}.json"


def read_job(name: str, run_dir: Path) -> dict:
    """What a job did, from its record (``--report-only`` reads these again)."""
    record = json.loads(job_file(run_dir, name).read_text())
    text = record["output"]
    done = run_dir / "results.json"
    return {
        "name": name,
        "rc": record["rc"],
        "wall_s": record["wall_s"],
        "errors": list(dict.fromkeys(re.findall(r"ddnerf: error: (.*)", text))),
        "resumed": re.findall(r"resuming from round (\d+)", text),
        "rejected": len(re.findall(r"rejected the message", text)),
        "results": json.loads(done.read_text()) if done.exists() else None,
        "dir": run_dir,
    }


def compare(job: dict, clean: dict) -> str:
    """Final metric difference against the clean run."""
    res, ref = job["results"], clean["results"]
    if res is None:
        return "no final metrics (the run stopped)"
    dpsnr = [a["psnr"] - b["psnr"] for a, b in zip(res["per_agent"], ref["per_agent"])]
    diffs = []
    for rank in range(3):
        mine = checkpoint.load(checkpoint.agent_path(job["dir"], ROUNDS, rank))
        theirs = checkpoint.load(checkpoint.agent_path(clean["dir"], ROUNDS, rank))
        diffs.append(
            float((mine["algorithm"]["params"] - theirs["algorithm"]["params"]).abs().max())
        )
    same = all(d == 0 for d in diffs) and all(d == 0 for d in dpsnr)
    head = "identical (bit for bit)" if same else "differs"
    return (
        f"{head}: ΔPSNR per agent {', '.join(f'{d:+.3f}' for d in dpsnr)} dB; "
        f"largest weight difference {max(diffs):.2e}"
    )


def happened(job: dict, data: Path) -> str:
    parts = []
    for line in job["errors"]:  # relative paths: the report names no machine's folders
        line = line.replace(f"{REPO}/", "").replace(str(data), "PATH")
        parts.append(f"`ddnerf: error: {line}`")
    if job["rejected"]:
        parts.append(f"{job['rejected']} message(s) rejected and logged")
    if job["resumed"]:
        parts.append("resumed from round " + ", ".join(job["resumed"]))
    res = job["results"]
    if res is not None:
        rej = [a["messages_rejected"] for a in res["per_agent"]]
        parts.append(f"finished; messages rejected per agent: {rej}; torchrun exit {job['rc']}")
    else:
        parts.append(f"no results.json; torchrun exit {job['rc']}")
    return "<br>".join(parts)


def corrupt_copy(lego: Path, out: Path) -> Path:
    """lego with r_1.png of the training split cut in half."""
    shutil.rmtree(out, ignore_errors=True)
    shutil.copytree(lego, out, ignore=shutil.ignore_patterns("val"))
    png = out / "train" / "r_1.png"
    png.write_bytes(png.read_bytes()[: png.stat().st_size // 2])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=default_data_root())
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "reliability.md")
    ap.add_argument(
        "--report-only", action="store_true", help="rewrite the report from the last runs"
    )
    args = ap.parse_args()
    lego = args.data / "nerf_synthetic" / "lego"
    if not lego.is_dir():
        sys.exit(f"lego not found under {args.data}; pass --data PATH")
    runs = REPO / "benchmarks" / "runs" / "reliability"
    base = common(lego)
    if args.report_only:
        names = [*JOBS, "non-finite, resumed", "corrupt"]
        folder = {"non-finite, resumed": "non-finite"}
        jobs = {n: read_job(n, runs / folder.get(n, n)) for n in names}
    else:
        jobs = {name: run(name, base + extra, runs / name) for name, extra in JOBS.items()}
        (runs / "non-finite" / checkpoint.STOPPED).unlink(missing_ok=True)
        jobs["non-finite, resumed"] = run("non-finite, resumed", base, runs / "non-finite", False)
        bad = corrupt_copy(lego, runs / "lego-corrupt")
        jobs["corrupt"] = run("corrupt", common(bad), runs / "corrupt")
    total = sum(job["wall_s"] for job in jobs.values())
    clean = jobs["clean"]
    lines = [
        "# Reliability: faults injected into a real run",
        "",
        f"Produced by `python benchmarks/reliability.py --data PATH` ({total / 60:.0f} min of "
        "jobs).",
        "",
        machine_block(machine()),
        "",
        "Every job: `torchrun --standalone --nproc_per_node 3 --max-restarts 1 -m ddnerf.train "
        + " ".join(a.replace(str(args.data), "PATH") for a in base)
        + " <fault>` (lego 100×100 from the 200×200 copy, 3 C-ADMM agents on a ring, spatial "
        "split, 60 rounds × 5 steps of 512 rays, a checkpoint every 10 rounds).",
        "",
        f"Clean run: mean test PSNR {clean['results']['mean']['psnr']:.2f} dB, "
        f"{clean['wall_s']:.0f} s.",
        "",
        "| fault | injected with | what happened | against the clean run | job s |",
        "|---|---|---|---|---|",
    ]
    for name, job in jobs.items():
        if name == "clean":
            continue
        flags = " ".join(f"`{f}`" for f in JOBS.get(name, [])) or (
            "`dataset.root=<copy with train/r_1.png truncated>`" if name == "corrupt" else "—"
        )
        lines.append(
            f"| {WHAT[name]} | {flags} | {happened(job, args.data)} | {compare(job, clean)} | "
            f"{job['wall_s']:.0f} |"
        )
    lines += [
        "",
        "Job seconds include torchrun's start, the restart and the final evaluation; the clean "
        f"job took {clean['wall_s']:.0f} s.",
        "",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    torch.set_num_threads(1)
    main()
