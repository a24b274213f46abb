"""Checks that the baselines sweep composes the same jobs as the sweep of an older commit.

    python benchmarks/baselines_check.py --against c078c2f

Up to c078c2f every step size of the grid had its own experiment file
(``baselines-<setting>-lr<lr>.yaml``) and one multirun per scene ran
``+experiment=glob(baselines-*)`` and ``+experiment=glob(proximity3-*)``. This composes those
jobs from that commit's conf/experiment/ (over today's other config files), and the jobs of
today's multiruns (``baselines.multiruns``), with Hydra's compose API and without training,
and compares the resolved configs the way results.json records them: the validated dataclasses
as plain values. Prints the two job counts; exit status 0 when both sides hold the same configs
(as a multiset), 1 when they differ (the differing jobs are printed), 2 when the commit cannot
be read.

    git show c078c2f:benchmarks/results/baselines/report.md > old.md
    python benchmarks/baselines_check.py --reports old.md benchmarks/results/baselines/report.md

compares two reports of the sweep instead: everything below the header (from the
``N runs, K scene(s).`` line on) must be the same, except that the run list at the end may
name other folders for the same runs (the folders are compared by what each run is).
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
from collections import Counter
from collections.abc import Iterable
from pathlib import Path

from baselines import COMMON, job_overrides, multiruns, scene_overrides
from common import REPO, default_data_root

OLD_PATTERNS = ("glob(baselines-*)", "glob(proximity3-*)")  # one multirun per scene each
SCENES = ("lego", "procedural")


def old_experiments(ref: str, into: Path) -> None:
    """Writes the experiment files of commit ``ref`` into ``into``; exits 2 if it cannot."""
    listing = subprocess.run(
        ["git", "ls-tree", "--name-only", f"{ref}:conf/experiment"],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    if listing.returncode != 0:
        sys.exit(f"--against {ref}: no conf/experiment/ there ({listing.stderr.strip()})")
    into.mkdir(parents=True)
    for name in listing.stdout.split():
        blob = subprocess.run(
            ["git", "show", f"{ref}:conf/experiment/{name}"], cwd=REPO, capture_output=True
        )
        (into / name).write_bytes(blob.stdout)


def compose_jobs(conf_dir: Path, multirun_overrides: Iterable[list[str]]) -> dict[str, str]:
    """Each job of the multiruns (Hydra's own expansion of their sweeps and globs) -> its
    resolved config as canonical JSON."""
    from hydra import compose, initialize_config_dir
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from omegaconf import OmegaConf

    from ddnerf.config import register, to_config

    register()
    jobs: dict[str, str] = {}
    with initialize_config_dir(str(conf_dir), version_base="1.3"):
        parser = OverridesParser.create(config_loader=GlobalHydra.instance().config_loader())
        for overrides in multirun_overrides:
            for job in BasicSweeper.split_arguments(parser.parse_overrides(overrides), None)[0]:
                cfg = OmegaConf.structured(to_config(compose("config", overrides=job)))
                jobs[" ".join(job)] = json.dumps(OmegaConf.to_container(cfg), sort_keys=True)
    return jobs


def old_sweep(data: Path) -> list[list[str]]:
    """The multiruns of the sweep as it was: COMMON, the scene, one experiment glob."""
    return [
        [*COMMON, *scene_overrides(s, data), f"+experiment={p}"]
        for s in SCENES
        for p in OLD_PATTERNS
    ]


def new_sweep(data: Path) -> list[list[str]]:
    """Today's multiruns of benchmarks/baselines.py, as their override lists."""
    return [
        [*job_overrides(s, data, run), f"+experiment={run.experiments}"]
        for s in SCENES
        for run in multiruns(s)
    ]


def compare(ref: str, data: Path) -> tuple[dict[str, str], dict[str, str]]:
    """(old jobs, new jobs): job overrides -> resolved config."""
    with tempfile.TemporaryDirectory() as tmp:
        conf = Path(tmp) / "conf"
        shutil.copytree(REPO / "conf", conf, ignore=shutil.ignore_patterns("experiment"))
        old_experiments(ref, conf / "experiment")
        old = compose_jobs(conf, old_sweep(data))
    return old, compose_jobs(REPO / "conf", new_sweep(data))


def report_body(text: str) -> tuple[list[str], Counter]:
    """A sweep report without its header, and its run list without the run folders: (the
    lines from ``N runs, K scene(s).`` to ``## Runs``, each run's description)."""
    lines = text.splitlines()
    start = next(
        i for i, line in enumerate(lines) if re.fullmatch(r"\d+ runs, \d+ scene\(s\)\.", line)
    )
    end = lines.index("## Runs")
    runs = Counter(line.split("`: ", 1)[1] for line in lines[end + 1 :] if line.startswith("- `"))
    return lines[start:end], runs


def compare_reports(old_path: Path, new_path: Path) -> None:
    """Exits 1 naming the first difference of the two reports' bodies, else prints that they
    match."""
    (old, old_runs), (new, new_runs) = (report_body(p.read_text()) for p in (old_path, new_path))
    for n, (a, b) in enumerate(zip(old, new)):
        if a != b:
            sys.exit(f"line {n + 1} below the header differs:\n  {a}\n  {b}")
    if len(old) != len(new):
        sys.exit(f"the bodies differ in length: {len(old)} and {len(new)} lines")
    if old_runs != new_runs:
        sys.exit(f"the run lists differ: {sorted((old_runs - new_runs) + (new_runs - old_runs))}")
    print(
        f"the reports match below their headers ({len(old)} lines, {sum(new_runs.values())} runs)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--against", help="the commit of the old sweep")
    mode.add_argument("--reports", nargs=2, type=Path, metavar=("OLD", "NEW"))
    parser.add_argument("--data", type=Path, default=default_data_root())
    args = parser.parse_args()
    if args.reports:
        compare_reports(*args.reports)
        return
    old, new = compare(args.against, args.data)
    print(f"{args.against}: {len(old)} jobs; now: {len(new)} jobs over {len(SCENES)} scenes")
    only_old = Counter(old.values()) - Counter(new.values())
    only_new = Counter(new.values()) - Counter(old.values())
    for label, side, extra in (
        ("only in the old sweep", old, only_old),
        ("only now", new, only_new),
    ):
        for job, cfg in side.items():
            if cfg in extra:
                print(f"{label}: {job}")
    if only_old or only_new:
        sys.exit(1)
    print("the resolved configs are the same")


if __name__ == "__main__":
    main()
