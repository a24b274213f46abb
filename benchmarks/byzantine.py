"""A neighbour that lies: what the honest agents lose, whenever the lie starts, with the defence.

    python benchmarks/byzantine.py                      # the whole grid (many hours on 2 cores)
    python benchmarks/byzantine.py --fields fast --graphs ring3 --seeds 0
    python benchmarks/byzantine.py --reuse              # run only the jobs not finished yet
    python benchmarks/byzantine.py --report             # the report of the finished jobs alone

Every job is ``python -m ddnerf.train`` with C-ADMM and ``algorithm.robust=auto`` on one field
(``--fields``: ``fast``, the default run on the built-in scene; ``small``, ``model=small`` on
lego 100×100; ``tiny``, ``model=tiny`` at 24×24) and one graph (``--graphs``: ``ring3`` and
``complete4`` with agent 1 lying, ``ring6`` with agents 1 and 4 lying: not neighbours), for
each seed: the clean run without the defence (the reference), the clean run with it (what it
costs), and each attack (``--attacks``: scale ×10, random noise of Θ's norm, a stale Θ, the
change reversed) from each start round (``--starts``). Δ: the honest agents' mean test PSNR
against the clean run without the defence of the same seed; refused: the liars' messages the
honest agents refused, of all they sent; false: honest messages refused (the goal: none).

``--long N`` adds the clean pair at N rounds (fast, ring3, the first seed): false refusals over
a long run. ``--mapping`` adds RGB-D mapping of a generated apartment (``+experiment=apartment``,
3 robots on a ring, robot 1 lying from round 0 with each attack): the honest robots' F-score
against the clean run without the defence. ``--undefended`` adds each attack without the
defence, for comparison. A run whose training diverged (it stopped on a non-finite loss) is a
result: its cell says so, with the round. The jobs run in the order the report needs them
most (the first seed's cells first), so an interrupted benchmark leaves a true partial report.

Writes benchmarks/results/trust.md (the "A neighbour that lies" section, replacing it) after
every job. Run folders go to benchmarks/runs/trust/byzantine/.
"""

from __future__ import annotations

import argparse
import math
import shlex
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from auth_cost import write_section  # noqa: E402
from common import (  # noqa: E402
    REPO,
    default_data_root,
    machine,
    machine_block,
    names_of,
    run_all,
    seeds_of,
)

from ddnerf.algorithms.robust import TESTS  # noqa: E402
from ddnerf.faults import BYZANTINE  # noqa: E402

SECTION = "## A neighbour that lies"
RUNS = REPO / "benchmarks" / "runs" / "trust" / "byzantine"
TINY = [
    "model=tiny", "dataset.resolution=24", "dataset.train_views=12", "dataset.test_views=3",
    "train.batch_rays=256", "algorithm.lr=1e-2", "algorithm.lr_final=1e-3",
]


def fields(data: Path) -> dict[str, tuple[list[str], int]]:
    """Each field's overrides and rounds."""
    lego = data / "nerf_synthetic" / "lego"
    small = ["dataset=blender", f"dataset.root={lego}", "dataset.downscale=2", "model=small"]
    return {
        "fast": ([], 40),
        "small": ([*small, "train.batch_rays=512"], 40),
        "tiny": (TINY, 30),
    }


GRAPHS = {
    "ring3": (["agents=3", "topology=ring"], [1]),
    "complete4": (["agents=4", "topology=complete"], [1]),
    "ring6": (["agents=6", "topology=ring"], [1, 4]),
}
COMMON = ["algorithm=cadmm", "train.log_every=1000", "train.checkpoint_every=0"]
MAPPING = ["+experiment=apartment", "agents=3", "topology=ring", "train.checkpoint_every=0"]


def lie(attack: str, start: int, liars: list[int]) -> list[str]:
    more = [f"fault.also_lying=[{','.join(map(str, liars[1:]))}]"] if liars[1:] else []
    return [
        f"fault.rank={liars[0]}", f"fault.byzantine={attack}", f"fault.byzantine_round={start}",
        *more,
    ]


