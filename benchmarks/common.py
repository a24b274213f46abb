"""Shared by the benchmark scripts: run ddnerf jobs, record the machine, write Markdown."""

from __future__ import annotations

import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path

import torch

from ddnerf.checkpoint import read_stopped
from ddnerf.io import write_json

REPO = Path(__file__).resolve().parents[1]


def default_data_root() -> Path:
    """Where the real scenes are: $DDNERF_DATA, else ../shared/data beside the repository."""
    return Path(os.environ.get("DDNERF_DATA", REPO.parent / "shared" / "data"))


def scenes_of(args) -> list[str]:
    """The ``--scenes`` list; exits with one line when lego is asked for but not under --data."""
    scenes = args.scenes.split(",")
    if "lego" in scenes and not (args.data / "nerf_synthetic" / "lego").is_dir():
        sys.exit(f"lego not found under {args.data}; pass --data PATH or --scenes procedural")
    return scenes


def seeds_of(text: str) -> list[int]:
    """The ``--seeds`` list; exits with one line unless it is comma-separated integers."""
    try:
        return [int(s) for s in text.split(",")]
    except ValueError:
        sys.exit(f"--seeds={text!r} must be comma-separated integers")


def names_of(text: str, valid, what: str) -> list[str]:
    """A comma-separated list of keys of ``valid``; exits with one line naming the unknown."""
    names = text.split(",")
    unknown = sorted(set(names) - set(valid))
    if unknown:
        sys.exit(f"unknown {what}(s) {unknown}; valid: {list(valid)}")
    return names


def machine() -> dict[str, str]:
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True
    ).stdout.strip()
    dirty = subprocess.run(
        ["git", "status", "--porcelain", "--untracked-files=no"],
        cwd=REPO,
        capture_output=True,
        text=True,
    ).stdout.strip()
    return {
        "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "cpu": cpu,
        "cores": str(len(os.sched_getaffinity(0))),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "commit": (commit or "unknown") + (" (with uncommitted changes)" if dirty else ""),
    }


STOPPED_JOB = "stopped_job.json"
"""What ``run_job`` keeps of a run that stopped on a non-finite loss (``stopped_ok``): the config
it ran and the run's own ``stopped.json`` record, so that ``reuse`` finds it again."""


def run_job(
    overrides: list[str], run_dir: Path, reuse: bool = False, stopped_ok: bool = False
) -> dict:
    """Runs ``python -m ddnerf.train`` with the overrides; returns its results.json.

    With ``reuse``, a finished run folder whose resolved config equals this job's is read
    instead of run again; ``results["reused"]`` then holds the time its results.json was written.
    With ``stopped_ok``, a run that stopped on a non-finite loss (it wrote ``stopped.json``) is
    a result too (a diverged run is what an undefended attack measures): ``{"stopped": its
    record, "config": …}``, kept in ``STOPPED_JOB``. Any other failure raises.
    """
    done, stop = run_dir / "results.json", run_dir / STOPPED_JOB
    if reuse and finished(run_dir, overrides):
        results = json.loads(done.read_text())
        stamp = datetime.fromtimestamp(done.stat().st_mtime, timezone.utc)
        results["reused"] = stamp.strftime("%Y-%m-%d %H:%M UTC")
        if (run_dir / "job_wall_s.txt").exists():
            results["job_wall_s"] = float((run_dir / "job_wall_s.txt").read_text())
        print(f"reusing {run_dir} ({results['reused']})", flush=True)
        return results
    if reuse and stopped_ok and stopped_as(run_dir, overrides):
        print(f"reusing {run_dir} (stopped)", flush=True)
        return json.loads(stop.read_text())
    shutil.rmtree(run_dir, ignore_errors=True)
    overrides = [*overrides, "train.progress=false"]
    cmd = [sys.executable, "-m", "ddnerf.train", *overrides, f"hydra.run.dir={run_dir}"]
    print("$", shlex.join(cmd[1:]), flush=True)
    t0 = time.perf_counter()
    code = subprocess.run(cmd, cwd=REPO).returncode
    wall = time.perf_counter() - t0
    if code != 0:
        record = read_stopped(run_dir)
        if not stopped_ok or record is None:
            raise subprocess.CalledProcessError(code, cmd)
        results = {"stopped": record, "config": resolved(overrides), "job_wall_s": wall}
        write_json(stop, results)
        return results
    results = json.loads(done.read_text())
    results["job_wall_s"] = wall
    (run_dir / "job_wall_s.txt").write_text(f"{wall:.1f}\n")
    return results


Done = list[tuple[int, dict]]
"""Finished jobs so far: (index into the job list, results.json)."""


