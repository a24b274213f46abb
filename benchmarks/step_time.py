"""Seconds per training step of a finished run's trained field, in this process (2 threads).

    python benchmarks/step_time.py RUN_DIR [RUN_DIR ...]

For before/after comparisons of the hot path: the same field, views and batch size each time.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import torch
from throughput_worker import agent0_step


def step_ms(run_dir: Path, steps: int = 30, repeats: int = 5) -> float:
    model, loss_fn, _ = agent0_step(run_dir)
    opt = torch.optim.Adam(model.parameters(), lr=1e-6)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            opt.zero_grad()
            loss_fn().backward()
            opt.step()
        times.append((time.perf_counter() - t0) / steps)
    return 1e3 * statistics.median(times)


if __name__ == "__main__":
    torch.set_num_threads(2)
    for arg in sys.argv[1:]:
        print(f"{arg}: {step_ms(Path(arg)):.1f} ms per step", flush=True)