def jobs_of(args) -> list[tuple[str, list[str]]]:
    """Every job as (name, overrides), the most needed first: for each seed in turn, each
    field and graph's clean pair and cells."""
    kinds = fields(args.data)
    rules = ["auto", "none"] if args.undefended else ["auto"]
    jobs = []
    for s in args.seeds:
        for f in args.fields:
            overrides, rounds = kinds[f]
            for g in args.graphs:
                team, liars = GRAPHS[g]
                base = [*overrides, *team, *COMMON, f"train.rounds={rounds}", f"seed={s}"]
                stem = f"{f}-{g}-s{s}"
                for rule in ("none", "auto"):
                    jobs.append((f"{stem}-clean-{rule}", [*base, f"algorithm.robust={rule}"]))
                for a in args.attacks:
                    for r in args.starts:
                        for rule in rules:
                            run = [*base, *lie(a, r, liars), f"algorithm.robust={rule}"]
                            jobs.append((f"{stem}-{a}{r}-{rule}", run))
        if s == args.seeds[0] and args.mapping:
            scene = [f"dataset.scene_seed={s}", f"seed={s}"]
            for rule in ("none", "auto"):
                run = [*MAPPING, *scene, f"algorithm.robust={rule}"]
                jobs.append((f"apartment-s{s}-clean-{rule}", run))
            for a in args.attacks:
                extra = [*lie(a, 0, [1]), "algorithm.robust=auto"]
                jobs.append((f"apartment-s{s}-{a}0-auto", [*MAPPING, *scene, *extra]))
        if s == args.seeds[0] and args.long:
            base = [*COMMON, *GRAPHS["ring3"][0], f"train.rounds={args.long}", f"seed={s}"]
            for rule in ("none", "auto"):
                run = [*base, f"algorithm.robust={rule}"]
                jobs.append((f"long{args.long}-s{s}-clean-{rule}", run))
    return jobs


def honest_of(res: dict) -> list[dict]:
    cfg = res["config"]["fault"]
    liars = {cfg["rank"], *cfg["also_lying"]} if cfg["byzantine"] else set()
    return [a for a in res["per_agent"] if a["rank"] not in liars], liars


def summary(res: dict) -> dict:
    """The honest agents' mean PSNR (and F-score when mapping), the liars' messages they
    refused and sent, the honest messages they refused, and the tests that refused; for a run
    that stopped on a non-finite loss, ``{"stopped": the round it stopped in}``."""
    if "stopped" in res:
        return {"stopped": res["stopped"].get("round")}
    honest, liars = honest_of(res)
    start = res["config"]["fault"]["byzantine_round"] or 0
    links = sum(
        1 for a in honest for i, j in res["topology"]["edges"]
        if a["rank"] in (i, j) and {i, j} - {a["rank"]} <= liars
    )
    sent = links * max(res["rounds"] - start, 0) if liars else 0  # lies, one per link and round
    refusals = [r for a in honest for r in a.get("refusals", [])]
    fscores = {a["rank"]: (a.get("mesh") or {}).get("fscore") for a in honest}
    return {
        "psnr": statistics.mean(a["psnr"] for a in honest),
        "per_rank": {a["rank"]: a["psnr"] for a in res["per_agent"]},
        "honest": [a["rank"] for a in honest],
        "fscore": {r: f for r, f in fscores.items() if f is not None},  # per rank, %
        "refused": sum(1 for _, j, _ in refusals if j in liars),
        "sent": sent,
        "false": sum(1 for _, j, _ in refusals if j not in liars),
        "tests": sorted({t for _, j, t in refusals if j in liars}, key=TESTS.index),
        "screen": [a.get("screen", {}) for a in honest],
    }


def cell(values: list[float], stopped: list[int] | None = None) -> str:
    """``mean / worst`` of the Δs; runs that stopped on a non-finite loss are named (they have
    no Δ: the team's training diverged)."""
    text = f"{statistics.mean(values):+.2f} / {min(values):+.2f}" if values else "—"
    if stopped:
        rounds = ", ".join(str(r) for r in stopped)
        text = f"diverged ({len(stopped)} run(s), round {rounds})" + (
            f"; others {text}" if values else ""
        )
    return text


