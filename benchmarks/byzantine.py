"""A neighbour that lies: honest agents' PSNR under each attack, with and without the defence.

    python benchmarks/byzantine.py [--rounds 30] [--topologies ring3,complete4]

Every job is a small C-ADMM run of the procedural scene (``model=tiny``); agent 1 lies from
round ``--attack-round`` on (``fault.byzantine``: scale ×10, random noise of Θ's norm, a stale
Θ, the change reversed), with ``algorithm.robust=none`` and ``algorithm.robust=auto``. The
honest agents' mean test PSNR is compared with the clean run without the defence; the clean run
with the defence shows what the defence costs when nobody lies.

Writes benchmarks/results/trust.md (the "A neighbour that lies" section, replacing it), after
every job, so an interrupted benchmark leaves the rows it finished. Run folders go to
benchmarks/runs/trust/byzantine/.
"""

from __future__ import annotations

import argparse
import statistics
from datetime import datetime, timezone
from pathlib import Path

from auth_cost import write_section
from common import REPO, machine, machine_block, run_job

from ddnerf import checkpoint
from ddnerf.faults import BYZANTINE

SECTION = "## A neighbour that lies"
TOPOLOGIES = {
    "ring3": ["agents=3", "topology=ring"],
    "complete4": ["agents=4", "topology=complete"],
}
LIAR = 1
OUT = REPO / "benchmarks" / "runs" / "trust" / "byzantine"


def common(rounds: int) -> list[str]:
    return [
        "model=tiny", "dataset.resolution=24", "dataset.train_views=12", "dataset.test_views=3",
        f"train.rounds={rounds}", "train.batch_rays=256", "train.log_every=1000",
        "train.checkpoint_every=0", "algorithm.lr=1e-2", "algorithm.lr_final=1e-3",
    ]


def honest_psnr(results: dict) -> float:
    return statistics.mean(a["psnr"] for a in results["per_agent"] if a["rank"] != LIAR)


def refused(run_dir: Path, results: dict) -> int:
    """Messages the honest agents judged outliers (from their final checkpoints)."""
    total = 0
    for a in results["per_agent"]:
        if a["rank"] != LIAR:
            state = checkpoint.load(checkpoint.agent_path(run_dir, results["rounds"], a["rank"]))
            total += len(state["algorithm"].get("links_refused", []))
    return total


def goals(deltas: dict[tuple[str, str | None], list[float]]) -> list[str]:
    """One generated line per topology: the goals (≤ 0.5 dB lost under each attack with the
    defence, ≤ 0.1 dB cost without an attack) against the measured Δ, worst seed."""
    lines = []
    for topo in dict.fromkeys(t for t, _ in deltas):
        attacks = {a: min(d) for (t, a), d in deltas.items() if t == topo and a is not None}
        if not attacks or (topo, None) not in deltas:
            continue
        worst = min(attacks, key=attacks.get)
        cost = min(deltas[topo, None])
        lines.append(
            f"- {topo}: with the defence the worst attack is {worst} ({attacks[worst]:+.2f} dB at "
            f"the worst seed; goal ≥ −0.50: {'met' if attacks[worst] >= -0.5 else 'NOT met'}); "
            f"without an attack the defence costs {cost:+.2f} dB at the worst seed (goal "
            f"≥ −0.10: {'met' if cost >= -0.1 else 'NOT met'})."
        )
    return lines


def job_times(out: Path) -> str:
    """When the jobs behind the table ran: the first and last results.json times (a finished
    job whose config matches is reused, not run again)."""
    stamps = sorted(p.stat().st_mtime for p in out.glob("*/results.json"))
    if not stamps:
        return ""
    first, last = (
        datetime.fromtimestamp(t, timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        for t in (stamps[0], stamps[-1])
    )
    return f"The jobs ran between {first} and {last} (their results.json times). "


def section(rows: list[str], args, deltas: dict | None = None) -> str:
    cmd = f"python benchmarks/byzantine.py --rounds {args.rounds} "
    cmd += f"--attack-round {args.attack_round} --topologies {args.topologies} --seeds {args.seeds}"
    return "\n".join(
        [
            SECTION,
            "",
            f"Produced by `{cmd}`. {job_times(OUT)}The machine was shared with other jobs (2 "
            "cores for several workers); PSNR does not depend on that.",
            "",
            machine_block(machine()),
            "",
            "Every job: `python -m ddnerf.train " + " ".join(common(args.rounds)) + " "
            "<topology> seed=<seed> algorithm.robust=<none|auto> [fault.rank=1 "
            f"fault.byzantine=<attack> fault.byzantine_round={args.attack_round}]`. Honest PSNR: "
            "the mean test PSNR of the agents other than agent 1, averaged over the seeds "
            f"({args.seeds}); Δ: against the clean run without the defence of the same seed, "
            "as the mean and the worst seed; refused: messages the honest agents judged "
            "outliers, summed over the seeds (``auto`` = ``drop``).",
            "",
            "| topology | attack | honest PSNR, none | Δ none (mean / worst) | honest PSNR, auto "
            "| Δ auto (mean / worst) | refused (auto) |",
            "|---|---|---|---|---|---|---|",
            *rows,
            "",
            *goals(deltas or {}),
            "",
        ]
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=30)
    parser.add_argument("--attack-round", type=int, default=12)
    parser.add_argument("--topologies", default="ring3,complete4")
    parser.add_argument("--seeds", default="0,1,2", help="comma-separated; mean and worst")
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    out = OUT
    rows, deltas = [], {}
    for topo in args.topologies.split(","):
        psnr, count = {}, {}
        for attack in (None, *BYZANTINE):
            lie = [] if attack is None else [f"fault.rank={LIAR}", f"fault.byzantine={attack}"]
            lie += [] if attack is None else [f"fault.byzantine_round={args.attack_round}"]
            for seed in seeds:
                base = common(args.rounds) + TOPOLOGIES[topo] + [f"seed={seed}"]
                for rule in ("none", "auto"):
                    run_dir = out / f"{topo}-{attack or 'clean'}-{rule}-seed{seed}"
                    res = run_job(base + lie + [f"algorithm.robust={rule}"], run_dir, reuse=True)
                    psnr[attack, rule, seed] = honest_psnr(res)
                    count[attack, rule, seed] = refused(run_dir, res)
            delta = {
                rule: [psnr[attack, rule, s] - psnr[None, "none", s] for s in seeds]
                for rule in ("none", "auto")
            }
            deltas[topo, attack] = delta["auto"]
            mean = {r: statistics.mean(psnr[attack, r, s] for s in seeds) for r in delta}
            cells = [
                f"{mean[r]:.2f} | {statistics.mean(delta[r]):+.2f} / {min(delta[r]):+.2f}"
                for r in ("none", "auto")
            ]
            total = sum(count[attack, "auto", s] for s in seeds)
            name = attack or "none (clean)"
            rows.append(f"| {topo} | {name} | {cells[0]} | {cells[1]} | {total} |")
            write_section(SECTION, section(rows, args, deltas))
    print(section(rows, args, deltas))


if __name__ == "__main__":
    main()
