"""Milliseconds per training step of a finished run's trained field, in this process.

    python benchmarks/step_time.py RUN_DIR [RUN_DIR ...] [--threads N] [--out FILE.md]

The step is agent 0's (``throughput_worker.agent0_step``): its trained field, its own views, a
fresh batch of the run's ``train.batch_rays`` rays, one Adam step. Each run is timed twice,
side by side and interleaved: with subnormal floats kept, and flushed to zero as the agents'
training loop runs (``agent.subnormals_flushed``). The field is the trained one, since a fresh
field's values are not yet where subnormals show; the optimiser is a fresh Adam each time.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import torch
from common import machine, machine_block
from throughput_worker import agent0_step

from ddnerf.agent import subnormals_flushed


def step_ms(run_dir: Path, steps: int = 20, repeats: int = 5) -> tuple[float, float]:
    """(median ms per step keeping subnormals, ... flushing them), repeats interleaved."""
    model, loss_fn, _ = agent0_step(run_dir)
    opt = torch.optim.Adam(model.parameters(), lr=1e-6)

    def timed() -> float:
        t0 = time.perf_counter()
        for _ in range(steps):
            opt.zero_grad()
            loss_fn().backward()
            opt.step()
        return 1e3 * (time.perf_counter() - t0) / steps

    timed()  # warm-up: the allocator and the kernel's first call
    kept, flushed = [], []
    for _ in range(repeats):
        kept.append(timed())
        with subnormals_flushed():
            flushed.append(timed())
    return statistics.median(kept), statistics.median(flushed)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="finished run folders")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (an agent's share)")
    parser.add_argument("--out", type=Path, help="also write the table here (Markdown)")
    args = parser.parse_args()
    for run in args.runs:
        if not (run / "results.json").exists():
            sys.exit(f"{run}: no results.json (not a finished run folder)")
    torch.set_num_threads(args.threads)
    here = machine()
    lines = [
        "# Training step time: subnormal floats kept or flushed",
        "",
        f"Produced by `python benchmarks/step_time.py RUN_DIR ... --threads {args.threads}` "
        "(do not edit by hand): agent 0's step of each finished run, with its trained field; "
        "the median of 5 interleaved repeats of 20 steps each way.",
        "",
        machine_block(here),
        "",
        "| run | ms per step, subnormals kept | ms per step, flushed (as training runs) | ratio |",
        "|---|---|---|---|",
    ]
    load = os.getloadavg()[0]
    for run in args.runs:
        kept, flushed = step_ms(run)
        lines.append(f"| {run.name} | {kept:.1f} | {flushed:.1f} | {kept / flushed:.2f}× |")
        print(lines[-1], flush=True)
    lines += [
        "",
        f"Load average (1 min) before, after: {load:.1f}, {os.getloadavg()[0]:.1f}. On a shared "
        "machine both columns include waiting for the cores; their ratio is what this measures.",
    ]
    text = "\n".join(lines) + "\n"
    if args.out:
        args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
