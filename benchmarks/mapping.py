"""Apartment-scale RGB-D mapping over a family of generated apartments (paper Figs. 1, 4, 7).

Every job is ``python -m ddnerf.train +experiment=apartment`` on one apartment of the family
(``dataset.scene_seed=s seed=s``, s in ``--seeds``): a seeded floor plan, three robots each
exploring one zone, frames arriving online. For each apartment the benchmark trains

- ``centralized``: one server with every robot's frames, each at its robot's pace;
- ``cadmm``: 3 agents on a ring, and ``cadmm_every2`` / ``cadmm_every4``, communicating every
  2nd / 4th round (the paper's Fig. 7);
- ``independent``: 3 agents, no communication;
- ``cadmm_lean``: C-ADMM with ``comm=lean`` as conf/comm/lean.yaml defines it at the jobs'
  commit, and ``cadmm_int4zstd``, int4 changes (full range) and zstd every round, against
  ``cadmm``'s bytes and maps;
- the ablation: the server again with each of the preset's choices undone (keyframes every
  5th frame, a 10 cm truncation, no rounds after the last frame arrives);

then writes benchmarks/results/mapping/report.md: the mean and the worst apartment of every
number, the issue's targets against them, a row per apartment, the ``comm.every`` sweep, what
compressed messages save, the communication table, and one picture per apartment of every map beside
the ground truth.

    python benchmarks/mapping.py                       # 5 apartments x 10 jobs (about 2.8 h)
    python benchmarks/mapping.py --methods centralized,cadmm,independent
    python benchmarks/mapping.py --reuse               # run only the jobs not finished yet
    python benchmarks/mapping.py --report              # the report of the finished jobs alone
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import (  # noqa: E402
    REPO,
    finished,
    machine,
    machine_block,
    names_of,
    run_job,
    seeds_of,
)

RUNS = REPO / "benchmarks" / "runs" / "mapping"
RESULTS = REPO / "benchmarks" / "results" / "mapping"

SETTING = ["+experiment=apartment"]
"""Every job's overrides: dataset=apartment model=sdf online, as conf/experiment/apartment.yaml
sets it for any RGB-D folder; nothing is set per apartment."""

METHODS = {
    "centralized": ["algorithm=centralized"],
    "cadmm": ["algorithm=cadmm", "topology=ring"],
    "independent": ["algorithm=independent"],
    # the preset's choices, each undone in turn on the server (the ablation)
    "centralized_keyframe5": ["algorithm=centralized", "train.keyframe_every=5"],
    "centralized_truncation10": ["algorithm=centralized", "model.truncation=0.1"],
    "centralized_no_after": ["algorithm=centralized", "train.after_arrival=0"],
    "cadmm_every2": ["algorithm=cadmm", "topology=ring", "comm.every=2"],
    "cadmm_every4": ["algorithm=cadmm", "topology=ring", "comm.every=4"],
    "cadmm_lean": ["algorithm=cadmm", "topology=ring", "comm=lean"],
    # int4's full range + zstd, as the README writes it for mapping (the report's jobs ran the
    # same wire as comm.compress=int4 comm.entropy=zstd, before comm.int_levels existed)
    "cadmm_int4zstd": ["algorithm=cadmm", "topology=ring", "comm=lean", "comm.int_levels=7"],
}
PHASES = (
    ("centralized", "cadmm", "independent"),
    ("centralized_keyframe5", "centralized_truncation10", "centralized_no_after"),
    ("cadmm_every2", "cadmm_every4"),
    ("cadmm_lean", "cadmm_int4zstd"),
)
"""The order of the jobs: each phase over every apartment before the next phase."""


def job_name(method: str, seed: int) -> str:
    return f"s{seed}_{method}"


def job_overrides(method: str, seed: int) -> list[str]:
    return [*METHODS[method], f"dataset.scene_seed={seed}", f"seed={seed}"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0,1,2,3,4", help="apartments of the family")
    parser.add_argument("--methods", default=",".join(METHODS), help="comma-separated subset")
    parser.add_argument("--reuse", action="store_true", help="reuse finished runs")
    parser.add_argument(
        "--report", action="store_true",
        help="start no job: the report of the finished runs among the jobs asked for",
    )
    parser.add_argument("--runs", type=Path, default=RUNS)
    parser.add_argument("--results", type=Path, default=RESULTS)
    args = parser.parse_args()
    methods = names_of(args.methods, METHODS, "method")
    seeds = seeds_of(args.seeds)
    done: dict[tuple[str, int], dict] = {}
    for phase in PHASES:
        for seed in seeds:
            for method in (m for m in phase if m in methods):
                name = job_name(method, seed)
                overrides = [*SETTING, *job_overrides(method, seed)]
                if args.report and not finished(args.runs / name, overrides):
                    print(f"not run with this config: {name}", flush=True)
                    continue
                reuse = args.reuse or args.report
                done[method, seed] = run_job(overrides, args.runs / name, reuse=reuse)
    if not done:
        sys.exit("no finished job to report on")
    from mapping_report import write_report

    args.results.mkdir(parents=True, exist_ok=True)
    here = machine()  # before the report's files change the tree
    jobs = {job_name(m, s): job_overrides(m, s) for m, s in done}
    write_report(done, args.runs, args.results, here, SETTING, jobs)
    (args.results / "record.json").write_text(
        json.dumps({"machine": here, "jobs": list(jobs)}, indent=1)
    )
    print(f"report: {args.results / 'report.md'}")
    print(machine_block(here))


if __name__ == "__main__":
    main()
