"""Screenshot of the Rerun viewer on a recording, without a display (makes watching-rerun.png).

    python docs/img/screenshot.py RUN_DIR/record.rrd docs/img/watching-rerun.png --round 14

Starts a headless viewer (``rerun --headless``; without a GPU it needs a software Vulkan
driver, e.g. Debian's mesa-vulkan-drivers), opens the recording, moves the time cursor to the
round and saves what the viewer paints. A software rasterizer on a busy CPU can take longer
than the viewer's 15 s answer time, so the screenshot is asked for again a few times.
"""

from __future__ import annotations

import argparse
import time

import rerun as rr


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("recording")
    parser.add_argument("out")
    parser.add_argument("--round", type=int, default=None, help="time cursor (default: the end)")
    parser.add_argument("--size", default="1600x1000", help="window size in points")
    parser.add_argument("--port", type=int, default=19879, help="the viewer's gRPC port")
    args = parser.parse_args()
    viewer = rr.Viewer.spawn(
        headless=True, port=args.port, hide_welcome_screen=True,
        extra_args=["--window-size", args.size],
    )  # fmt: skip
    try:
        viewer.open(args.recording)
        if args.round is not None:
            viewer.set_time("round", sequence=args.round, play_state="paused")
        for _ in range(6):
            time.sleep(15)  # let it load and compile its shaders
            try:
                viewer.save_screenshot(args.out)
                return
            except TimeoutError:
                continue
        raise SystemExit("the viewer painted nothing in time")
    finally:
        viewer.quit()


if __name__ == "__main__":
    main()
