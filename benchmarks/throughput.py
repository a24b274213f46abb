"""Speed benchmark: throughput per agent, a profile, small vs fast to a PSNR, codecs, overlap.

    python benchmarks/throughput.py --data PATH            # PATH holds nerf_synthetic/lego
    python benchmarks/throughput.py --data PATH --parts codecs,overlap --reuse

Every job trains on lego at 100×100 (``dataset.downscale=2`` of the 200×200 copy), on this
machine's cores, each agent a process with its share of them:

- throughput: 1 (centralized), 2, 3 and 4 C-ADMM agents on a ring, ``model=small`` and
  ``model=fast``, 40 rounds × 5 steps of 1024 rays, measured over the last 20. Rays per second
  per agent, seconds per round split into compute / communication / waiting / the rest
  (bookkeeping and snapshots), and the achieved GFLOP/s of the field's matrix products
  (counted with torch's FlopCounterMode on one step of the trained field) against plain matrix
  products of the same shapes, timed in as many concurrent processes as there are agents, with
  the same threads each.
- profile: torch.profiler over 10 steps of each trained field, the operators by self time.
- time to PSNR: ``model=small`` against ``model=fast`` at the foundation benchmark's budget
  (200 rounds × 5 steps), centralized and 3 C-ADMM agents, PSNR on the test views every few
  rounds; the training time (evaluations left out) at which fast reaches small's final PSNR.
- codecs: ``comm.compress`` none / fp16 / bf16 / int8 / int4 / topk (0.1 and 0.05), 3 C-ADMM
  agents, ``model=fast``, 100 rounds: PSNR against the bytes sent; all but fp16 and bf16 again
  with seed 1, for the spread between runs.
- overlap: a 10 Mbit/s, 20 ms emulated link, ``comm.overlap`` off and on.

Writes benchmarks/results/throughput/report.md and its plots (``throughput_report.py``); run
folders go to benchmarks/runs/throughput/.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from common import REPO, default_data_root, machine, run_job

RUNS = REPO / "benchmarks" / "runs" / "throughput"
OUT = REPO / "benchmarks" / "results" / "throughput"
PARTS = ("throughput", "profile", "time", "codecs", "overlap")

MODELS = {
    "small": ["model=small"],  # with the algorithm defaults: Adam 5e-3 -> 5e-4
    "fast": ["+experiment=fast"],  # model=fast, Adam 1e-2 -> 1e-3, C-ADMM rho 1e-5
}
ROUNDS = 200  # the foundation benchmark's lego budget, 200 rounds x 5 steps, for both fields
FAST_ROUNDS = 100  # codecs and overlap
CODECS = {
    "none": ["comm.compress=none"],
    "fp16": ["comm.compress=fp16"],
    "bf16": ["comm.compress=bf16"],
    "int8": ["comm.compress=int8"],
    "int4": ["comm.compress=int4"],
    "topk 0.1": ["comm.compress=topk", "comm.topk_fraction=0.1"],
    "topk 0.05": ["comm.compress=topk", "comm.topk_fraction=0.05"],
}
REPEAT = (
    "none",
    "int8",
    "int4",
    "topk 0.1",
    "topk 0.05",
)  # run again with seed 1: the spread between runs
LINK = ["comm.bandwidth_mbps=10", "comm.latency_ms=20"]


def lego(data: Path) -> list[str]:
    root = data / "nerf_synthetic" / "lego"
    return ["dataset=blender", f"dataset.root={root}", "dataset.downscale=2"]


def team(agents: int) -> list[str]:
    if agents == 1:
        return ["agents=1", "algorithm=centralized"]
    return [f"agents={agents}", "algorithm=cadmm", "topology=ring"]


def job(name: str, overrides: list[str], reuse: bool) -> dict:
    results = run_job(overrides, RUNS / name, reuse)
    results["name"] = name
    results["overrides"] = overrides
    results["dir"] = str(RUNS / name)
    return results


def throughput_jobs(data: Path, reuse: bool) -> list[dict]:
    out = []
    for model, extra in MODELS.items():
        for agents in (1, 2, 3, 4):
            overrides = [*lego(data), *team(agents), *extra, "train.rounds=40", "train.log_every=5"]
            res = job(f"throughput-{model}-{agents}", overrides, reuse)
            res["model_name"], res["n"] = model, agents
            res["flops"] = measure_flops(res, agents)
            out.append(res)
    return out


def measure_flops(res: dict, agents: int) -> dict:
    """Matrix FLOPs of one training step of agent 0's trained field, and the GFLOP/s of plain
    matrix products of the same shapes in ``agents`` concurrent processes."""
    run_dir = Path(res["dir"])
    shapes_file = run_dir / "matmul_shapes.json"
    cmd = [sys.executable, str(Path(__file__).with_name("throughput_worker.py"))]
    subprocess.run([*cmd, "count", str(run_dir), str(shapes_file)], cwd=REPO, check=True)
    counted = json.loads(shapes_file.read_text())
    threads = max(1, (len(__import__("os").sched_getaffinity(0))) // agents)
    workers = [
        subprocess.Popen(
            [*cmd, "matmul", str(shapes_file), str(threads)], cwd=REPO, stdout=subprocess.PIPE
        )
        for _ in range(agents)
    ]
    rates = [float(w.communicate()[0].decode().split()[-1]) for w in workers]
    return {**counted, "matmul_gflops": rates, "threads": threads}


def time_jobs(data: Path, reuse: bool) -> list[dict]:
    out = []
    for model, every in (("small", 20), ("fast", 5)):
        for agents in (1, 3):
            overrides = [*lego(data), *team(agents), *MODELS[model], f"train.rounds={ROUNDS}"]
            overrides += [f"train.eval_every={every}", f"train.log_every={every}"]
            res = job(f"time-{model}-{agents}", overrides, reuse)
            res["model_name"], res["n"] = model, agents
            out.append(res)
    return out


def codec_jobs(data: Path, reuse: bool) -> list[dict]:
    out = []
    jobs = [(name, 0) for name in CODECS] + [(name, 1) for name in REPEAT]
    for name, seed in jobs:
        overrides = [*lego(data), *team(3), *MODELS["fast"], f"train.rounds={FAST_ROUNDS}"]
        overrides += [*CODECS[name], "train.eval_every=20", "train.log_every=5"]
        label = f"codec-{name.replace(' ', '-')}"
        if seed:
            overrides.append(f"seed={seed}")
            label += f"-seed{seed}"
        res = job(label, overrides, reuse)
        res["codec"], res["seed"] = name, seed
        out.append(res)
    return out


def overlap_jobs(data: Path, reuse: bool) -> list[dict]:
    out = []
    for overlap in (False, True):
        overrides = [*lego(data), *team(3), *MODELS["fast"], f"train.rounds={FAST_ROUNDS}", *LINK]
        overrides += [f"comm.overlap={str(overlap).lower()}", "train.log_every=5"]
        res = job(f"overlap-{'on' if overlap else 'off'}", overrides, reuse)
        res["overlap"] = overlap
        out.append(res)
    return out


def profiles(time_runs: list[dict]) -> dict[str, str]:
    """The profile table of each model's trained centralized field (from the time-to-PSNR runs)."""
    out = {}
    worker = str(Path(__file__).with_name("throughput_worker.py"))
    for res in time_runs:
        if res["n"] != 1:
            continue
        target = Path(res["dir"]) / "profile.json"
        subprocess.run([sys.executable, worker, "profile", res["dir"], str(target)], check=True)
        out[res["model_name"]] = json.loads(target.read_text())
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=default_data_root())
    parser.add_argument("--parts", default=",".join(PARTS), help=f"any of {', '.join(PARTS)}")
    parser.add_argument("--reuse", action="store_true", help="read finished runs again")
    args = parser.parse_args()
    parts = args.parts.split(",")
    unknown = set(parts) - set(PARTS)
    if unknown:
        sys.exit(f"--parts: unknown {sorted(unknown)}; choose from {', '.join(PARTS)}")
    if not (args.data / "nerf_synthetic" / "lego").is_dir():
        sys.exit(f"lego not found under {args.data}; pass --data PATH")
    t0 = time.perf_counter()
    saved = RUNS / "record.json"  # the parts not run now come from the last invocation
    record = json.loads(saved.read_text()) if saved.exists() else {}
    record["machine"], record["data"] = machine(), str(args.data)
    if "time" in parts:
        record["time"] = time_jobs(args.data, args.reuse)
    if "profile" in parts:
        record["profile"] = profiles(record.get("time", []))
    if "throughput" in parts:
        record["throughput"] = throughput_jobs(args.data, args.reuse)
    if "codecs" in parts:
        record["codecs"] = codec_jobs(args.data, args.reuse)
    if "overlap" in parts:
        record["overlap"] = overlap_jobs(args.data, args.reuse)
    record.setdefault("minutes", {}).update({",".join(parts): (time.perf_counter() - t0) / 60})
    RUNS.mkdir(parents=True, exist_ok=True)
    saved.write_text(json.dumps(record, indent=1, default=str))
    from throughput_report import write_report

    write_report(record, OUT)
    print(f"wrote {OUT / 'report.md'}")


if __name__ == "__main__":
    main()
