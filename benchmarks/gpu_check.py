"""GPU check: the same 2-agent fast-field run on CUDA and on the CPU, with PSNR and times.

    python benchmarks/gpu_check.py                     # the default run's scene and field
    python benchmarks/gpu_check.py --rounds 150 --out outputs/gpu_check

Both runs use the default config (``model=fast``, the procedural scene, C-ADMM on a ring) with
``agents=2``, differing only in ``train.device`` (``cuda``, then ``cpu``). The check passes when
every agent's held-out PSNR on CUDA is within ``--tolerance`` dB (0.3) of the CPU run's mean;
it prints both runs' wall-clock time, training time and PSNR, and exits 1 when the check fails.
The two runs draw their rays from different generators (one on the GPU, one on the CPU), so
their PSNRs agree only to within run-to-run spread, not bit for bit.

Needs a machine with CUDA and a CUDA build of torch (the pinned CPU wheel has none): without
one it stops with one line and exit code 2. It has not been run on the project's 2-core
development machine, which has no GPU; docs/gpu.md says where it has been run.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch
from common import REPO, machine, run_job


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=None, help="train.rounds (default: config's)")
    p.add_argument("--tolerance", type=float, default=0.3, help="allowed PSNR gap in dB")
    p.add_argument("--out", type=Path, default=REPO / "outputs" / "gpu_check")
    return p.parse_args(argv)


def agent_psnrs(results: dict) -> list[float]:
    """Each agent's held-out PSNR, in rank order, from a run's results.json."""
    return [float(a["psnr"]) for a in sorted(results["per_agent"], key=lambda a: a["rank"])]


def compare(gpu: list[float], cpu: list[float], tolerance: float) -> tuple[bool, float]:
    """``(passed, worst gap)``: the largest |PSNR_gpu,i − mean_i PSNR_cpu,i| over agents i."""
    ref = sum(cpu) / len(cpu)
    gap = max(abs(p - ref) for p in gpu)
    return gap <= tolerance, gap


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    if not torch.cuda.is_available():
        sys.stderr.write(
            f"gpu_check: CUDA is not available (torch {torch.__version__}); run it on a "
            "machine with a GPU and a CUDA build of torch\n"
        )
        return 2
    common = ["agents=2"] + ([f"train.rounds={args.rounds}"] if args.rounds else [])
    runs = {}
    for device in ("cuda", "cpu"):
        t0 = time.perf_counter()
        results = run_job([*common, f"train.device={device}"], args.out / device)
        runs[device] = (results, time.perf_counter() - t0)
    info = machine()
    print(f"machine: {info['cpu']} ({info['cores']} cores), {torch.cuda.get_device_name(0)}")
    print(f"torch {info['torch']}, python {info['python']}, commit {info['commit']}")
    for device, (results, wall) in runs.items():
        compute_s = max(float(a["compute_s"]) for a in results["per_agent"])
        psnrs = ", ".join(f"{p:.2f}" for p in agent_psnrs(results))
        print(
            f"{device:>4}: {wall:7.1f} s end to end, {results['wall_s']:7.1f} s in the run, "
            f"{compute_s:7.1f} s computing (slowest agent), PSNR {psnrs} dB"
        )
    ok, gap = compare(agent_psnrs(runs["cuda"][0]), agent_psnrs(runs["cpu"][0]), args.tolerance)
    verdict = "passed" if ok else "FAILED"
    print(f"{verdict}: largest PSNR gap {gap:.2f} dB (tolerance {args.tolerance} dB)")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
