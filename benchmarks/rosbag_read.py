"""What reading a rosbag costs, against the Replica reader on the same frames.

    python benchmarks/rosbag_read.py [--width 160] [--frames 60] [--repeats 3]
        [--out benchmarks/results/rosbag.md]

Generates the room (3 trajectories of ``--frames`` frames, ``--width`` pixels wide) into a
temporary folder and writes all of its frames into one bag per form: ROS 1, ROS 2 sqlite3 and
ROS 2 MCAP with raw rgb8 colour, and ROS 1 with the room's own JPEG files as CompressedImage;
each with 32FC1 depth, a CameraInfo and a PoseStamped per frame. Then times, in this process
with 2 torch threads, ``load_replica`` on the room and ``read_bags`` on each bag (median of
``--repeats``) and traces the peak memory of one more read; checks that every bag gives the
Replica reader's frames (pixels, depths, poses) and writes the table with the bags' sizes.
"""

from __future__ import annotations

import argparse
import shlex
import statistics
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
import torch
from common import REPO, machine, machine_block

from ddnerf.data.readers.replica import load_replica
from ddnerf.data.ros.bag import RosbagConfig, read_bags
from ddnerf.data.scenes.room import RoomConfig, generate_room
from ddnerf.data.scenes.room_bags import COLOR, DEPTH, INFO, POSE, BagSpec, write_room_bag

FORMS = {
    "ROS 1, rgb8": BagSpec("ros1", "rgb8"),
    "ROS 2 sqlite3, rgb8": BagSpec("sqlite3", "rgb8"),
    "ROS 2 MCAP, rgb8": BagSpec("mcap", "rgb8"),
    "ROS 1, JPEG (CompressedImage)": BagSpec("ros1", "jpeg"),
}


def timed(fn, repeats: int) -> tuple[float, object]:
    """(median seconds, last result) of ``repeats`` calls."""
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def peak_mb(fn) -> float:
    """Peak traced memory of one call, MB (numpy arrays included; an extra, untimed call)."""
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 1e6


def size_mb(path: Path) -> float:
    files = [path] if path.is_file() else [f for f in path.rglob("*") if f.is_file()]
    return sum(f.stat().st_size for f in files) / 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--width", type=int, default=160)
    parser.add_argument("--frames", type=int, default=60, help="frames per trajectory")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks/results/rosbag.md")
    args = parser.parse_args()
    torch.set_num_threads(2)
    with tempfile.TemporaryDirectory() as tmp:
        spec = RoomConfig(resolution=args.width, frames=args.frames)
        room = generate_room(Path(tmp) / "room", spec)
        n = 3 * args.frames
        t_replica, (train, test) = timed(lambda: load_replica(room, hold_every=8), args.repeats)
        peak = peak_mb(lambda: load_replica(room, hold_every=8))
        rows = [f"| Replica layout (JPEG + 16-bit PNG files) | {size_mb(room / 'results'):.1f} | "
                f"{t_replica:.2f} | {n / t_replica:.0f} | {peak:.0f} | (reference) |"]
        for name, spec in FORMS.items():
            suffix = ".bag" if spec.storage == "ros1" else ""
            bag = write_room_bag(Path(tmp) / f"{len(rows)}{suffix}", room, range(n), spec)
            s = RosbagConfig(
                bags=[str(bag)], color_topic=COLOR, info_topic=INFO, depth_topic=DEPTH,
                pose_topic=POSE, hold_every=8,
            )
            seconds, scene = timed(lambda s=s: read_bags(s), args.repeats)
            peak = peak_mb(lambda s=s: read_bags(s))
            same = all(
                np.array_equal(a.images, b.images) and np.array_equal(a.depths, b.depths)
                for a, b in ((scene.train, train), (scene.test, test))
            )
            dpose = max(float(np.abs(scene.train.poses - train.poses).max()),
                        float(np.abs(scene.test.poses - test.poses).max()))
            check = f"pixels, depths {'equal' if same else 'DIFFER'}; poses within {dpose:.1e}"
            rows.append(f"| {name} | {size_mb(bag):.1f} | {seconds:.2f} | {n / seconds:.0f} | "
                        f"{peak:.0f} | {check} |")
            print(rows[-1], flush=True)
    height = int(0.75 * args.width + 0.5)
    text = "\n".join([
        "# Reading rosbags",
        "",
        f"The generated room, {n} frames of {args.width}x{height} (3 trajectories of "
        f"{args.frames}), RGB-D with a pose per frame, read whole by `load_replica` and by "
        "`read_bags` from one bag of each form (median of "
        f"{args.repeats} reads, 2 torch threads; the machine was shared with other jobs, so the "
        "times are indicative). Peak MB: the largest memory traced by `tracemalloc` during one "
        "more, untimed read (the returned views included). The check compares each bag's frames "
        "with the Replica reader's.",
        "",
        "| source | MB on disk | seconds | frames/s | peak MB | check |",
        "| --- | ---: | ---: | ---: | ---: | --- |",
        *rows,
        "",
        "Command:",
        "",
        f"    python {shlex.join(['benchmarks/rosbag_read.py', *sys.argv[1:]])}",
        "",
        "Machine:",
        "",
        machine_block(machine()),
        "",
    ])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = args.out.with_name(f".{args.out.name}.tmp")
    tmp_out.write_text(text)
    tmp_out.replace(args.out)
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
