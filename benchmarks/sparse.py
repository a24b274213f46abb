"""Sparse-view benchmark (paper Table III and Fig. 6) and the agent-count study (Table I analog).

    python benchmarks/sparse.py --data PATH             # lego and fern under PATH, every table
    python benchmarks/sparse.py --data PATH --reuse     # keep finished runs with the same config
    python benchmarks/sparse.py --data PATH --only table3

Table III: lego with 4 training views and fern with 3 (farthest-point selection of camera
centres), one agent with all of them (centralized) against 2 C-ADMM agents that split them
without overlap, 3 seeds each, plus two controls on seed 0 (one agent with twice the rays per
step; two agents that never talk). Table I: lego with 12 views, 1, 2, 3 and 4 agents. Every job
uses the same model, rounds × B steps per agent, learning rate and ρ: the library defaults,
searched for neither side. Writes benchmarks/results/sparse/report.md and its PNGs; run folders
go under benchmarks/runs/sparse/.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path
from typing import Any

from common import default_data_root, machine, run_job
from sparse_report import OUT, RUNS, SEEDS, SPARSE_VIEWS, TABLE1_AGENTS, TABLE1_VIEWS, report

# model=small with one skip (γ(x) re-enters before the third trunk layer, as NeRF's does before
# its sixth): the input incorporation the paper's Fig. 6 argument is about. 32 samples per ray
# and no hierarchical pass, so that 3000 steps per agent fit. A first trial at 750 steps with
# 32 + 32 samples (train.rounds=150 model.n_fine=32) was dropped: on lego seed 0 neither side
# had fitted its training views, and both scored at the all-white floor (1 agent 9.97 dB,
# 2 agents 9.75 and 9.74; an all-white image 9.66).
COMMON = [
    "model=small",
    "model.skips=[1]",
    "model.n_fine=0",
    "train.rounds=600",
    "train.batch_rays=512",
    "train.log_every=10",
    "train.eval_every=100",
]


def scene_overrides(scene: str, data: Path) -> list[str]:
    """lego at 100×100 (downscale 2 of the 200×200 copy), 10 test views; fern at 252×189
    (images_8 shrunk 2 more), its 3 held-out views (every 8th image)."""
    if scene == "lego":
        root = data / "nerf_synthetic" / "lego"
        return ["dataset=blender", f"dataset.root={root}", "dataset.downscale=2"] + [
            "dataset.test_views=10"
        ]
    root = data / "nerf_llff_data" / "fern"
    return ["dataset=llff", f"dataset.root={root}", "dataset.downscale=16"]


def algo_overrides(agents: int) -> list[str]:
    return ["algorithm=centralized"] if agents == 1 else ["algorithm=cadmm", f"agents={agents}"]


def table3_jobs(data: Path) -> list[tuple[str, list[str]]]:
    jobs = []
    for seed in SEEDS:  # seed-major, so a partial run already has both sides of each seed
        for scene, views in SPARSE_VIEWS.items():
            for agents in (1, 2):
                name = f"t3-{scene}-{agents}agent-s{seed}"
                over = [*COMMON, *scene_overrides(scene, data), *algo_overrides(agents)]
                jobs.append((name, [*over, f"dataset.num_views={views}", f"seed={seed}"]))
    return jobs


def control_jobs(data: Path) -> list[tuple[str, list[str]]]:
    """Seed 0 of each Table III scene, two controls: one agent given the rays of both agents
    (batch ×2: the same compute as the 2-agent team) and two agents that never talk."""
    jobs = []
    for scene, views in SPARSE_VIEWS.items():
        base = [*scene_overrides(scene, data), f"dataset.num_views={views}", "seed=0"]
        double = [o if o != "train.batch_rays=512" else "train.batch_rays=1024" for o in COMMON]
        jobs.append((f"ctl-{scene}-1agent-2xbatch", [*double, *base, "algorithm=centralized"]))
        alone = [*COMMON, *base, "algorithm=independent", "agents=2"]
        jobs.append((f"ctl-{scene}-2independent", alone))
    return jobs


def table1_jobs(data: Path) -> list[tuple[str, list[str]]]:
    jobs = []
    for agents in TABLE1_AGENTS:
        over = [*COMMON, *scene_overrides("lego", data), *algo_overrides(agents)]
        jobs.append((f"t1-lego-{agents}agent", [*over, f"dataset.num_views={TABLE1_VIEWS}"]))
    return jobs


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=default_data_root())
    parser.add_argument("--only", choices=("table3", "table1", "controls"), default=None)
    parser.add_argument("--reuse", action="store_true", help="keep finished runs, same config")
    parser.add_argument("--rounds", type=int, default=None, help="fewer rounds: a quick check")
    args = parser.parse_args()
    if args.rounds is not None:
        COMMON[COMMON.index("train.rounds=600")] = f"train.rounds={args.rounds}"
    for sub in ("nerf_synthetic/lego", "nerf_llff_data/fern"):
        if not (args.data / sub).is_dir():
            sys.exit(f"{sub} not found under {args.data}; pass --data PATH")
    t3 = table3_jobs(args.data) if args.only in (None, "table3") else []
    t1 = table1_jobs(args.data) if args.only in (None, "table1") else []
    ctl = control_jobs(args.data) if args.only in (None, "controls") else []
    per_seed = 2 * len(SPARSE_VIEWS)
    jobs = t3[:per_seed] + t1 + t3[per_seed:] + ctl  # every table early, more seeds after
    t0 = time.perf_counter()
    results: dict[str, Any] = {}
    commands = []
    for i, (name, overrides) in enumerate(jobs):
        print(f"[{i + 1}/{len(jobs)}] {name}", flush=True)
        run_dir = RUNS / name
        commands.append(shlex.join(["python", "-m", "ddnerf.train", *overrides]))
        results[name] = run_job(overrides, run_dir, reuse=args.reuse)
    OUT.mkdir(parents=True, exist_ok=True)
    total = sum(r.get("job_wall_s", 0.0) for r in results.values())
    print(f"{time.perf_counter() - t0:.0f} s in this call", flush=True)
    text = report(results, commands, machine(), total, COMMON)
    data_str = str(args.data)
    (OUT / "report.md").write_text(text.replace(data_str, "PATH"))
    print(f"wrote {OUT / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
