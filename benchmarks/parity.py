"""Runs the same short jobs on two commits and says, job by job, whether their numbers agree.

    python benchmarks/parity.py --before COMMIT [--after COMMIT] --out benchmarks/results/parity.md

A refactor that moves code must not move numbers. Each commit is checked out into a temporary
git worktree, and every job of ``JOBS`` runs there as a user would run it
(``python -m ddnerf.train OVERRIDES``) in a run folder of its own. Then the numbers of each
job's ``results.json`` (every number under ``per_agent``, ``mean``, ``consensus_distance``,
``iterations``, ``communication``, ``model_bytes``, ``mapping``; clocks excluded) and the
losses of its ``metrics.jsonl`` are compared between the commits, exactly: a job is
"bit-identical" when every compared number is equal as a float.

The jobs are the default run, the baselines' algorithms and graphs, the byte-saving codec and
the RGB-D mapping preset on generated apartments, each shortened (fewer rounds or frames) so
that both commits' jobs finish in minutes on 2 cores: a shortened run takes the same code path.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import REPO, machine, machine_block

from ddnerf.io import write_text

JOBS: dict[str, list[str]] = {
    "default run (20 rounds)": ["train.rounds=20"],
    "default run, comm=lean": ["train.rounds=20", "comm=lean"],
    "default run, scene seed 1": ["train.rounds=20", "dataset.scene_seed=1"],
    "dsgd": ["train.rounds=20", "algorithm=dsgd"],
    "dsgt": ["train.rounds=20", "algorithm=dsgt"],
    "centralized": ["train.rounds=20", "algorithm=centralized"],
    "independent": ["train.rounds=20", "algorithm=independent"],
    "baselines ring3 cadmm": ["+experiment=baselines-ring3-cadmm", "train.rounds=8"],
    "baselines complete4 dsgt": ["+experiment=baselines-complete4-dsgt", "train.rounds=8"],
    "baselines ring3 cadmm, drop 25%": [
        "+experiment=baselines-ring3-cadmm-drop25", "train.rounds=8",
    ],
    "proximity3 dsgd": ["+experiment=proximity3-dsgd", "train.rounds=8"],
    "model=small, grid of 4": ["train.rounds=10", "model=small", "agents=4", "topology=grid"],
    "apartment mapping, plan 0": ["+experiment=apartment", "dataset.frames=24"],
    "apartment mapping, plan 1": [
        "+experiment=apartment", "dataset.frames=24", "dataset.scene_seed=1",
    ],
    "apartment mapping, centralized": [
        "+experiment=apartment", "dataset.frames=24", "algorithm=centralized",
    ],
}
"""Job name -> overrides of ``python -m ddnerf.train``."""

COMPARED = ("per_agent", "mean", "consensus_distance", "iterations", "communication",
            "model_bytes", "mapping")
CLOCKS = ("wall_s", "seconds", "_s", "time")


def numbers(tree: object, prefix: str = "") -> dict[str, float]:
    """Every number in a JSON tree by its path (``per_agent.0.psnr``), clocks left out."""
    out: dict[str, float] = {}
    if isinstance(tree, dict):
        for key, value in tree.items():
            if any(key == c or key.endswith(c) for c in CLOCKS):
                continue
            out.update(numbers(value, f"{prefix}{key}."))
    elif isinstance(tree, list):
        for i, value in enumerate(tree):
            out.update(numbers(value, f"{prefix}{i}."))
    elif isinstance(tree, (int, float)) and not isinstance(tree, bool):
        out[prefix.rstrip(".")] = float(tree)
    return out


def job_numbers(run_dir: Path) -> dict[str, float]:
    """The compared numbers of one finished run: results.json's and metrics.jsonl's losses."""
    results = json.loads((run_dir / "results.json").read_text())
    out = numbers({k: results[k] for k in COMPARED if k in results})
    for i, line in enumerate((run_dir / "metrics.jsonl").read_text().splitlines()):
        row = json.loads(line)
        for key in ("loss", "objective"):
            if key in row and row[key] is not None:
                out[f"metrics.{i}.{key}"] = float(row[key])
    return out


def run_jobs(commit: str, work: Path) -> dict[str, dict]:
    """Check out ``commit`` into a worktree under ``work`` and run every job there."""
    tree = work / commit
    subprocess.run(["git", "worktree", "add", "--detach", str(tree), commit], cwd=REPO,
                   check=True, capture_output=True)
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = {}
    try:
        for name, overrides in JOBS.items():
            run_dir = work / f"{commit}-{len(out)}"
            cmd = [sys.executable, "-m", "ddnerf.train", *overrides, f"hydra.run.dir={run_dir}",
                   "train.progress=false"]
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if proc.returncode != 0:
                tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
                out[name] = {"error": " / ".join(tail), "wall": wall}
            else:
                out[name] = {"numbers": job_numbers(run_dir), "wall": wall}
            print(f"{commit} {name}: {wall:.0f} s", "error" if "error" in out[name] else "",
                  flush=True)
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=REPO)
    return out


def cached_jobs(commit: str, cache: str | None) -> dict[str, dict]:
    """The jobs' results of ``commit``: from ``cache/COMMIT.json`` when it holds every job,
    else run (and kept there when a cache is given)."""
    path = Path(cache) / f"{commit}.json" if cache else None
    if path is not None and path.is_file():
        kept = json.loads(path.read_text())
        if set(kept) == set(JOBS):
            return kept
    with tempfile.TemporaryDirectory() as tmp:
        runs = run_jobs(commit, Path(tmp))
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(runs))
    return runs


def compare(before: dict, after: dict) -> tuple[str, str]:
    """(verdict, detail) of one job: bit-identical, or which numbers differ and by how much."""
    if "error" in before or "error" in after:
        return "failed", before.get("error") or after.get("error")
    a, b = before["numbers"], after["numbers"]
    missing = sorted(set(a) ^ set(b))
    differ = [k for k in sorted(set(a) & set(b))
              if not (a[k] == b[k] or (math.isnan(a[k]) and math.isnan(b[k])))]
    if not missing and not differ:
        return "bit-identical", f"{len(a)} numbers"
    worst = max((abs(a[k] - b[k]) for k in differ), default=0.0)
    detail = f"{len(differ)} of {len(a)} differ (largest {worst:.3g}: {differ[:3]})"
    if missing:
        detail += f"; in one only: {missing[:3]}"
    return "differs", detail


def headline(result: dict) -> str:
    """Mean PSNR, or the mean F-score of a mapping run, for the table."""
    if "numbers" not in result:
        return "-"
    n = result["numbers"]
    for key in ("mapping.mean.fscore", "mean.fscore", "mean.psnr"):
        if key in n:
            return f"{key.split('.')[-1]} {n[key]:.4f}"
    return "-"


def short_commit(commit: str) -> str:
    """The short hash of ``commit`` (a name such as HEAD is resolved now, once)."""
    return subprocess.run(["git", "rev-parse", "--short", commit], cwd=REPO, check=True,
                          capture_output=True, text=True).stdout.strip()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", required=True, help="commit before the change")
    parser.add_argument("--after", default="HEAD", help="commit after it (default: HEAD)")
    parser.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "parity.md"))
    parser.add_argument("--cache", help="folder keeping each commit's numbers (COMMIT.json): a "
                        "commit already there is not run again")
    args = parser.parse_args()
    before, after = short_commit(args.before), short_commit(args.after)
    runs = {c: cached_jobs(c, args.cache) for c in (before, after)}
    rows = []
    for name, overrides in JOBS.items():
        verdict, detail = compare(runs[before][name], runs[after][name])
        rows.append(f"| {name} | `{' '.join(overrides)}` | {headline(runs[before][name])} | "
                    f"{headline(runs[after][name])} | {verdict} | {detail} |")
    same = sum("| bit-identical |" in r for r in rows)
    text = (
        "# Same numbers before and after a refactor\n\n"
        f"Produced by `python benchmarks/parity.py --before {before} --after {after}` "
        "(do not edit by hand).\n\n" + machine_block(machine()) + "\n\n"
        f"{same} of {len(rows)} jobs bit-identical: every number of results.json (clocks "
        "excluded) and every loss of metrics.jsonl equal.\n\n"
        f"| job | overrides | before ({before}) | after ({after}) | verdict | compared |\n"
        "|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n"
    )
    write_text(Path(args.out), text)
    print(text)


if __name__ == "__main__":
    main()
