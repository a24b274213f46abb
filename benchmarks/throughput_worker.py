"""In-process measurements for benchmarks/throughput.py, one per call, on a finished run folder.

    python benchmarks/throughput_worker.py count RUN_DIR OUT.json     # matrix FLOPs of one step
    python benchmarks/throughput_worker.py matmul OUT.json THREADS    # GFLOP/s of those shapes
    python benchmarks/throughput_worker.py profile RUN_DIR OUT.json   # torch.profiler, 10 steps

The step is agent 0's: its trained field (the run's final checkpoint, occupancy grid included),
its own training views, a fresh batch of the run's ``train.batch_rays`` rays.
"""

from __future__ import annotations

import json
import sys
import time
from collections import Counter
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import FlopCounterMode

from ddnerf import checkpoint
from ddnerf.config import to_config
from ddnerf.data import load_dataset
from ddnerf.faults import Faults
from ddnerf.tasks import TASKS, Partition

aten = torch.ops.aten


class MatmulShapes(TorchDispatchMode):
    """Records (m, k, n) of every matrix product, forward and backward."""

    def __init__(self) -> None:
        super().__init__()
        self.shapes: Counter = Counter()

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func in (aten.mm.default, aten.addmm.default):
            a, b = (args[0], args[1]) if func is aten.mm.default else (args[1], args[2])
            self.shapes[(a.shape[0], a.shape[1], b.shape[1])] += 1
        return func(*args, **(kwargs or {}))


def agent0_step(run_dir: Path):
    """(model, loss_fn, threads) of agent 0 of the run in ``run_dir``."""
    results = json.loads((run_dir / "results.json").read_text())
    cfg = to_config(results["config"])
    train, _ = load_dataset(cfg.dataset, run_dir / "data")
    model = checkpoint.load_model(checkpoint.agent_path(run_dir, cfg.train.rounds, 0))
    threads = max(1, torch.get_num_threads() // max(results["agents"], 1))
    gen = torch.Generator().manual_seed(1)
    task = TASKS[cfg.task](cfg, 0)
    views = task.prepare(train, Partition.of_run(cfg, train, 0), run_dir / "data")
    task.start_round(cfg.train.rounds - 1)  # an online run's last round: every frame held
    return model, task.loss_fn(model, views, gen, Faults(cfg.fault, 0)), threads


def count(run_dir: Path, out: Path) -> None:
    model, loss_fn, _ = agent0_step(run_dir)
    loss_fn()  # the occupancy grid's update, if due, is not part of the counted step
    shapes = MatmulShapes()
    with FlopCounterMode(display=False) as flops, shapes:
        loss_fn().backward()
    listed = [[m, k, n, c] for (m, k, n), c in sorted(shapes.shapes.items())]
    by_shapes = sum(2 * m * k * n * c for m, k, n, c in listed)
    out.write_text(
        json.dumps({"flops_per_step": flops.get_total_flops(), "shape_flops": by_shapes,
                    "shapes": listed})
    )


def matmul(shapes_file: Path, threads: int) -> None:
    """Times the recorded products for about 3 s; prints GFLOP/s."""
    torch.set_num_threads(threads)
    listed = json.loads(shapes_file.read_text())["shapes"]
    pairs = [(torch.randn(m, k), torch.randn(k, n), c) for m, k, n, c in listed]
    flops = sum(2 * a.shape[0] * a.shape[1] * b.shape[1] * c for a, b, c in pairs)
    for a, b, _ in pairs:  # warm-up
        a @ b
    reps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < 3.0:
        for a, b, c in pairs:
            for _ in range(c):
                a @ b
        reps += 1
    print(f"GFLOP/s {flops * reps / (time.perf_counter() - t0) / 1e9:.3f}")


def profile_steps(run_dir: Path, out: Path, steps: int = 10) -> None:
    model, loss_fn, _ = agent0_step(run_dir)
    torch.set_num_threads(max(1, torch.get_num_threads()))
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)

    def step() -> None:
        opt.zero_grad()
        loss_fn().backward()
        opt.step()

    for _ in range(3):
        step()
    t0 = time.perf_counter()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(steps):
            step()
    wall = (time.perf_counter() - t0) / steps
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    top = sorted(events, key=lambda e: e.self_cpu_time_total, reverse=True)[:15]
    rows = [[e.key, e.self_cpu_time_total / 1e3 / steps, 100 * e.self_cpu_time_total / total,
             e.count // steps] for e in top]
    out.write_text(json.dumps({"ms_per_step": 1e3 * wall, "threads": torch.get_num_threads(),
                               "top": rows}))


if __name__ == "__main__":
    what = sys.argv[1]
    if what == "count":
        count(Path(sys.argv[2]), Path(sys.argv[3]))
    elif what == "matmul":
        matmul(Path(sys.argv[2]), int(sys.argv[3]))
    elif what == "profile":
        profile_steps(Path(sys.argv[2]), Path(sys.argv[3]))
    else:
        sys.exit(f"unknown measurement {what!r}: count, matmul or profile")
