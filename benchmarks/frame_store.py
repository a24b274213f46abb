"""Peak memory of loading and batching a long RGB-D sequence with the frame store.

A sequence of N frames at 1200 x 680 (Replica's size) is generated cheaply in the NICE-SLAM
Replica layout (smooth colour and depth ramps, a hole without depth in every frame: this is
about memory, not realism), then each case runs in its own process: ``load_replica`` with the
frame store, an ``RGBDBatcher``, and batches drawn as an online mapper would (30 % from the
newest frames, the rest from keyframes), then uniformly. The process's peak resident set
(``ru_maxrss``) is the number reported; float32 views are not run (their size is computed).

    python benchmarks/frame_store.py --work /tmp/frame-store --frames 2000 \\
        --out benchmarks/results/frame_store.md
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np

WIDTH, HEIGHT, SCALE = 1200, 680, 6553.5
CASES = {
    "disk-all": ("disk", 1),
    "disk-agent-of-3": ("disk", 3),
    "memory-all": ("memory", 1),
}
"""Case name: (frame store, agents); the views are the first agent's ``contiguous`` share of
the training views (every agent reads the whole sequence, as ``load_dataset`` does today)."""


def generate(root: Path, frames: int) -> Path:
    """Write ``frames`` frames (colour ramps shifted per frame, depth 1–2.5 m with a hole)."""
    done = root / "done.json"
    if done.is_file() and json.loads(done.read_text()) == {"frames": frames}:
        return root
    (root / "results").mkdir(parents=True, exist_ok=True)
    u, v = np.meshgrid(np.arange(WIDTH), np.arange(HEIGHT), indexing="xy")
    lines = []
    for i in range(frames):
        bgr = np.stack([(u + 3 * i) % 256, (v + 5 * i) % 256, (u + v + i) % 256], -1)
        depth = 1.0 + 1.5 * u / WIDTH + 0.2 * np.sin(v / 40.0 + i / 10.0)
        units = np.round(depth * SCALE).astype(np.uint16)
        units[(v // 68 == i % 10) & (u < 300)] = 0  # a hole without depth
        cv2.imwrite(str(root / "results" / f"frame{i:06d}.jpg"), bgr.astype(np.uint8))
        cv2.imwrite(str(root / "results" / f"depth{i:06d}.png"), units,
                    [cv2.IMWRITE_PNG_COMPRESSION, 1])
        pose = np.eye(4)
        pose[:3, 3] = [0.01 * i, 0.0, 0.0]
        lines.append(" ".join(f"{x:.9g}" for x in pose.reshape(-1)))
    (root / "traj.txt").write_text("\n".join(lines) + "\n")
    camera = {"w": WIDTH, "h": HEIGHT, "fx": 600.0, "fy": 600.0, "cx": 599.5, "cy": 339.5}
    (root / "cam_params.json").write_text(json.dumps({"camera": camera | {"scale": SCALE}}))
    done.write_text(json.dumps({"frames": frames}))
    return root


def run_case(root: Path, store: str, agents: int, work: Path, batches: int, rays: int) -> dict:
    """One case, in this process: load, build the batcher, draw batches; peak RSS in GB."""
    import torch

    from ddnerf.data.partition import contiguous
    from ddnerf.data.readers.replica import load_replica
    from ddnerf.data.stream import RGBDBatcher

    torch.set_num_threads(1)
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    frame_store = work / "store" if store == "disk" else "memory"
    train, test = load_replica(root, hold_every=8, frame_store=frame_store)
    views = train.subset(contiguous(train.poses, agents)[0]) if agents > 1 else train
    t1 = time.perf_counter()
    batcher = RGBDBatcher(views, rays, torch.Generator().manual_seed(0))
    t2 = time.perf_counter()
    n = len(views)
    for k in range(batches):
        end = n - k % max(1, n // 2)  # a window moving back along the sequence
        newest = np.arange(max(0, end - 10), end)
        batch = batcher.next(newest, np.arange(0, n, 10), 0.3) if k % 2 else batcher.uniform()
        assert (batch.depth > 0).all()
    t3 = time.perf_counter()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    encoded = views.images.nbytes_encoded + views.depths.nbytes_encoded
    return {
        "frames": n,
        "encoded_gb": encoded / 1e9,
        "float32_gb": n * WIDTH * HEIGHT * 16 / 1e9,
        "rss_after_imports_gb": base / 1e6,
        "peak_rss_gb": peak / 1e6,
        "load_s": t1 - t0,
        "batcher_s": t2 - t1,
        "ms_per_batch": 1e3 * (t3 - t2) / batches,
    }


def report(results: dict, args: argparse.Namespace, command: str) -> str:
    from common import machine

    m = machine()
    head = "| case | frames | encoded GB | float32 would be GB | peak RSS GB | load s | batcher s |"
    lines = [
        "# Frame store: peak memory of a long RGB-D sequence",
        "",
        f"Command: `{command}`",
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores, shared with other jobs; Python {m['python']}, "
        f"torch {m['torch']}, numpy {np.__version__}; commit {m['commit']}; {m['date']}.",
        "",
        f"Sequence: {args.frames} generated frames of {WIDTH} x {HEIGHT} (JPEG colour, 16-bit PNG "
        "depth, a hole without depth in each), `load_replica(hold_every=8, frame_store=...)`, "
        f"the training views of the case, an `RGBDBatcher` and {args.batches} batches of "
        f"{args.rays} rays (online-style and uniform, alternating). Peak RSS is the process's "
        "`ru_maxrss` (torch imported), each case in its own process. Target: <= 4 GB per agent.",
        "",
        head + " ms / batch | <= 4 GB |",
        "|" + "---|" * 9,
    ]
    for name, r in results.items():
        ok = "yes" if r["peak_rss_gb"] <= 4.0 else "**no**"
        lines.append(
            f"| {name} | {r['frames']} | {r['encoded_gb']:.2f} | {r['float32_gb']:.1f} | "
            f"{r['peak_rss_gb']:.2f} | {r['load_s']:.0f} | {r['batcher_s']:.1f} | "
            f"{r['ms_per_batch']:.1f} | {ok} |"
        )
    lines += [
        "",
        "float32 views (today's default, `frame_store=None`) hold 16 bytes a pixel; they were not "
        'run at this size. "disk" keeps the frames in an unlinked file read back with '
        "`os.pread` (not mapped), so they stay in the kernel's page cache, which the resident "
        'set does not count. "memory" keeps the encoded frames in the process: 5 bytes a pixel '
        "of the whole sequence, since every agent reads all of it before taking its share; disk "
        "needs the same per agent process.",
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, required=True, help="folder for the sequence")
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--batches", type=int, default=200)
    parser.add_argument("--rays", type=int, default=8192)
    parser.add_argument(
        "--cases",
        default="disk-all,disk-agent-of-3",
        help="comma-separated, of "
        + ", ".join(CASES)
        + " (memory-all holds 5 bytes a pixel in memory)",
    )
    parser.add_argument("--out", type=Path, default=None, help="Markdown report to write")
    parser.add_argument("--case", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    root = args.work / f"sequence_{args.frames}"
    if args.case is not None:
        store, agents = CASES[args.case]
        result = run_case(root, store, agents, args.work, args.batches, args.rays)
        print(json.dumps(result))
        return
    generate(root, args.frames)
    results = {}
    for name in args.cases.split(","):
        cmd = [sys.executable, __file__, "--work", str(args.work), "--case", name]
        cmd += ["--frames", str(args.frames), "--batches", str(args.batches)]
        cmd += ["--rays", str(args.rays)]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode:
            sys.exit(f"case {name} failed:\n{done.stderr[-3000:]}")
        results[name] = json.loads(done.stdout.strip().splitlines()[-1])
        print(name, results[name], flush=True)
    command = "python benchmarks/frame_store.py " + " ".join(sys.argv[1:])
    text = report(results, args, command)
    if args.out is not None:
        from ddnerf.io import write_text

        write_text(args.out, text)
    print(text)


if __name__ == "__main__":
    main()
