"""The ``ddnerf`` command.

``ddnerf report SWEEP_DIR [SWEEP_DIR ...] --out OUT_DIR`` finds every run folder (one holding
``results.json``) under the folders, and writes ``OUT_DIR/report.md`` with the tables of
``ddnerf.eval.sweep_tables`` and, next to it, one PNG per scene and setting (PSNR against round
and against MB received, consensus distance against round) and one per C-ADMM setting run under
several communication conditions.

``ddnerf gradients RUN_DIR [RUN_DIR ...] --out PNG`` draws the per-layer gradient norms of the
runs side by side (paper Fig. 6), e.g. a centralized run beside a multi-agent one.

``ddnerf bag-info BAG [BAG ...]`` lists each rosbag's topics, message types, counts, rates and
time span, and prints the ``dataset=rosbag`` overrides that would read the bags
(``ddnerf.data.ros.info``).

``ddnerf room-bags OUT_DIR`` generates the room (``dataset=room``'s scene) into ``OUT_DIR/room``
and writes one rosbag per trajectory into ``OUT_DIR/bags`` (ROS 1, ROS 2 sqlite3, ROS 2 MCAP;
``ddnerf.data.scenes.room_bags``): bags to try ``dataset=rosbag`` on without a robot.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from ddnerf.data.views import DatasetError
from ddnerf.eval.gradients import plot_gradients
from ddnerf.eval.sweep import Run, SweepError, collect_runs, comparison_groups, read_rows
from ddnerf.eval.sweep_plots import plot_lines
from ddnerf.eval.sweep_tables import (
    comparison_sentences,
    comparison_table,
    condition_groups,
    conditions_table,
    traffic_tables,
    tuning_table,
)
from ddnerf.io import write_text

TUNING_NOTE = (
    "Every learning rate tried with full communication (every=1, no drops), for every "
    "algorithm alike; the best per setting and algorithm, in bold, is the one compared below."
)
CONDITIONS_NOTE = (
    "Each condition against full communication at the same learning rate (the rows with "
    "every 1 and drop 0)."
)
COMPARISON_NOTE = (
    "Full communication only (every=1, no drops). Only the best run (highest final mean PSNR) "
    "per setting and algorithm takes part in this table and in the plots."
)


def scene_lines(scene: str, runs: Sequence[Run], out_dir: Path) -> list[str]:
    """One scene's section of report.md: the tables, the sentences and the plots."""
    lines = [f"## {scene}", ""]
    if tuning := tuning_table(runs):
        lines += ["### Learning-rate tuning", "", TUNING_NOTE, "", *tuning, ""]
    if groups := comparison_groups(runs):
        lines += ["### Comparison", "", COMPARISON_NOTE, "", *comparison_table(groups), ""]
        lines += [f"- {s}" for s in comparison_sentences(groups)] + [""]
    if conditions := condition_groups(runs):
        lines += ["### Communication conditions (C-ADMM)", "", CONDITIONS_NOTE, ""]
        lines += [*conditions_table(conditions), ""]
    if traffic := traffic_tables(runs):
        lines += ["### Communication against sending the data (cf. Table II)", "", *traffic]
    return lines + ["### Plots", "", *plot_lines(scene, runs, out_dir)]


def report_text(runs: Sequence[Run], out_dir: Path, title: str) -> str:
    """The whole report.md; draws the PNGs into out_dir on the way."""
    scenes = sorted({r.scene for r in runs})
    lines = [f"# {title}", "", f"{len(runs)} runs, {len(scenes)} scene(s).", ""]
    for scene in scenes:
        lines += scene_lines(scene, [r for r in runs if r.scene == scene], out_dir)
    lines += ["## Runs", "", *[f"- `{r.path}`: {r.scene}, {r.setting}, {r.label}" for r in runs]]
    return "\n".join(lines) + "\n"


def _report(args: argparse.Namespace) -> int:
    runs = collect_runs(args.sweep_dirs)  # every input is checked before anything is written
    if args.out.exists() and not args.out.is_dir():
        raise SweepError(f"{args.out}: exists and is not a folder")
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise SweepError(f"{args.out}: cannot create the folder ({e})") from None
    text = report_text(runs, args.out, args.title)
    path = args.out / "report.md"
    write_text(path, text)  # a crash never leaves half a report
    plots = sum(line.startswith("![") for line in text.splitlines())
    print(f"{len(runs)} runs -> {path} ({plots} plot{'' if plots == 1 else 's'})")
    return 0


def _panel_title(run_dir: Path) -> str:
    """ "cadmm, 2 agents (folder)" from results.json when there is one, else the folder name."""
    try:
        res = json.loads((run_dir / "results.json").read_text())
        agents = res["agents"]
        return f"{res['algorithm']}, {agents} agent{'' if agents == 1 else 's'} ({run_dir.name})"
    except (OSError, ValueError, KeyError, TypeError):
        return run_dir.name


