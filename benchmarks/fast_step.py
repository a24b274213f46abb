"""Where a training step of the fast field goes, before and after the fused kernel and marching.

The step is centralised ``+experiment=fast`` on lego 100×100 (``dataset=blender
dataset.downscale=2 algorithm=centralized``): 1024 rays of 128 samples, Adam. One field is
first trained for ``--warmup`` steps (so its occupancy grid has settled, as in a real run);
every variant then starts from that state and takes the same steps:

- ``before``: the reference hash-grid encoding and the dense renderer (the code before);
- ``kernel``: the fused encoding, dense renderer;
- ``after``: the fused encoding and the packed renderer (``ddnerf.rendering.marching``).

Times are ms per step (median of ``--rounds`` interleaved rounds of ``--steps`` steps, the
occupancy updates included); then torch.profiler's top operators by self CPU time per variant.

    python benchmarks/fast_step.py --data ../shared/data --out benchmarks/results/fast_step.md
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch
from common import default_data_root, machine, machine_block, resolved
from torch.profiler import ProfilerActivity, profile

from ddnerf.config import to_config
from ddnerf.data import load_dataset
from ddnerf.faults import Faults
from ddnerf.models import build_model
from ddnerf.tasks import TASKS

VARIANTS = {"before": ("reference", False), "kernel": ("fused", False), "after": ("fused", True)}
"""name -> (model.kernel, FastField.march)."""


def overrides(data: Path) -> list[str]:
    return [
        "+experiment=fast", "dataset=blender", f"dataset.root={data / 'nerf_synthetic/lego'}",
        "dataset.downscale=2", "algorithm=centralized", "agents=1",
    ]


def stepper(cfg, model, views, seed: int):  # noqa: ANN001
    """One training step (loss, backward, Adam) of `model` on `views`, as a closure."""
    task = TASKS[cfg.task](cfg, 0)
    loss_fn = task.loss_fn(model, views, torch.Generator().manual_seed(seed), Faults(cfg.fault, 0))
    opt = torch.optim.Adam(model.parameters(), lr=cfg.algorithm.lr)

    def step() -> None:
        opt.zero_grad(set_to_none=True)
        loss_fn().backward()
        opt.step()

    return step


def variant(cfg, state: dict, views, name: str):  # noqa: ANN001
    kernel, march = VARIANTS[name]
    model_cfg = dataclasses.replace(cfg.model, kernel=kernel)
    model = build_model(model_cfg)
    model.load_state_dict(state)
    model.coarse.march = march
    assert model.coarse.grid.kernel == kernel, f"{name}: kernel {model.coarse.grid.kernel}"
    return stepper(dataclasses.replace(cfg, model=model_cfg), model, views, seed=1)


def profile_table(step, steps: int, top: int) -> list[tuple[str, float, float]]:  # noqa: ANN001
    """(operator, self CPU ms per step, share of the total self time) of the `top` largest."""
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(steps):
            step()
    events = [e for e in prof.key_averages() if e.self_cpu_time_total > 0]
    total = sum(e.self_cpu_time_total for e in events)
    events.sort(key=lambda e: e.self_cpu_time_total, reverse=True)
    return [
        (e.key, e.self_cpu_time_total / 1e3 / steps, e.self_cpu_time_total / total)
        for e in events[:top]
    ]


def profile_sections(tables: dict, steps: int) -> list[str]:
    """Markdown lines: one table per variant of `profile_table`'s rows."""
    lines = []
    for name, rows in tables.items():
        lines += ["", f"## Profile: {name} (self CPU time, {steps} steps, with profiler overhead)"]
        lines += ["", "| operator | ms per step | share |", "| --- | --- | --- |"]
        lines += [f"| `{op}` | {ms:.2f} | {100 * share:.1f} % |" for op, ms, share in rows]
    return lines


def interleaved_ms(steps: dict, rounds: int, per_round: int) -> dict[str, list[float]]:
    """Each variant's ms per step in each of `rounds` rounds of `per_round` steps, the
    variants taking turns round by round (so a noisy neighbour slows them alike), after one
    warm-up step each (allocator, caches)."""
    times: dict[str, list[float]] = {name: [] for name in steps}
    for step in steps.values():
        step()
    for _ in range(rounds):
        for name, step in steps.items():
            start = time.perf_counter()
            for _ in range(per_round):
                step()
            times[name].append(1e3 * (time.perf_counter() - start) / per_round)
    return times


def warmed_up(cfg, views, steps: int, cache: Path | None) -> tuple[dict, float]:  # noqa: ANN001
    """The field's state after `steps` training steps and the seconds they took; read from
    `cache` when it exists (written there otherwise), so the warm-up can run apart."""
    if cache is not None and cache.exists():
        saved = torch.load(cache, weights_only=True)
        if saved["steps"] == steps:
            return saved["state"], saved["seconds"]
    torch.manual_seed(cfg.seed)
    model = build_model(cfg.model)
    warm = stepper(cfg, model, views, seed=0)
    t0 = time.perf_counter()
    for _ in range(steps):
        warm()
    seconds = time.perf_counter() - t0
    state = copy.deepcopy(model.state_dict())
    if cache is not None:
        torch.save({"steps": steps, "seconds": seconds, "state": state}, cache)
    return state, seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=default_data_root())
    parser.add_argument("--warmup", type=int, default=300)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--state", type=Path, help="cache of the warmed-up field")
    parser.add_argument("--warm-only", action="store_true", help="only fill --state")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cfg = to_config(resolved(overrides(args.data)))
    with tempfile.TemporaryDirectory() as tmp:
        train, _ = load_dataset(cfg.dataset, Path(tmp))
    state, warm_s = warmed_up(cfg, train, args.warmup, args.state)
    model = build_model(cfg.model)
    model.load_state_dict(state)
    occupied = model.coarse.occupancy.fraction()
    if args.warm_only:
        return
    steps = {name: variant(cfg, state, train, name) for name in VARIANTS}
    times = interleaved_ms(steps, args.rounds, args.steps)
    tables = {name: profile_table(step, 10, 12) for name, step in steps.items()}
    text = report(args, machine(), warm_s, occupied, times, tables)
    print(text)
    if args.out:
        from ddnerf.eval.report import write_atomic

        write_atomic(args.out, lambda f: f.write(text.encode()))


def report(args, mach, warm_s, occupied, times, tables) -> str:  # noqa: ANN001
    base = statistics.median(times["before"])
    lines = [
        "# Fast field: one training step before and after (lego 100×100, centralised)",
        "",
        f"Command: `python benchmarks/fast_step.py {' '.join(sys.argv[1:])}`",
        "",
        machine_block(mach),
        f"- Load average (1 min) at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores",
        "- The machine was shared with other jobs: expect ±10 % or worse on single numbers;",
        "  the variants ran interleaved, so their ratios are the comparison.",
        f"- Config: `{' '.join(overrides(Path('DATA')))}`, {args.threads} threads; "
        f"warm-up {args.warmup} steps ({warm_s:.1f} s, fused and packed), after which "
        f"{100 * occupied:.1f} % of the occupancy grid's cells were occupied",
        "",
        "| variant | hash grid | renderer | ms per step (median of rounds) | speed-up |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, (kernel, march) in VARIANTS.items():
        median = statistics.median(times[name])
        renderer = "packed (marching)" if march else "dense"
        lines.append(f"| {name} | {kernel} | {renderer} | {median:.1f} | {base / median:.2f}x |")
    lines += profile_sections(tables, 10)
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
