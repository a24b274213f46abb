"""The development set and the validation set: which scenes defaults are chosen and confirmed on.

    python benchmarks/scenes.py                       # the manifest, as a table
    python benchmarks/scenes.py --check --scenes PATH # which validation scenes PATH holds
    python benchmarks/scenes.py --prepare --scenes PATH   # write the derived splits (below)

A default is chosen on the **development set** (the scenes every earlier choice was made on:
lego, fern and the built-in procedural scene) and confirmed, before it is committed, on the
**validation set**, which no choice has seen: real scenes from public repositories and
procedural scenes made to differ (``dataset.look``, few views). ``benchmarks/validation.py``
runs every preset on both.

No scene is stored in this repository. Each real one is named by the public repository, commit
and path it comes from; fetch it with ``git clone https://github.com/<repo>`` then ``git -C
<name> checkout <commit>`` and copy ``<path>`` to ``PATH/<folder>`` (``--check`` says what is
missing). Three Blender scenes exist in public repositories only as their test split (100
views): ``--prepare`` writes, beside each, a folder ``derived/<scene>`` whose
``transforms_train.json`` takes two views of every three and whose ``transforms_test.json``
(and ``transforms_val.json``) the third, naming the same image files.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

from common import default_data_root

from ddnerf.io import write_text

SETS = ("development", "validation")


@dataclass(frozen=True)
class Scene:
    """One scene of a set.

    Attributes:
        name: the scene's name in the reports.
        set: ``development`` or ``validation``.
        overrides: the dataset overrides of its runs; ``{root}`` stands for its folder.
        folder: where it lies under its set's root (``--data`` for the development set,
            ``--scenes`` for the validation set); None for a generated scene.
        source: where it comes from: ``repo@commit:path``, or how it is generated.
        licence: the licence stated by the source (or the dataset's authors).
        agents: the team's size on it.
        prepare: for a test-split-only scene, the folder (under the root) of the split it is
            derived from by ``--prepare``.
    """

    name: str
    set: str
    overrides: tuple[str, ...]
    folder: str | None
    source: str
    licence: str
    agents: int = 3
    prepare: str | None = None

    def dataset_overrides(self, root: Path) -> list[str]:
        """The overrides with ``{root}`` replaced by the scene's folder under ``root``."""
        where = str(root / self.folder) if self.folder else ""
        return [o.format(root=where) for o in self.overrides]


def _blender(name: str, folder: str, source: str, licence: str, **kw) -> Scene:
    return Scene(
        name, kw.pop("set", "validation"),
        ("dataset=blender", "dataset.root={root}", f"dataset.downscale={kw.pop('downscale', 8)}"),
        folder, source, licence, **kw,
    )


def _llff(name: str, folder: str, source: str, downscale: int, *extra: str, **kw) -> Scene:
    return Scene(
        name, kw.pop("set", "validation"),
        ("dataset=llff", "dataset.root={root}", f"dataset.downscale={downscale}", *extra),
        folder, source, kw.pop("licence", "none stated (LLFF data of Mildenhall et al.)"), **kw,
    )


def _procedural(name: str, set_: str, source: str, *extra: str) -> Scene:
    return Scene(name, set_, ("dataset=procedural", *extra), None, source, "generated")


KAIST = "KAIST-Visual-AI-Group/CS479-Assignment-3DGS@e849a521139ea3d9f02098946806215bc170ad93"
SCENES: dict[str, Scene] = {
    s.name: s
    for s in (
        _blender(
            "lego", "nerf_synthetic/lego",
            "luo-ziyuan/CopyRNeRF-code@454f028b606be4eb69c629aa4019b501504fb12b:"
            "data/nerf_synthetic/lego (200×200 copy, ../shared/data/README.md)",
            "CC-BY-NC (lego by Heinzelnisse, per the dataset's README)",
            set="development", downscale=2,
        ),
        _llff(
            "fern", "nerf_llff_data/fern", "the 504×378 copy of ../shared/data/README.md",
            16, set="development", agents=2,
        ),
        _procedural("procedural-0", "development", "built in, dataset.scene_seed=0",
                    "dataset.scene_seed=0"),
        _procedural("procedural-1", "development", "built in, dataset.scene_seed=1",
                    "dataset.scene_seed=1"),
        _procedural("procedural-2", "development", "built in, dataset.scene_seed=2",
                    "dataset.scene_seed=2"),
        _blender(
            "chair", "nerf_synthetic/chair",
            "rounak890/nerf_data@0a47cb5f6c1f347a58503a7b0b6138610d84c4bc:/ (800×800)",
            "CC-0 (chair by 1DInc, per the dataset's README)",
        ),
        _blender(
            "drums", "derived/drums", f"{KAIST}:data/nerf_synthetic/drums (test split, 800×800)",
            "CC-BY (drums by bryanajones)", prepare="nerf_synthetic/drums",
        ),
        _blender(
            "materials", "derived/materials",
            f"{KAIST}:data/nerf_synthetic/materials (test split, 800×800)",
            "CC-0 (materials by elbrujodelatribu)", prepare="nerf_synthetic/materials",
        ),
        _blender(
            "ship", "derived/ship", f"{KAIST}:data/nerf_synthetic/ship (test split, 800×800)",
            "CC-BY-SA (ship by gregzaal)", prepare="nerf_synthetic/ship",
        ),
        Scene(
            "fox", "validation",
            ("dataset=nerfstudio", "dataset.root={root}", "dataset.downscale=8"),
            "nerfstudio/fox",
            "NVlabs/instant-ngp@4b531f97087f8ba50b7e8cc2875cb3ee22f1e890:data/nerf/fox "
            "(67 photos 1080×1920; the commit before 3aeb1cf, which removed 17 of them)",
            "NVIDIA Source Code License-NC",
        ),
        _llff(
            "horns", "nerf_llff_data/horns",
            "Bussler/CustomNeRF@4f7a6a915bc97c14f9f02d266e29bc1fd1783c60:data/horns (504×378)", 2,
        ),
        _llff(
            "beer", "captures/beer",
            "YhuoyuH/NeRF-Database@83b34224ffb43e34e48db8137b3f95f8e7059cc3:/ (images/ and "
            "poses_bounds.npy: 71 phone photos 720×1280 of a can on a tiled floor, half an orbit)",
            8, "dataset.ndc=false", licence="none stated",
        ),
        _procedural("procedural-thin", "validation", "built in, dataset.look=thin, seed 3",
                    "dataset.scene_seed=3", "dataset.look=thin"),
        _procedural("procedural-small", "validation", "built in, dataset.look=small, seed 4",
                    "dataset.scene_seed=4", "dataset.look=small"),
        _procedural("procedural-dark", "validation", "built in, dataset.look=dark, seed 5",
                    "dataset.scene_seed=5", "dataset.look=dark"),
        _procedural("procedural-few", "validation", "built in, 12 training views, seed 6",
                    "dataset.scene_seed=6", "dataset.train_views=12"),
    )
}
"""Every scene of both sets, by name."""


def root_of(scene: Scene, data: Path, scenes: Path) -> Path:
    """The folder a scene's ``folder`` is relative to: ``data`` (development) or ``scenes``."""
    return data if scene.set == "development" else scenes


def present(scene: Scene, data: Path, scenes: Path) -> bool:
    """Whether the scene can run: generated, or its folder holds its camera files."""
    if scene.folder is None:
        return True
    folder = root_of(scene, data, scenes) / scene.folder
    cameras = ("transforms_train.json", "poses_bounds.npy", "transforms.json")
    return any((folder / name).is_file() for name in cameras)


def derive_split(source: Path, target: Path, every: int = 3) -> None:
    """Writes ``target/transforms_{train,val,test}.json`` from ``source/transforms_test.json``:
    view i is a test (and val) view when ``i % every == 0``, else a training view; each frame
    names its image in ``source`` by a path relative to ``target``."""
    meta_path = source / "transforms_test.json"
    try:
        meta = json.loads(meta_path.read_text())
        frames = meta["frames"]
    except (OSError, json.JSONDecodeError, KeyError) as e:
        raise SystemExit(f"{meta_path}: cannot be read as a Blender transforms file ({e})") from e
    rel = Path(os.path.relpath(source.resolve(), target.resolve())).as_posix()
    kept = []
    for frame in frames:
        path = frame["file_path"].removeprefix("./")
        kept.append({"file_path": f"{rel}/{path}", "transform_matrix": frame["transform_matrix"]})
    split = {
        "train": [f for i, f in enumerate(kept) if i % every],
        "test": [f for i, f in enumerate(kept) if i % every == 0],
    }
    split["val"] = split["test"]
    target.mkdir(parents=True, exist_ok=True)
    for name, chosen in split.items():
        doc = {"camera_angle_x": meta["camera_angle_x"], "frames": chosen}
        write_text(target / f"transforms_{name}.json", json.dumps(doc, indent=1) + "\n")


def table() -> list[str]:
    lines = ["| scene | set | source | licence | agents | overrides |", "|---|---|---|---|---|---|"]
    for s in SCENES.values():
        over = " ".join(o for o in s.overrides if "{root}" not in o)
        lines.append(
            f"| {s.name} | {s.set} | {s.source} | {s.licence} | {s.agents} | `{over}` |"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, default=default_data_root(),
                        help="the development set's real scenes (lego, fern)")
    parser.add_argument("--scenes", type=Path, help="the validation set's real scenes")
    parser.add_argument("--check", action="store_true", help="say which scenes are present")
    parser.add_argument("--prepare", action="store_true",
                        help="write the derived splits of the test-split-only scenes")
    args = parser.parse_args()
    if (args.check or args.prepare) and args.scenes is None:
        sys.exit("--check and --prepare need --scenes PATH (the validation set's folder)")
    if args.prepare:
        for s in SCENES.values():
            if s.prepare is None:
                continue
            source = args.scenes / s.prepare
            if not (source / "transforms_test.json").is_file():
                print(f"{s.name}: {source / 'transforms_test.json'} missing; fetch {s.source}")
                continue
            derive_split(source, args.scenes / s.folder)
            print(f"{s.name}: wrote {args.scenes / s.folder}")
    if args.check:
        for s in SCENES.values():
            ok = present(s, args.data, args.scenes)
            where = root_of(s, args.data, args.scenes) / s.folder if s.folder else "generated"
            print(f"{s.name:18} {s.set:12} {'present' if ok else 'MISSING'}  {where}")
    if not (args.check or args.prepare):
        print("\n".join(table()))


if __name__ == "__main__":
    main()