def stopped_rounds(by: dict, stem: str, seeds: list[int], tag: str, rule: str = "auto") -> list:
    """The round each seed's ``{stem}-s{seed}-{tag}-{rule}`` job stopped in, for those that
    stopped on a non-finite loss."""
    jobs = [by.get(f"{stem}-s{s}-{tag}-{rule}") for s in seeds]
    return [j["stopped"] for j in jobs if j and "stopped" in j]


def deltas(by: dict, stem: str, seeds: list[int], tag: str, rule: str = "auto") -> list[float]:
    """Δ PSNR of job ``{stem}-s{seed}-{tag}-{rule}``'s honest agents against the same agents in
    the clean run without the defence, for each seed that has both (and neither stopped)."""
    out = []
    for s in seeds:
        ref, job = by.get(f"{stem}-s{s}-clean-none"), by.get(f"{stem}-s{s}-{tag}-{rule}")
        if ref and job and "stopped" not in ref and "stopped" not in job:
            ranks = job["honest"]
            out.append(statistics.mean(job["per_rank"][r] - ref["per_rank"][r] for r in ranks))
    return out


def beyond_floor(by: dict, stem: str, seeds: list[int], args) -> list[tuple[float, str]]:
    """Each attack cell's Δ below the floor of its seed and start round: the scale attack from
    the same round, where the honest agents refused every one of its lies (they then trained
    without the liars' data from that round on). (Δ, job) for each cell that has a floor."""
    out = []
    for s in seeds:
        for r in args.starts:
            floor = by.get(f"{stem}-s{s}-scale{r}-auto")
            base = deltas(by, stem, [s], f"scale{r}")
            if not base or floor["refused"] != floor["sent"]:
                continue
            for a in args.attacks:
                d = deltas(by, stem, [s], f"{a}{r}")
                if d:
                    out.append((d[0] - base[0], f"{a} from round {r}, seed {s}"))
    return out


def counts(by: dict, stem: str, seeds: list[int], tag: str) -> tuple[int, int, int, set[str]]:
    """Liars' messages refused, lies sent, honest messages refused, and the tests that
    refused, summed over the seeds' ``{tag}-auto`` jobs."""
    rows = [by[n] for s in seeds if (n := f"{stem}-s{s}-{tag}-auto") in by]
    rows = [r for r in rows if "stopped" not in r]
    return (
        sum(r["refused"] for r in rows), sum(r["sent"] for r in rows),
        sum(r["false"] for r in rows), {t for r in rows for t in r["tests"]},
    )


def field_table(by: dict, stem: str, seeds: list[int], args) -> tuple[list, list, list]:
    """One field and graph: a row per attack, a column per start round (Δ mean / worst seed);
    with every cell's Δ and the clean runs' Δ."""
    clean = deltas(by, stem, seeds, "clean")
    references = [by[f"{stem}-s{s}-clean-none"].get("psnr") for s in seeds]
    reference = statistics.mean(p for p in references if p is not None)
    lines = [
        "", f"### {stem.replace('-', ', ')}", "",
        f"Clean PSNR without the defence {reference:.2f} dB (seeds "
        f"{', '.join(map(str, seeds))}); with it Δ {cell(clean)} dB, honest messages refused: "
        f"{counts(by, stem, seeds, 'clean')[2]}.",
        "",
        "| attack | " + " | ".join(f"from round {r}" for r in args.starts)
        + " | refused (of the lies) | false refusals | tests that refused |",
        "|---|" + "---|" * len(args.starts) + "---|---|---|",
    ]
    every = []
    for a in args.attacks:
        cells, refused, sent, false, tests = [], 0, 0, 0, set()
        for r in args.starts:
            d = deltas(by, stem, seeds, f"{a}{r}")
            stopped = stopped_rounds(by, stem, seeds, f"{a}{r}")
            undefended = deltas(by, stem, seeds, f"{a}{r}", "none")
            diverged = stopped_rounds(by, stem, seeds, f"{a}{r}", "none")
            every += d
            got = len(d) + len(stopped)
            few = f" ({got} of {len(seeds)} seeds)" if got and got < len(seeds) else ""
            none = f" (none: {cell(undefended, diverged)})" if undefended or diverged else ""
            cells.append(cell(d, stopped) + few + none)
            c = counts(by, stem, seeds, f"{a}{r}")
            refused, sent, false, tests = refused + c[0], sent + c[1], false + c[2], tests | c[3]
        names = ", ".join(sorted(tests, key=TESTS.index)) or "—"
        row = f"| {a} | " + " | ".join(cells) + f" | {refused} of {sent} | {false} | {names} |"
        lines.append(row)
    return lines, every, clean


