"""Forward + backward time of the hash-grid encoding: reference vs fused (and optionally inductor).

Times `HashGrid(kernel="reference")` against `HashGrid(kernel="fused")` (the C++ operator of
`ddnerf.models.hashgrid_kernel`) on the same tables and points, at 1 and at 2 threads, side by
side in one process: for each thread count, R interleaved rounds, each timing every variant once;
the table reports the median and the best round. ``--compile`` adds the reference encoding under
`torch.compile` (inductor), the other approach considered.

    python benchmarks/hashgrid_kernel.py --out benchmarks/results/hashgrid_kernel.md

Sizes: ``--config fast`` is model=fast's grid (8 levels, 2^14 rows, 2 features, 16 to 256),
``--config sdf`` model=sdf's (16 levels, 2^16 rows, 2 features, 16 to 512); both by default.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch
from common import machine, machine_block

from ddnerf.models.hashgrid import HashGrid
from ddnerf.models.hashgrid_kernel import fused_available

CONFIGS = {
    "fast": {"levels": 8, "features": 2, "log2_table": 14, "base_res": 16, "max_res": 256},
    "sdf": {"levels": 16, "features": 2, "log2_table": 16, "base_res": 16, "max_res": 512},
}


def step(grid: torch.nn.Module, x: torch.Tensor, out_grad: torch.Tensor) -> None:
    """One forward + backward into the tables (the training step's use of the encoding)."""
    grid.zero_grad(set_to_none=True)
    grid(x).backward(out_grad)


def forward_only(grid: torch.nn.Module, x: torch.Tensor) -> None:
    with torch.no_grad():
        grid(x)


def time_ms(fn: Callable[[], None]) -> float:
    start = time.perf_counter()
    fn()
    return 1e3 * (time.perf_counter() - start)


def measure(config: str, points: int, rounds: int, threads: int, use_compile: bool) -> list[dict]:
    """Median and best times (ms) of each variant at `threads` threads."""
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    reference = HashGrid(**CONFIGS[config], init_scale=1.0, kernel="reference")
    fused = HashGrid(**CONFIGS[config], init_scale=1.0, kernel="fused")
    fused.load_state_dict(reference.state_dict())
    variants: dict[str, torch.nn.Module] = {"reference": reference, "fused": fused}
    if use_compile:
        variants["inductor"] = torch.compile(reference)
    x = torch.rand(points, 3)
    out_grad = torch.randn(points, reference.out_dim)
    for grid in variants.values():  # warm-up (and, for inductor, compilation)
        for _ in range(2):
            step(grid, x, out_grad)
            forward_only(grid, x)
    times = {name: {"fwd": [], "step": []} for name in variants}
    for _ in range(rounds):
        for name, grid in variants.items():
            times[name]["fwd"].append(time_ms(lambda g=grid: forward_only(g, x)))
            times[name]["step"].append(time_ms(lambda g=grid: step(g, x, out_grad)))
    rows = []
    ref_step = statistics.median(times["reference"]["step"])
    for name, t in times.items():
        step_median = statistics.median(t["step"])
        rows.append(
            {
                "config": config,
                "threads": threads,
                "kernel": name,
                "fwd_median": statistics.median(t["fwd"]),
                "fwd_best": min(t["fwd"]),
                "step_median": step_median,
                "step_best": min(t["step"]),
                "speedup": ref_step / step_median,
            }
        )
    return rows


def build_seconds() -> float:
    """Seconds `fused_available` took in this process (the build, or loading the cached one)."""
    start = time.perf_counter()
    ok = fused_available()
    if not ok:
        sys.exit("the fused kernel is not available here: nothing to compare")
    return time.perf_counter() - start


def report(rows: list[dict], args: argparse.Namespace, load_s: float) -> str:
    lines = [
        "# Hash-grid encoding: fused C++ operator vs reference",
        "",
        f"Command: `python benchmarks/hashgrid_kernel.py {' '.join(sys.argv[1:])}`",
        "",
        machine_block(machine()),
        f"- Load average (1 min) at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores",
        "- The machine was shared with other jobs (expect ±10 % or worse on single numbers;",
        "  the kernels ran interleaved, so their ratios are the comparison); float32",
        f"- {args.points} uniform random points in [0, 1]³, {args.rounds} interleaved rounds "
        "per thread count, median (best) in ms",
        f"- Loading the fused operator took {load_s:.1f} s in this process (a build if the "
        "extensions cache had none for this source, else loading the cached library)",
        "",
        "| grid | threads | kernel | forward ms | forward + backward ms | speed-up (fwd+bwd) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['config']} | {r['threads']} | {r['kernel']} | "
            f"{r['fwd_median']:.1f} ({r['fwd_best']:.1f}) | "
            f"{r['step_median']:.1f} ({r['step_best']:.1f}) | {r['speedup']:.2f}x |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=65536)
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--config", choices=[*CONFIGS, "all"], default="all")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--compile", action="store_true", help="also time torch.compile")
    parser.add_argument("--out", type=Path, help="write the Markdown table here")
    args = parser.parse_args()
    load_s = build_seconds()
    configs = list(CONFIGS) if args.config == "all" else [args.config]
    rows = []
    for config in configs:
        for threads in args.threads:
            rows += measure(config, args.points, args.rounds, threads, args.compile)
            print(f"done: {config} at {threads} thread(s)", file=sys.stderr, flush=True)
    text = report(rows, args, load_s)
    print(text)
    if args.out:
        from ddnerf.eval.report import write_atomic

        write_atomic(args.out, lambda f: f.write(text.encode()))


if __name__ == "__main__":
    main()
