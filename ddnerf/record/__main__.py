"""``python -m ddnerf.record merge RUN_DIR``: one ``record.rrd`` from the parts in ``record/``.

A run merges its parts itself at its end. Run this for a run that stopped before (a crash, a
stalled neighbour), or after copying the parts of agents that ran on other machines into the
run folder's ``record/``. The team size is results.json's, else ``--agents``, else the number
of agents that have a part.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from ddnerf.record import RecorderUnavailable, build_recorder


def _agents(run_dir: Path, given: int | None) -> int:
    if given is not None:
        return given
    results = run_dir / "results.json"
    if results.exists():
        return int(json.loads(results.read_text())["agents"])
    ranks = {p.name.split(".")[0] for p in (run_dir / "record").glob("agent_*.rrd")}
    return len(ranks)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ddnerf.record")
    sub = parser.add_subparsers(dest="command", required=True)
    merge = sub.add_parser("merge", help="merge record/agent_*.rrd into record.rrd")
    merge.add_argument("run_dir", type=Path)
    merge.add_argument("--agents", type=int, default=None, help="the team size")
    args = parser.parse_args(argv)
    parts = sorted((args.run_dir / "record").glob("agent_*.rrd"))
    if not parts:
        print(f"ddnerf: error: {args.run_dir / 'record'}: no agent_*.rrd to merge", file=sys.stderr)
        return 2
    try:
        build_recorder("rerun")  # one line naming the extra when rerun-sdk is missing
    except RecorderUnavailable as e:
        print(f"ddnerf: error: {e}", file=sys.stderr)
        return 2
    from ddnerf.record.rerun_recorder import merge_parts

    try:
        out = merge_parts(args.run_dir, _agents(args.run_dir, args.agents))
    except ValueError as e:
        print(f"ddnerf: error: {e}", file=sys.stderr)
        return 2
    print(f"merged {len(parts)} part(s) into {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