def radiance_tables(by: dict, args) -> tuple[list[str], list[str]]:
    """Every field and graph's table, then the goal lines."""
    lines, goals = [], []
    for f in args.fields:
        for g in args.graphs:
            stem = f"{f}-{g}"
            seeds = [s for s in args.seeds if f"{stem}-s{s}-clean-none" in by]
            if not seeds:
                continue
            table, every, clean = field_table(by, stem, seeds, args)
            lines += table
            diverged = [
                n for n, row in by.items()
                if n.startswith(f"{stem}-") and n.endswith("-auto") and "stopped" in row
            ]
            if diverged:
                goals.append(
                    f"- {f}, {g}: NOT met: {len(diverged)} run(s) with the defence diverged "
                    f"({', '.join(diverged)})."
                )
            if every:
                w, c = min(every), min(clean) if clean else math.nan
                below = min(beyond_floor(by, stem, seeds, args), default=None)
                floor = (
                    f"; below the floor of its seed and round (the scale attack, every lie "
                    f"refused) by {-below[0]:.2f} dB at the worst ({below[1]})" if below else ""
                )
                goals.append(
                    f"- {f}, {g}: worst cell {w:+.2f} dB (goal ≥ −0.50: "
                    f"{'met' if w >= -0.5 else 'NOT met'}){floor}; the defence without an "
                    f"attack {c:+.2f} dB at the worst seed (goal ≥ −0.10: "
                    f"{'met' if c >= -0.1 else 'NOT met'})."
                )
    return lines, goals


def margins(by: dict) -> list[str]:
    """The closest honest links came to each limit, over every clean run with the defence."""
    worst: dict[str, float] = {}
    for name, row in by.items():
        if not name.endswith("clean-auto") or name.startswith("apartment"):
            continue
        for screen in row.get("screen", []):
            for test, value in screen.items():
                pick = min if test == "direction" else max
                worst[test] = pick(worst.get(test, value), value)
    if not worst:
        return []
    shown = ", ".join(f"{t} {worst[t]:.3f}" for t in TESTS if math.isfinite(worst.get(t, math.inf)))
    return [
        "",
        "Margins: over the messages the honest agents used in every clean run with the defence "
        f"above, the largest size and step ratios, the smallest cosine and the largest turn were "
        f"{shown} (limits: size 3, step 3, cosine ≥ 0, turn 0.02).",
    ]


def extra_tables(by: dict, args) -> list[str]:
    lines = []
    for s in args.seeds[:1]:
        n = f"long{args.long}-s{s}-clean"
        pair = [by.get(f"{n}-none"), by.get(f"{n}-auto")]
        if args.long and all(r and "stopped" not in r for r in pair):
            d = by[f"{n}-auto"]["psnr"] - by[f"{n}-none"]["psnr"]
            lines += [
                "", f"### A long clean run: fast, ring3, {args.long} rounds, seed {s}", "",
                f"PSNR {by[f'{n}-none']['psnr']:.2f} dB without the defence, Δ {d:+.2f} dB with "
                f"it; honest messages refused: {by[f'{n}-auto']['false']}.",
            ]
        ref = by.get(f"apartment-s{s}-clean-none")
        if args.mapping and ref and "stopped" not in ref:
            lines += [
                "", f"### RGB-D mapping: apartment {s}, 3 robots on a ring, robot 1 lying from "
                "round 0", "",
                "| run | honest robots' F-score % (robot: F) | worst Δ F-points "
                "| refused (of the lies) | false refusals |", "|---|---|---|---|---|",
            ]
            base = ref["fscore"]
            for tag in ["clean-none", "clean-auto", *(f"{a}0-auto" for a in args.attacks)]:
                row = by.get(f"apartment-s{s}-{tag}")
                if not row:
                    continue
                if "stopped" in row:
                    lines.append(f"| {tag} | {cell([], [row['stopped']])} | – | – | – |")
                    continue
                fs = row["fscore"]
                worst = min((fs[r] - base[r] for r in fs if r in base), default=math.nan)
                lines.append(
                    f"| {tag} | {', '.join(f'{r}: {f:.1f}' for r, f in fs.items())} | "
                    f"{worst:+.1f} | {row['refused']} of {row['sent']} | {row['false']} |"
                )
    return lines