def _gradients(args: argparse.Namespace) -> int:
    panels = {}
    for run_dir in args.run_dirs:
        metrics = run_dir / "metrics.jsonl"
        if not metrics.is_file():
            raise SweepError(f"{run_dir}: no metrics.jsonl (not a run folder)")
        rows = [r for r in read_rows(metrics) if r["agent"] == args.agent]
        if not rows:
            raise SweepError(f"{metrics}: no rows of agent {args.agent}")
        if not any("grad_data" in r for r in rows):
            raise SweepError(f"{metrics}: no gradient norms (grad_data) in its rows")
        panels[_panel_title(run_dir)] = rows
    if args.out.suffix.lower() != ".png":
        raise SweepError(f"{args.out}: the output must be a .png file")
    try:
        plot_gradients(panels, args.out, agent=args.agent)  # written atomically
    except OSError as e:
        raise SweepError(f"{args.out}: cannot write ({e})") from None
    print(f"{len(panels)} run(s) -> {args.out}")
    return 0


def _bag_info(args: argparse.Namespace) -> int:
    from ddnerf.data.ros import info as bag_info

    summaries = [bag_info.describe_bag(path) for path in args.bags]
    for summary in summaries:
        print("\n".join(bag_info.summary_lines(summary)))
    for note in bag_info.missing_note(summaries):
        print(note)
    print("suggested overrides:")
    print(f"  {bag_info.overrides_line(summaries)}")
    return 0


def _room_bags(args: argparse.Namespace) -> int:
    from ddnerf.data.scenes.room import RoomConfig, generate_room
    from ddnerf.data.scenes.room_bags import write_room_bags

    try:
        cfg = RoomConfig(scene_seed=args.seed, resolution=args.width, frames=args.frames)
        room = generate_room(args.out / "room", cfg)
    except ValueError as e:
        raise DatasetError(str(e)) from None
    bags = write_room_bags(room, args.out / "bags")
    print(f"{len(bags)} bags -> {args.out / 'bags'}; the ground truth mesh: {room / 'mesh.ply'}")
    print("read them with:")
    print(
        f"  dataset=rosbag dataset.bags=[{','.join(map(str, bags))}] agents={len(bags)} "
        "model=sdf dataset.color_topic=/camera/color/image_raw dataset.depth_topic=/camera/depth "
        "dataset.info_topic=/camera/camera_info dataset.pose_topic=/pose "
        f"dataset.gt_mesh={room / 'mesh.ply'}"
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    """``ddnerf`` with its subcommands ``report``, ``gradients``, ``bag-info``, ``room-bags``."""
    parser = argparse.ArgumentParser(prog="ddnerf", description="Distributed NeRF tools.")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    report = commands.add_parser(
        "report",
        help="turn a sweep's run folders into Markdown tables and PNG plots",
        description="Finds every run folder (holding results.json) under the folders, "
        "recursively, and writes OUT_DIR/report.md and PNG plots next to it.",
    )
    report.add_argument("sweep_dirs", nargs="+", type=Path, metavar="SWEEP_DIR")
    report.add_argument("--out", required=True, type=Path, metavar="OUT_DIR")
    report.add_argument("--title", default="Sweep report", help="the report's heading")
    report.set_defaults(func=_report)
    grads = commands.add_parser(
        "gradients",
        help="plot per-layer gradient norms of runs side by side (paper Fig. 6)",
        description="Reads each run folder's metrics.jsonl and draws, one column per run, "
        "the norms of the data-loss gradient and of the objective's gradient per density "
        "layer against round.",
    )
    grads.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN_DIR")
    grads.add_argument("--out", required=True, type=Path, metavar="PNG")
    grads.add_argument("--agent", type=int, default=0, help="whose norms (default 0)")
    grads.set_defaults(func=_gradients)
    info = commands.add_parser(
        "bag-info",
        help="list a rosbag's topics and suggest the dataset=rosbag overrides",
        description="Reads each bag (ROS 1 .bag, ROS 2 folder, .mcap or .db3) and lists its "
        "topics, message types, counts, mean rates and time span; then prints the overrides "
        "that would read the bags (one bag per agent).",
    )
    info.add_argument("bags", nargs="+", type=Path, metavar="BAG")
    info.set_defaults(func=_bag_info)
    room = commands.add_parser(
        "room-bags",
        help="write the generated room as one rosbag per robot (to try dataset=rosbag)",
        description="Generates the three-zone room into OUT_DIR/room and writes its "
        "trajectories as OUT_DIR/bags/robot0.bag (ROS 1), robot1/ (ROS 2 sqlite3) and "
        "robot2/ (ROS 2 MCAP).",
    )
    room.add_argument("out", type=Path, metavar="OUT_DIR")
    room.add_argument("--seed", type=int, default=0, help="room seed (default 0)")
    room.add_argument("--width", type=int, default=80, help="image width (default 80)")
    room.add_argument("--frames", type=int, default=40, help="frames per robot (default 40)")
    room.set_defaults(func=_room_bags)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the command line; bad input is one ``ddnerf: error:`` line and exit code 2."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (SweepError, DatasetError) as e:
        print(f"ddnerf: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
