"""What ``train.record=rerun`` costs: seconds per recorded frame, bytes per frame, merge time.

    python benchmarks/record_cost.py --out benchmarks/results/record.md

Records A agents x F RGB-D frames (a smooth colour image and a depth ramp, as a camera sees a
room, not noise, which JPEG cannot compress) at each image size and JPEG quality, one recorder
per agent as a run has, plus one scalar row per frame; then merges the parts into record.rrd.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, machine_block  # noqa: E402

from ddnerf.io import write_text  # noqa: E402
from ddnerf.record import RecordSettings, build_recorder  # noqa: E402

SIZES = ((80, 60), (320, 240), (640, 480))
QUALITIES = (90, 0)


def frame_data(width: int, height: int, i: int) -> tuple[np.ndarray, np.ndarray]:
    """A smooth colour image and a depth ramp (metres) that change with i."""
    u, v = np.meshgrid(np.linspace(0, 1, width), np.linspace(0, 1, height))
    image = np.stack([u, v, 0.5 + 0.5 * np.sin(6 * u + 4 * v + 0.1 * i)], -1).astype(np.float32)
    depth = (1.0 + 2.0 * v + 0.3 * np.cos(3 * u + 0.1 * i)).astype(np.float32)
    return image, depth


def one_case(width: int, height: int, quality: int, agents: int, frames: int) -> dict:
    """Seconds per frame() call, part bytes per frame and merge seconds of one setting."""
    data = [frame_data(width, height, i) for i in range(frames)]
    pose = np.eye(4)
    intrinsics = (0.8 * width, 0.8 * width, width / 2, height / 2)
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp)
        recorders = []
        for rank in range(agents):
            rec = build_recorder(RecordSettings("rerun", record_jpeg_quality=quality))
            rec.open(run_dir, rank, agents)
            recorders.append(rec)
        t0 = time.perf_counter()
        for i, (image, depth) in enumerate(data):
            for rank, rec in enumerate(recorders):
                pose[:3, 3] = (rank, 0.01 * i, 1.0)
                rec.frame(i, rank, f"f{i}", pose, intrinsics, image, depth)
                rec.scalars(i, rank, {"loss": 1.0 / (i + 1), "consensus_distance": 0.1})
        for rec in recorders:
            rec.close()
        per_frame = (time.perf_counter() - t0) / (frames * agents)
        part_bytes = sum(p.stat().st_size for p in (run_dir / "record").glob("*.rrd"))
        t0 = time.perf_counter()
        merged = recorders[0].merge()
        merge_s = time.perf_counter() - t0
        return {
            "size": f"{width}x{height}",
            "jpeg": quality or "raw",
            "ms_per_frame": 1e3 * per_frame,
            "kb_per_frame": part_bytes / (frames * agents) / 1e3,
            "merged_mb": merged.stat().st_size / 1e6,
            "merge_s": merge_s,
        }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--agents", type=int, default=3)
    parser.add_argument("--frames", type=int, default=75, help="frames per agent")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/record.md"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = [one_case(w, h, q, args.agents, args.frames) for w, h in SIZES for q in QUALITIES]
    head = "| image | JPEG quality | ms per frame | kB per frame | record.rrd MB | merge s |"
    lines = [head, "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['size']} | {r['jpeg']} | {r['ms_per_frame']:.2f} | {r['kb_per_frame']:.1f} "
            f"| {r['merged_mb']:.1f} | {r['merge_s']:.2f} |"
        )
    text = "\n".join(
        [
            "# What recording a run costs (`train.record=rerun`)",
            "",
            f"{args.agents} agents x {args.frames} RGB-D frames each (smooth colour, depth ramp), "
            "one recorder per agent in one process, with a scalar row per frame; "
            "`frame()` time includes the JPEG encoding (quality 90) or the raw copy, and the "
            "depth as float16. The run folder's merge is rank 0's, after the last round.",
            "",
            *lines,
            "",
            "Command: `python benchmarks/record_cost.py "
            f"--agents {args.agents} --frames {args.frames} --out {args.out}`",
            "",
            "Machine (shared with other jobs: timings are upper bounds):",
            machine_block(machine()),
            f"- rerun-sdk: {__import__('rerun').__version__}",
            "",
        ]
    )
    write_text(args.out, text)
    print(text)


if __name__ == "__main__":
    main()
