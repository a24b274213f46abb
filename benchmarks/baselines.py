"""Baselines benchmark: C-ADMM vs DSGD vs DSGT vs centralized vs independent, plus comm conditions.

    python benchmarks/baselines.py --data PATH            # lego (from PATH) and procedural
    python benchmarks/baselines.py --scenes procedural    # no data folder needed
    python benchmarks/baselines.py --resume               # run only the missing jobs, report

Each scene is a few Hydra multiruns over the ``baselines-*`` experiments in conf/experiment/.
The twelve settings (3 agents on a ring and 4 agents on a ring and on a complete graph for
cadmm, dsgd and dsgt, centralized, independent with 3 and with 4 agents) carry no step size:
one multirun per point of ``LR_GRID`` runs all of them at that ``algorithm.lr`` (decaying 10×
to ``algorithm.lr_final``), and the report shows each algorithm at its best. One more multirun
runs C-ADMM on the 3-agent ring at comm.every 2 / 4 and comm.drop_prob 0.25 / 0.5 (at the
grid's middle step size, set in those files), and a small one (``proximity3-*``) the three
decentralised algorithms on moving robots whose graph is disconnected about half of the time.
Every job takes the same rounds × B steps per agent. ``ddnerf report`` then turns the run
folders into benchmarks/results/baselines/report.md and its plots; this script adds the
machine, the commands and the resolved settings on top.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from common import REPO, default_data_root, machine, machine_block, scenes_of

# Small enough for the 110 jobs (2 scenes × 55) on 2 cores, under a minute each; the code runs
# model=nerf unchanged.
COMMON = ["model=tiny", "train.rounds=150", "train.eval_every=25", "train.log_every=5"]
# The step-size grid, (lr, lr_final): every setting runs at each, decaying 10x over the run.
LR_GRID = (("5e-3", "5e-4"), ("1e-2", "1e-3"), ("2e-2", "2e-3"), ("4e-2", "4e-3"))
SETTINGS = "glob(baselines-*,exclude=[*-every*,*-drop*])"  # the files that set no step size
LINKS = "glob([baselines-*-every*,baselines-*-drop*])"  # C-ADMM under worse links, at lr 1e-2
PROXIMITY = "glob(proximity3-*)"  # moving robots, at lr 1e-2
RUNS = REPO / "benchmarks" / "runs"


@dataclass(frozen=True)
class Multirun:
    """One Hydra multirun of a scene: every experiment a glob selects, with the same overrides.

    Attributes:
        folder: Its sweep folder, relative to benchmarks/runs/.
        experiments: A Hydra ``glob(...)`` over the names in conf/experiment/.
        overrides: Added to every job, e.g. the step size.
    """

    folder: str
    experiments: str
    overrides: tuple[str, ...] = ()


def step_size(lr: str, final: str) -> tuple[str, str]:
    """The overrides of one grid point: ``lr`` at the first step, ``final`` at the last."""
    return (f"algorithm.lr={lr}", f"algorithm.lr_final={final}")


def multiruns(scene: str) -> list[Multirun]:
    """A scene's multiruns: the settings at every grid point, the link conditions and the
    moving robots, all in subfolders of ``baselines-<scene>``."""
    grid = [
        Multirun(f"baselines-{scene}/lr-{lr}", SETTINGS, step_size(lr, final))
        for lr, final in LR_GRID
    ]
    links = Multirun(f"baselines-{scene}/links", LINKS)
    return [*grid, links, Multirun(f"baselines-{scene}/proximity", PROXIMITY)]


def experiments(pattern: str) -> list[str]:
    """The experiment names a Hydra ``glob(...)`` selects, by Hydra's own matching rule."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    glob = OverridesParser.create().parse_override(f"+experiment={pattern}").value()
    return glob.filter(sorted(p.stem for p in (REPO / "conf" / "experiment").glob("*.yaml")))


def scene_overrides(scene: str, data: Path) -> list[str]:
    if scene == "lego":
        root = data / "nerf_synthetic" / "lego"
        return ["dataset=blender", f"dataset.root={root}", "dataset.downscale=2"]
    return ["dataset=procedural"]


def job_overrides(scene: str, data: Path, run: Multirun) -> list[str]:
    """The overrides every job of ``run`` shares, before its ``+experiment=``."""
    return [*COMMON, *scene_overrides(scene, data), *run.overrides]


def quiet_jobs(shared: list[str], sweep_dir: Path) -> list[str]:
    """The last overrides of a multirun: no progress bars, and job folders under sweep_dir named
    by the experiment alone (``3_+experiment=baselines-ring3-cadmm``), the key ``finished``
    looks for."""
    keep = "[" + ",".join(o.split("=")[0] for o in [*shared, "train.progress"]) + "]"
    return [
        "train.progress=false",
        f"hydra.job.config.override_dirname.exclude_keys={keep}",
        f"hydra.sweep.dir={sweep_dir}",
    ]


