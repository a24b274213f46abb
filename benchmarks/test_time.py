"""Times the fast test loop and writes benchmarks/results/tests.md.

    python benchmarks/test_time.py                 # python -m pytest -m "not slow", once
    python benchmarks/test_time.py --args tests    # or any other pytest arguments

Runs pytest once in its own process and records its wall time and the CPU time (user + system)
of that process and its children. On a machine shared with other jobs the wall time grows with
the load and the CPU time much less: the fast loop runs torch on one thread and starts no
process, so on an idle machine its wall time is about its CPU time plus the few seconds its
timing tests sleep. The load average before and after says how busy the machine was.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import shlex
import subprocess
import sys
import time
from pathlib import Path

from common import REPO, machine, machine_block

from ddnerf.io import write_text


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--args", default='-m "not slow"', help="pytest arguments (one string)")
    parser.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "tests.md"))
    args = parser.parse_args()
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *shlex.split(args.args)]
    info = machine()
    load_before = os.getloadavg()
    cpu0, t0 = cpu_s(), time.perf_counter()
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    wall, cpu = time.perf_counter() - t0, cpu_s() - cpu0
    load_after = os.getloadavg()
    lines = proc.stdout.strip().splitlines()
    summary = lines[-1] if lines else "(no output)"
    counts = re.sub(r" in [0-9.]+s.*$", "", summary.strip("= "))
    text = "\n".join(
        [
            "# Test suite time",
            "",
            f"Produced by `python benchmarks/test_time.py --args {shlex.quote(args.args)}` "
            "(do not edit by hand).",
            "",
            machine_block(info),
            f"- data: {data_line()}",
            "",
            f"    python -m pytest -q {args.args}",
            "",
            "| tests | wall s | CPU s (user + system) | load average before, after (1 min) |",
            "|---|---|---|---|",
            f"| {counts} | {wall:.1f} | {cpu:.1f} | {load_before[0]:.1f}, {load_after[0]:.1f} |",
            "",
            "On a shared machine the wall time includes waiting for the cores; the CPU time is "
            "what the run itself used.",
            "",
        ]
    )
    write_text(args.out, text)
    print(text)
    if proc.returncode != 0:
        print(proc.stdout[-3000:], proc.stderr[-2000:], sep="\n", file=sys.stderr)
        sys.exit(proc.returncode)


if __name__ == "__main__":
    main()