def not_run(missing: list[str], names: list[str]) -> list[str]:
    """The jobs not run, counted per field and graph (or named, for the rest)."""
    groups: dict[str, list[int]] = {}
    for n in names:
        key = "-".join(n.split("-")[:2]) if not n.startswith(("apartment", "long")) else n
        groups.setdefault(key, [0, 0])[1] += 1
        groups[key][0] += n in missing
    return [
        f"- {k}: {m} of {t} jobs" if t > 1 else f"- {k}"
        for k, (m, t) in groups.items() if m
    ]


def write_report(done, commands, missing, jobs, args) -> None:
    names = [n for n, _ in jobs]
    by = {names[i]: summary(res) for i, res in done}
    tables, goals = radiance_tables(by, args)
    invocation = "python benchmarks/byzantine.py " + shlex.join(sys.argv[1:])
    text = [
        SECTION, "",
        f"Produced by `{invocation}` (every job's command is below). The machine was shared "
        "with other jobs (2 cores for several workers); PSNR does not depend on that.", "",
        machine_block(machine()), "",
        "Δ: the honest agents' mean test PSNR against the clean run without the defence of the "
        "same seed, as the mean / the worst seed (dB). Every attack's honest agents run "
        "`algorithm.robust=auto`. Where every lie is refused (scale and random rows: refused "
        "all), the cell is what the honest agents lose without the liars' data from that round "
        "on, the floor no defence that refuses lies can go below. Scale from round 0 and from "
        "round 1 differ only in whether round 0's messages (Θ⁰, the same for everyone) were "
        "used: how far apart they land is the spread of a run under a change that should not "
        "matter, against which the other cells are to be read.",
        *tables, *margins(by), *extra_tables(by, args), "", "### Goals", "",
        *(goals or ["- no field and graph finished yet"]), "", "### Not measured", "",
        *(not_run(missing, names) or ["- nothing: every job of this invocation ran"]),
        "", "### Commands", "", "```", *commands, "```", "",
    ]
    write_section(SECTION, "\n".join(text))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fields", default="fast,small,tiny")
    parser.add_argument("--graphs", default="ring3,complete4,ring6")
    parser.add_argument("--attacks", default=",".join(BYZANTINE))
    parser.add_argument("--starts", default="0,1,3,5,12,25")
    parser.add_argument("--seeds", default="0,1,2", help="comma-separated; mean and worst")
    parser.add_argument("--long", type=int, default=300, help="rounds of the long clean pair")
    parser.add_argument("--mapping", action=argparse.BooleanOptionalAction, default=True)
    parser.add_argument("--undefended", action="store_true")
    parser.add_argument("--data", type=Path, default=default_data_root())
    parser.add_argument("--reuse", action="store_true")
    parser.add_argument("--report", action="store_true")
    args = parser.parse_args()
    args.fields = names_of(args.fields, fields(args.data), "field")
    args.graphs = names_of(args.graphs, GRAPHS, "graph")
    args.attacks = names_of(args.attacks, BYZANTINE, "attack")
    args.starts = seeds_of(args.starts)
    args.seeds = seeds_of(args.seeds)
    if "small" in args.fields and not (args.data / "nerf_synthetic" / "lego").is_dir():
        sys.exit(f"lego not found under {args.data}; pass --data PATH or leave out --fields small")
    jobs = jobs_of(args)

    def write(done, commands, missing):
        write_report(done, commands, missing, jobs, args)

    run_all(jobs, RUNS, write, reuse=args.reuse, report_only=args.report, stopped_ok=True)


if __name__ == "__main__":
    main()
