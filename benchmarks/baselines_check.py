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

    python benchmarks/baselines_check.py --runs OLD_RUN NEW_RUN

compares two run folders of one job (e.g. an old commit's and today's): their per-agent
results and every metrics row, wall-clock fields aside, must be bit-identical.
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


NUMBER = re.compile(r"[-+]?\d+\.\d+")


def largest_change(old: list[str], new: list[str]) -> tuple[int, float]:
    """How many lines differ, and the largest change of a decimal number between lines that
    differ only in their numbers (a line whose words changed counts as differing, at 0)."""
    lines, largest = 0, 0.0
    for a, b in zip(old, new):
        if a == b:
            continue
        lines += 1
        xs, ys = NUMBER.findall(a), NUMBER.findall(b)
        if NUMBER.sub("#", a) == NUMBER.sub("#", b) and len(xs) == len(ys):
            largest = max(largest, *(abs(float(x) - float(y)) for x, y in zip(xs, ys)))
    return lines, largest


def compare_reports(old_path: Path, new_path: Path) -> None:
    """Exits 1 naming the first difference of the two reports' bodies (with how many lines
    differ and the largest change of a number), else prints that they match."""
    (old, old_runs), (new, new_runs) = (report_body(p.read_text()) for p in (old_path, new_path))
    for n, (a, b) in enumerate(zip(old, new)):
        if a != b:
            count, largest = largest_change(old, new)
            sys.exit(
                f"line {n + 1} below the header differs:\n  {a}\n  {b}\n{count} of {len(old)} "
                f"lines differ; the largest change of a number: {largest:g}"
            )
    if len(old) != len(new):
        sys.exit(f"the bodies differ in length: {len(old)} and {len(new)} lines")
    if old_runs != new_runs:
        sys.exit(f"the run lists differ: {sorted((old_runs - new_runs) + (new_runs - old_runs))}")
    print(
        f"the reports match below their headers ({len(old)} lines, {sum(new_runs.values())} runs)"
    )


TIMINGS = re.compile(r".*_s$|.*_s_.*|reused|date|time.*")


def without_timings(value):
    """``value`` (results.json or a metrics row) less every wall-clock field."""
    if isinstance(value, dict):
        return {k: without_timings(v) for k, v in value.items() if not TIMINGS.fullmatch(k)}
    if isinstance(value, list):
        return [without_timings(v) for v in value]
    return value


def compare_runs(old_dir: Path, new_dir: Path) -> None:
    """Exits 1 naming the first difference between two run folders' per-agent results and
    metrics rows (timings aside), else prints that they are bit-identical."""
    old, new = (json.loads((d / "results.json").read_text()) for d in (old_dir, new_dir))
    for key in ("per_agent", "consensus_distance"):
        if without_timings(old.get(key)) != without_timings(new.get(key)):
            sys.exit(f"{key} differs between {old_dir} and {new_dir}")
    rows = [
        [json.loads(x) for x in (d / "metrics.jsonl").read_text().splitlines() if x.strip()]
        for d in (old_dir, new_dir)
    ]
    if len(rows[0]) != len(rows[1]):
        sys.exit(f"{len(rows[0])} and {len(rows[1])} metrics rows")
    for a, b in zip(*rows):
        if without_timings(a) != without_timings(b):
            sys.exit(f"metrics of round {a.get('round')}, agent {a.get('agent')} differ")
    psnr = " / ".join(f"{a['psnr']:.4f}" for a in new["per_agent"])
    print(f"bit-identical: {len(rows[1])} metrics rows, per-agent PSNR {psnr} dB")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--against", help="the commit of the old sweep")
    mode.add_argument("--reports", nargs=2, type=Path, metavar=("OLD", "NEW"))
    mode.add_argument("--runs", nargs=2, type=Path, metavar=("OLD", "NEW"))
    parser.add_argument("--data", type=Path, default=default_data_root())
    args = parser.parse_args()
    if args.reports:
        compare_reports(*args.reports)
        return
    if args.runs:
        compare_runs(*args.runs)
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
