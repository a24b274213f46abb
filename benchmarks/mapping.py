"""Room-scale RGB-D mapping (paper Figs. 1, 4, 7, Table II): C-ADMM vs centralised vs independent.

Three robots explore the three zones of the procedural room (``dataset=room``), frames arriving
online, ``train.frames_per_round`` per round. The benchmark trains

- ``cadmm`` (3 agents on a ring), ``centralized`` (one server with every robot's frames, each at
  its robot's pace) and ``independent`` (3 agents, no communication);
- ``cadmm`` with ``comm.every`` 2 and 4 (communication every 2nd / 4th round);
- ``cadmm`` with ρ = 1e-4, 1e-3 and 1e-1 (the experiment's ρ is 1e-2);
- the three main jobs again on another room (``dataset.scene_seed=1``), ρ unchanged;

then writes benchmarks/results/mapping/report.md with the per-agent mesh metrics, the
completion ratio of each agent on the surface only the others saw, the communication table
(raw RGB-D tensors and files against weights) and the ``comm.every`` sweep, and PNGs: every
agent's mesh from a fixed viewpoint beside the ground truth, and the unseen-part completion.

    python benchmarks/mapping.py                 # all runs (about 35 min on 2 cores)
    python benchmarks/mapping.py --reuse         # rebuild the report from finished runs
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import REPO, machine, machine_block, run_job  # noqa: E402

RUNS = REPO / "benchmarks" / "runs" / "mapping"
RESULTS = REPO / "benchmarks" / "results" / "mapping"

SETTING = ["+experiment=room"]
"""Every job's overrides: dataset=room model=sdf train.mode=online with a CPU-sized field and
its step sizes (conf/experiment/room.yaml)."""

JOBS = {
    "cadmm": ["algorithm=cadmm", "topology=ring"],
    "centralized": ["algorithm=centralized"],
    "independent": ["algorithm=independent"],
    "cadmm_every2": ["algorithm=cadmm", "topology=ring", "comm.every=2"],
    "cadmm_every4": ["algorithm=cadmm", "topology=ring", "comm.every=4"],
    # how the SDF field's rho = 1e-2 (models/sdf.py) was chosen ("cadmm" is the 1e-2 run)
    "cadmm_rho1e-4": ["algorithm=cadmm", "topology=ring", "algorithm.rho=1e-4"],
    "cadmm_rho1e-3": ["algorithm=cadmm", "topology=ring", "algorithm.rho=1e-3"],
    "cadmm_rho1e-1": ["algorithm=cadmm", "topology=ring", "algorithm.rho=1e-1"],
    # ρ was chosen on room 0: another room (furniture, colours, trajectory phases) and seed
    "room1_cadmm": ["algorithm=cadmm", "topology=ring", "dataset.scene_seed=1", "seed=1"],
    "room1_centralized": ["algorithm=centralized", "dataset.scene_seed=1", "seed=1"],
    "room1_independent": ["algorithm=independent", "dataset.scene_seed=1", "seed=1"],
}
LABELS = {
    "cadmm": "C-ADMM",
    "centralized": "centralized",
    "independent": "independent",
    "cadmm_every2": "C-ADMM, comm.every=2",
    "cadmm_every4": "C-ADMM, comm.every=4",
    "cadmm_rho1e-4": "C-ADMM, ρ = 1e-4",
    "cadmm_rho1e-3": "C-ADMM, ρ = 1e-3",
    "cadmm_rho1e-1": "C-ADMM, ρ = 1e-1",
    "room1_cadmm": "C-ADMM",
    "room1_centralized": "centralized",
    "room1_independent": "independent",
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", default=",".join(JOBS), help="comma-separated subset of jobs")
    parser.add_argument("--reuse", action="store_true", help="reuse finished runs")
    parser.add_argument("--runs", type=Path, default=RUNS)
    parser.add_argument("--results", type=Path, default=RESULTS)
    args = parser.parse_args()
    names = args.jobs.split(",")
    unknown = sorted(set(names) - set(JOBS))
    if unknown:
        sys.exit(f"unknown job(s) {unknown}; valid: {list(JOBS)}")
    done = {}
    for name in names:
        done[name] = run_job([*SETTING, *JOBS[name]], args.runs / name, reuse=args.reuse)
    from mapping_report import write_report

    args.results.mkdir(parents=True, exist_ok=True)
    here = machine()  # before the report's files change the tree
    write_report(done, args.runs, args.results, here, [*SETTING], JOBS, LABELS)
    (args.results / "record.json").write_text(
        json.dumps({"machine": here, "jobs": list(done)}, indent=1)
    )
    print(f"report: {args.results / 'report.md'}")
    print(machine_block(here))


if __name__ == "__main__":
    main()