def finished(sweep_dir: Path, name: str) -> bool:
    """Whether sweep_dir holds a finished job of experiment ``name``."""
    return any(sweep_dir.glob(f"*_+experiment={name}/results.json"))


def run_multirun(scene: str, data: Path, run: Multirun, resume: bool) -> list[str]:
    """Runs one multirun into its sweep folder; returns the command that runs it all. With
    ``resume``, runs only the experiments that have no finished job there yet (a multirun over
    just those names, into the same folder)."""
    sweep_dir = RUNS / run.folder
    names = experiments(run.experiments)
    shared = job_overrides(scene, data, run)
    base = [sys.executable, "-m", "ddnerf.train", "-m", *shared]
    tail = quiet_jobs(shared, sweep_dir)
    full = [*base, f"+experiment={run.experiments}", *tail]
    if sweep_dir.exists() and not resume:
        sys.exit(f"{sweep_dir} exists; remove it, or pass --resume to run only what is missing")
    missing = [n for n in names if not (resume and finished(sweep_dir, n))]
    if not missing:
        print(f"reusing {sweep_dir} ({len(names)} finished jobs)", flush=True)
    else:
        cmd = (
            full
            if len(missing) == len(names)
            else [*base, "+experiment=" + ",".join(missing), *tail]
        )
        print("$", shlex.join(cmd[1:]), flush=True)
        subprocess.run(cmd, cwd=REPO, check=True)
    return full[1:-3]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=default_data_root())
    parser.add_argument("--scenes", default="lego,procedural")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "baselines")
    parser.add_argument(
        "--resume", action="store_true", help="keep finished jobs, run only the missing ones"
    )
    args = parser.parse_args()
    scenes = scenes_of(args)
    info = machine()
    t0 = time.perf_counter()
    sweeps, commands = [], []
    for scene in scenes:
        for run in multiruns(scene):
            cmd = run_multirun(scene, args.data, run, args.resume)
            commands.append("python " + shlex.join(cmd))
        sweeps.append(RUNS / f"baselines-{scene}")
    done = [p for s in sweeps for p in s.glob("*/*/results.json")]  # scene/multirun/job
    jobs = len(done)
    first = json.loads(done[0].read_text())  # every job runs the same model and budget
    model, train = first["config"]["model"], first["config"]["train"]
    size = (
        f"{model['depth']}×{model['width']} MLP, {model['n_coarse']} samples per ray, "
        f"{first['model_bytes'] // 4} parameters, {first['model_bytes'] / 1e3:.1f} kB per message"
    )
    budget = (
        f"{train['rounds']} rounds × B = {first['config']['algorithm']['primal_steps']} steps "
        f"of {train['batch_rays']} rays per agent"
    )
    stamps = sorted(datetime.fromtimestamp(p.stat().st_mtime, timezone.utc) for p in done)
    span = f"{stamps[0]:%Y-%m-%d %H:%M} and {stamps[-1]:%H:%M} UTC"
    title = "Baselines benchmark: C-ADMM vs DSGD vs DSGT"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "ddnerf.cli",
            "report",
            *map(str, sweeps),
            "--out",
            str(args.out),
            "--title",
            title,
        ],
        cwd=REPO,
        check=True,
    )
    report = args.out / "report.md"
    body = report.read_text().split("\n", 1)[1]  # below the title
    head = [
        f"# {title}",
        "",
        "Produced by `python benchmarks/baselines.py " + shlex.join(sys.argv[1:]) + "` "
        "(do not edit by hand); the tables and plots below are `ddnerf report` of the sweep "
        "folders.",
        "",
        machine_block(info),
        "",
        f"Downscaled on purpose: `model={model['name']}` ({size}) and {budget}, so that the "
        f"{jobs} jobs fit on 2 cores; lego at 100×100 (downscale 2 of the 200×200 copy), the "
        "procedural scene at 64×64; spatial partition of the training cameras; test PSNR on "
        "the same held-out test views for every agent. PSNR against round comes from "
        "`train.eval_every=25`. DATA is the folder given as `--data`.",
        "",
        f"The {jobs} jobs finished between {span} (their results.json times; the sweeps ran "
        "one job at a time); this invocation of the script took "
        f"{(time.perf_counter() - t0) / 60:.1f} min (with --resume it runs only the jobs "
        "missing from the sweep folders). The machine above is the one of this invocation.",
        "",
        "## Commands (Hydra multiruns, then the report)",
        "",
        *[f"    {c}" for c in commands],
        "    ddnerf report "
        + " ".join(str(s.relative_to(REPO)) for s in sweeps)
        + f" --out {args.out.relative_to(REPO)}",
        "",
    ]
    text = "\n".join(head) + body
    report.write_text(text.replace(str(args.data), "DATA").replace(str(REPO) + "/", ""))
    print(f"wrote {report}")


if __name__ == "__main__":
    main()
