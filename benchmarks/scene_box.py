"""The scene box from the cameras: the fast field on lego as given and in other units.

    python benchmarks/scene_box.py --data PATH                 # seeds 0,1,2
    python benchmarks/scene_box.py --data PATH --report-only   # rewrite from finished runs

A real capture comes in its own units and its object is rarely at the origin. This benchmark
writes lego 100×100 (downscale 2 of the 200×200 copy) again with every camera centre moved to
``scale · c + shift`` and near/far scaled with it (the images are the same files, linked), then
trains centralised ``+experiment=fast`` on each copy with the box from the cameras (the
default, ``model.bound=null``) and with the hand-set ``model.bound=1.5`` that fits lego as
given. Writes benchmarks/results/scene_box.md; runs and the moved copies go under
benchmarks/runs/scene_box/.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path
from statistics import mean

import numpy as np
from common import REPO, default_data_root, machine, machine_block, report_tail, run_all

from ddnerf.data import BlenderConfig, load_dataset
from ddnerf.data.scene_box import reaches_beyond, scene_box
from ddnerf.io import write_text

OUT = REPO / "benchmarks" / "results" / "scene_box.md"
RUNS = REPO / "benchmarks" / "runs" / "scene_box"
UNITS = {
    "as given": (1.0, (0.0, 0.0, 0.0), 1.0),
    "x0.25, moved by (1, -2, 0.5)": (0.25, (1.0, -2.0, 0.5), 1.0),
    "x8, moved by (-20, 5, 3)": (8.0, (-20.0, 5.0, 3.0), 1.0),
    "as given, near 0.1, far 100": (1.0, (0.0, 0.0, 0.0), 0.0),
}
"""Each copy of lego by name: (scale, shift) of the camera centres, and whether near/far are
lego's (2, 6) scaled (1.0) or 0.1 and 100, a far plane that makes the field contract space
beyond its box (0.0): what contraction costs on a scene without background."""
BOXES = {"from the cameras": [], "model.bound=1.5": ["model.bound=1.5"]}
NEAR, FAR = 2.0, 6.0  # lego's


def moved_copy(lego: Path, scale: float, shift: tuple[float, ...], out: Path) -> Path:
    """``out`` holding lego's transforms_*.json with camera centres ``scale · c + shift`` and its
    image folders linked; the same images in other units."""
    out.mkdir(parents=True, exist_ok=True)
    for split in ("train", "val", "test"):
        meta = json.loads((lego / f"transforms_{split}.json").read_text())
        for frame in meta["frames"]:
            m = np.asarray(frame["transform_matrix"], dtype=np.float64)
            m[:3, 3] = scale * m[:3, 3] + np.asarray(shift)
            frame["transform_matrix"] = m.tolist()
        write_text(out / f"transforms_{split}.json", json.dumps(meta, indent=1))
        link = out / split
        if not link.exists():
            link.symlink_to((lego / split).resolve(), target_is_directory=True)
    return out


def jobs(data: Path, seeds: list[int]):
    """``(name, units, box, seed, overrides, root, scale)`` of every run."""
    lego = data / "nerf_synthetic" / "lego"
    out = []
    for seed in seeds:  # seed by seed, so that a partial report compares every config
        for i, (u, (scale, shift, lego_range)) in enumerate(UNITS.items()):
            root = lego if scale == 1.0 and not any(shift) else RUNS / f"lego-units{i}"
            near, far = (NEAR * scale, FAR * scale) if lego_range else (0.1, 100.0)
            for box, extra in BOXES.items():
                if extra and (not lego_range or (i > 0 and seed != seeds[0])):
                    continue  # a hand-set box off the moved object: the first seed shows it
                overrides = [
                    "+experiment=fast", "algorithm=centralized", "agents=1", "dataset=blender",
                    f"dataset.root={root}", "dataset.downscale=2",
                    f"dataset.near={near:g}", f"dataset.far={far:g}",
                    *extra, f"seed={seed}",
                ]
                name = f"lego-units{i}-{'fixed' if extra else 'auto'}-s{seed}"
                out.append((name, u, box, seed, overrides, root, (scale, shift, near, far)))
    return out


def derived_box(root: Path, near: float, far: float) -> str:
    """The box the cameras of ``root`` give, as centre and half-side, and whether the field
    contracts space beyond it."""
    cfg = BlenderConfig(name="blender", root=str(root), downscale=8, near=near, far=far)
    train, _ = load_dataset(cfg, RUNS / "cache")
    box, rule = scene_box(train)
    centre = ", ".join(f"{c:.2f}" for c in 0.5 * (box[0] + box[1]))
    beyond = "contracted" if reaches_beyond(train, box) else "not contracted"
    half = 0.5 * (box[1, 0] - box[0, 0])
    return f"centre ({centre}), half-side {half:.3f} ({rule} rule); space beyond it {beyond}"


def report(rows, info, boxes: dict[str, str], commands: list[str], missing, invocation) -> str:
    by_key: dict[tuple[str, str], list[dict]] = {}
    for u, box, _seed, res in rows:
        by_key.setdefault((u, box), []).append(res)
    lines = [
        "# The scene box from the cameras: lego as given and in other units",
        "",
        "Generated by `benchmarks/scene_box.py`; do not edit the numbers by hand.",
        "",
        "## Machine",
        "",
        machine_block(info),
        "",
        "## Protocol",
        "",
        "Centralised `+experiment=fast` on lego 100×100 (downscale 2 of the 200×200 copy), 300 "
        "rounds × 5 steps of 1024 rays, the same images in three sets of units (camera centres "
        "moved to `scale · c + shift`, near/far (2, 6) scaled with them), and as given with "
        "near 0.1 and far 100, which makes the field contract space beyond its box (what "
        "contraction costs where there is no background). The field's box comes "
        "from the cameras (`model.bound=null`, the default: `ddnerf/data/scene_box.py`) or is "
        "set by hand to lego's usual `model.bound=1.5`. PSNR and SSIM on the 8 held-out views; "
        "mean and worst over the seeds.",
        "",
        "## Results",
        "",
        "| units | box | seeds | PSNR dB, mean | worst | SSIM, mean | training s, mean |",
        "|---|---|---|---|---|---|---|",
    ]
    for (u, box), runs in by_key.items():
        psnr = [r["mean"]["psnr"] for r in runs]
        lines.append(
            f"| {u} | {box} | {len(runs)} | {mean(psnr):.2f} | {min(psnr):.2f} | "
            f"{mean(r['mean']['ssim'] for r in runs):.3f} | "
            f"{mean(r['wall_s'] for r in runs):.0f} |"
        )
    lines += ["", "## The box each copy's cameras give", ""]
    lines += [f"- {u}: {b}" for u, b in boxes.items()]
    lines += report_tail(missing, invocation, commands)
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=default_data_root())
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--reuse", action="store_true", help="keep finished runs, same config")
    parser.add_argument(
        "--report-only", action="store_true", help="start no run: report the finished ones"
    )
    args = parser.parse_args()
    lego = args.data / "nerf_synthetic" / "lego"
    if not (lego / "transforms_train.json").is_file():
        sys.exit(f"lego not found under {args.data}; pass --data PATH")
    todo = jobs(args.data, [int(s) for s in args.seeds.split(",")])
    invocation = shlex.join(["python", "benchmarks/scene_box.py", *sys.argv[1:]])
    boxes = {}
    for _name, u, _box, _seed, _overrides, root, (scale, shift, near, far) in todo:
        if root != lego:
            moved_copy(lego, scale, shift, root)
        boxes.setdefault(u, derived_box(root, near, far))

    def write(done, commands, missing) -> None:
        rows = [(todo[i][1], todo[i][2], todo[i][3], res) for i, res in done]
        text = report(rows, machine(), boxes, commands, missing, invocation)
        write_text(OUT, text.replace(str(args.data), "PATH").replace(str(REPO) + "/", ""))

    job_list = [(name, overrides) for name, _u, _box, _seed, overrides, _root, _ in todo]
    run_all(job_list, RUNS, write, reuse=args.reuse, report_only=args.report_only)
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
