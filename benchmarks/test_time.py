"""Times the test suite and the fast loop and writes benchmarks/results/tests.md.

    python benchmarks/test_time.py                          # the whole suite, then the fast loop
    python benchmarks/test_time.py --args '-m "not slow"'   # or any other pytest arguments
    python benchmarks/test_time.py --args '' --args tests/e2e --out /tmp/tests.md

Runs pytest once per ``--args`` in its own process and records its wall time and the CPU time
(user + system) of that process and its children. On a machine shared with other jobs the wall
time grows with the load and the CPU time much less: the fast loop runs torch on one thread and
starts no process, so on an idle machine its wall time is about its CPU time plus the few
seconds its timing tests sleep. The load average before and after says how busy the machine
was. The plugin benchmarks/cpu_times.py records each test's CPU and wall seconds; the report
lists the slowest tests of each run by CPU time.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import REPO, machine, machine_block

from ddnerf.io import write_text

RUNS = ["", '-m "not slow"']
"""The whole suite as .ci/run runs it, then the fast loop."""
SLOWEST = 15


def data_line() -> str:
    """Whether the tests on the real scenes ran: they read DDNERF_DATA, else the folder
    ../shared/data beside the repository, and skip when neither holds the scenes."""
    root = Path(os.environ.get("DDNERF_DATA", REPO.parent / "shared" / "data"))
    found = (root / "nerf_synthetic" / "lego").is_dir()
    where = "DDNERF_DATA" if os.environ.get("DDNERF_DATA") else "../shared/data"
    state = "found, the tests on the real scenes ran" if found else "absent, those tests skipped"
    return f"the real scenes ({where}): {state}"


def cpu_s() -> float:
    """User + system seconds of the finished children of this process."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def per_test(prefix: Path) -> dict[str, list[float]]:
    """{test id: [cpu s, wall s]} from the files cpu_times.py wrote (one per process)."""
    times: dict[str, list[float]] = {}
    for path in prefix.parent.glob(prefix.name + ".*.json"):
        times.update(json.loads(path.read_text()))
    return times


def time_run(args: str) -> dict:
    """One pytest run with ``args``: its summary line, wall and CPU seconds, load, per test."""
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "cpu_times"]
    cmd += shlex.split(args)
    with tempfile.TemporaryDirectory() as tmp:
        prefix = Path(tmp) / "times"
        env = dict(os.environ, DDNERF_TEST_TIMES=str(prefix))
        env["PYTHONPATH"] = os.pathsep.join([str(REPO / "benchmarks"), env.get("PYTHONPATH", "")])
        load_before = os.getloadavg()
        cpu0, t0 = cpu_s(), time.perf_counter()
        proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, env=env)
        wall, cpu = time.perf_counter() - t0, cpu_s() - cpu0
        load_after = os.getloadavg()
        times = per_test(prefix)
    lines = proc.stdout.strip().splitlines()
    summary = lines[-1] if lines else "(no output)"
    return {
        "args": args,
        "counts": re.sub(r" in [0-9.]+s.*$", "", summary.strip("= ")),
        "wall": wall,
        "cpu": cpu,
        "load": (load_before[0], load_after[0]),
        "times": times,
        "proc": proc,
    }


def run_row(run: dict) -> str:
    command = f"`python -m pytest -q {run['args']}`".replace("-q `", "-q`")
    before, after = run["load"]
    return (
        f"| {command} | {run['counts']} | {run['wall']:.1f} | {run['cpu']:.1f} | "
        f"{before:.1f}, {after:.1f} |"
    )


def slowest_table(run: dict) -> list[str]:
    """The run's slowest tests by CPU time, with their wall time."""
    ranked = sorted(run["times"].items(), key=lambda kv: -kv[1][0])[:SLOWEST]
    total = sum(cpu for cpu, _ in run["times"].values())
    lines = [
        f"Slowest {len(ranked)} tests of `python -m pytest -q {run['args']}` by CPU time "
        f"(the {len(run['times'])} tests' CPU times sum to {total:.0f} s; a module's shared "
        "run counts for its first test):",
        "",
        "| test | CPU s | wall s |",
        "|---|---|---|",
    ]
    lines += [f"| `{name}` | {cpu:.1f} | {wall:.1f} |" for name, (cpu, wall) in ranked]
    return [*lines, ""]


def report(runs: list[dict], info: dict[str, str]) -> str:
    quoted = " ".join(f"--args {shlex.quote(r['args'])}" for r in runs)
    lines = [
        "# Test suite time",
        "",
        f"Produced by `python benchmarks/test_time.py {quoted}` (do not edit by hand).",
        "",
        machine_block(info),
        f"- data: {data_line()}",
        "",
        "| command | tests | wall s | CPU s (user + system) | load average before, after (1 min) |",
        "|---|---|---|---|---|",
        *[run_row(r) for r in runs],
        "",
        "On a shared machine the wall time includes waiting for the cores; the CPU time is "
        "what the run itself used (its processes and their children, on either core).",
        "",
    ]
    for run in runs:
        lines += slowest_table(run) if run["times"] else []
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--args", action="append", help="pytest arguments (one string); repeat for more runs"
    )
    parser.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "tests.md"))
    args = parser.parse_args()
    info = machine()
    runs = [time_run(a) for a in (args.args or RUNS)]
    text = report(runs, info)
    write_text(args.out, text)
    print(text)
    for run in runs:
        if run["proc"].returncode != 0:
            print(run["proc"].stdout[-3000:], run["proc"].stderr[-2000:], sep="\n", file=sys.stderr)
    sys.exit(max(r["proc"].returncode for r in runs))


if __name__ == "__main__":
    main()
