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
"""

from __future__ import annotations

import argparse
import json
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", required=True, help="the commit of the old sweep")
    parser.add_argument("--data", type=Path, default=default_data_root())
    args = parser.parse_args()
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