def run_all(
    jobs: list[tuple[str, list[str]]],
    runs: Path,
    write: Callable[[Done, list[str], list[str]], None],
    *,
    reuse: bool = False,
    report_only: bool = False,
    stopped_ok: bool = False,
) -> None:
    """Runs each job (name, overrides) into ``runs / name`` in order, with `run_job`.

    After each job and at the end, ``write(done, commands, missing)`` rewrites the report:
    ``done`` the finished jobs, ``commands`` the train command of each, ``missing`` the names of
    the jobs not run (yet), so an interrupted benchmark leaves a true partial report. With
    ``report_only`` no job starts: finished run folders of the same config are read, the other
    jobs are missing; ``reuse`` reads them and runs the rest. ``stopped_ok``: a run that stopped
    on a non-finite loss is a result (``run_job``'s).
    """
    done: Done = []
    commands: list[str] = []
    skipped: list[str] = []
    for i, (name, overrides) in enumerate(jobs):
        print(f"[{i + 1}/{len(jobs)}] {name}", flush=True)
        if report_only and not (
            finished(runs / name, overrides) or (stopped_ok and stopped_as(runs / name, overrides))
        ):
            skipped.append(name)
            continue
        run = run_job(overrides, runs / name, reuse=reuse or report_only, stopped_ok=stopped_ok)
        done.append((i, run))
        commands.append(shlex.join(["python", "-m", "ddnerf.train", *overrides]))
        write(done, commands, skipped + [n for n, _ in jobs[i + 1 :]])
    write(done, commands, skipped)


def placeholders(argv: list[str], names: dict[str, str]) -> list[str]:
    """The arguments with the values of the options ``names`` (e.g. ``{"--data": "DATA"}``)
    written as their placeholders: a report names no path of the machine it ran on."""
    out = []
    for i, arg in enumerate(argv):
        key = arg.split("=", 1)[0]
        if key in names and "=" in arg:
            out.append(f"{key}={names[key]}")
        elif i and argv[i - 1] in names:
            out.append(names[argv[i - 1]])
        else:
            out.append(arg)
    return out


def report_tail(missing: list[str], invocation: str, commands: list[str]) -> list[str]:
    """A `run_all` report's last sections, as markdown lines: the jobs not run yet, the command
    that wrote the report and the train command of every job in it."""
    lines = ["", "## Not measured", ""]
    lines += [f"- {n}: not run yet" for n in missing] or ["- nothing: every job ran"]
    lines += ["", "## Commands", "", f"This report: `{invocation}`.", "", "```", *commands, "```"]
    return lines


def finished(run_dir: Path, overrides: list[str]) -> bool:
    """Whether ``run_dir`` holds a finished run of exactly the config these overrides compose,
    as ``run_job`` runs it (``overrides`` as it gets them)."""
    done = run_dir / "results.json"
    if not done.exists():
        return False
    return same_config(json.loads(done.read_text())["config"], overrides)


def stopped_as(run_dir: Path, overrides: list[str]) -> bool:
    """Whether ``run_dir`` holds a run of exactly this config that stopped on a non-finite loss
    (``run_job``'s ``STOPPED_JOB``)."""
    stop = run_dir / STOPPED_JOB
    return stop.exists() and same_config(json.loads(stop.read_text())["config"], overrides)


def same_config(recorded: dict, overrides: list[str]) -> bool:
    """Whether a run's recorded config is the one these overrides compose, as ``run_job`` runs
    them."""
    as_run = resolved([*overrides, "train.progress=false"])
    if as_run["train"]["rounds"] is None:  # an online run records the budget it derived
        as_run["train"]["rounds"] = recorded["train"]["rounds"]
    return inert(recorded) == inert(as_run)


POSE_KEYS = ("pose_lr", "pose_prior", "pose_solver", "robot_frame", "frame_start", "coarse_to_fine")
"""The model's pose-refinement settings: they do nothing while ``model.refine_poses=none``."""


def inert(config: dict) -> dict:
    """``config`` without the settings that cannot change its run: the pose-refinement settings
    of a run that refines no pose (so a change to how poses are refined reruns no such run)."""
    model = config.get("model", {})
    if model.get("refine_poses", "none") != "none":
        return config
    return {**config, "model": {k: v for k, v in model.items() if k not in POSE_KEYS}}


def resolved(overrides: list[str]) -> dict:
    """The validated config a job with these overrides runs, as results.json records it: with
    C-ADMM's null ρ resolved to the field kind's own (a run of an earlier default is not this
    job), the round budget as given (null for an online run)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from ddnerf.config import Resolved, register, to_config

    register()
    with initialize_config_dir(str(REPO / "conf"), version_base="1.3"):
        cfg = to_config(compose("config", overrides=overrides))
    out = OmegaConf.to_container(OmegaConf.structured(cfg))
    rho = Resolved.of(cfg, rounds=0).rho
    if rho is not None:
        out["algorithm"]["rho"] = rho
    return out


def machine_block(m: dict[str, str]) -> str:
    return "\n".join(f"- {k}: {v}" for k, v in m.items())
