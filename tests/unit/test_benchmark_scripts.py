"""Every benchmark script imports: a name the package no longer has fails here, not in a
long run (bytes.py and fast_step.py once did, after a module moved)."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"
SCRIPTS = sorted(p.stem for p in BENCHMARKS.glob("*.py"))


def test_the_scripts_are_found():
    assert {"bytes", "common", "default_run", "mapping"} <= set(SCRIPTS)


@pytest.mark.parametrize("name", SCRIPTS)
def test_benchmark_script_imports(name, monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    before = set(sys.modules)
    try:
        module = importlib.import_module(name)
        assert Path(module.__file__).parent == BENCHMARKS
    finally:  # the scripts' own modules (common, ...) must not shadow anything later
        for added in set(sys.modules) - before:
            if getattr(sys.modules[added], "__file__", "") and str(BENCHMARKS) in str(
                sys.modules[added].__file__
            ):
                del sys.modules[added]


def test_a_test_split_only_scene_is_split_two_to_one_naming_the_same_images(
    tmp_path, monkeypatch
):
    """benchmarks/scenes.py's derived split: what the validation set's drums, materials and
    ship train on; the Blender reader must load it from its own folder."""
    import json

    import cv2
    import numpy as np

    from ddnerf.data.readers.blender import load_blender

    monkeypatch.syspath_prepend(str(BENCHMARKS))
    scenes = importlib.import_module("scenes")
    source = tmp_path / "nerf_synthetic" / "drums"
    (source / "test").mkdir(parents=True)
    frames = []
    for i in range(7):
        image = np.full((8, 8, 4), 40 * i, np.uint8)
        image[..., 3] = 255
        cv2.imwrite(str(source / "test" / f"r_{i}.png"), image)
        pose = np.eye(4)
        pose[2, 3] = 4.0 + i
        frames.append({"file_path": f"./test/r_{i}", "transform_matrix": pose.tolist()})
    meta = {"camera_angle_x": 0.7, "frames": frames}
    (source / "transforms_test.json").write_text(json.dumps(meta))
    target = tmp_path / "derived" / "drums"
    scenes.derive_split(source, target)
    train = load_blender(target, "train")
    test = load_blender(target, "test")
    assert len(train) == 4 and len(test) == 3  # views 1, 2, 4, 5 and 0, 3, 6
    assert [float(p[2, 3]) for p in test.poses] == [4.0, 7.0, 10.0]
    assert float(train.images[0].mean()) == pytest.approx(40 / 255, abs=1e-3)
    assert set(scenes.SETS) == {s.set for s in scenes.SCENES.values()}
    validation = [s for s in scenes.SCENES.values() if s.set == "validation"]
    assert sum(s.folder is not None for s in validation) >= 3  # three real scenes at least


def test_a_finished_run_of_an_earlier_default_rho_is_not_reused(tmp_path, monkeypatch):
    """common.finished compares the ρ a C-ADMM run resolved with the one this job resolves:
    once a field kind's default ρ changes, the runs of the old one run again."""
    import json

    monkeypatch.syspath_prepend(str(BENCHMARKS))
    common = importlib.import_module("common")
    from ddnerf.models import FIELDS

    overrides = ["dataset=procedural", "train.rounds=2"]
    config = common.resolved([*overrides, "train.progress=false"])
    assert config["algorithm"]["rho"] == FIELDS["hashgrid"].config.RHO
    (tmp_path / "results.json").write_text(json.dumps({"config": config}))
    assert common.finished(tmp_path, overrides)
    config["algorithm"]["rho"] = 10 * FIELDS["hashgrid"].config.RHO
    (tmp_path / "results.json").write_text(json.dumps({"config": config}))
    assert not common.finished(tmp_path, overrides)
    assert common.finished(tmp_path, [*overrides, f"algorithm.rho={config['algorithm']['rho']}"])


def test_pose_settings_of_a_run_that_refines_no_pose_do_not_rerun_it(tmp_path, monkeypatch):
    """common.finished ignores the pose-refinement settings of a run with refine_poses=none
    (they cannot change it), and compares them once poses are refined."""
    import json

    monkeypatch.syspath_prepend(str(BENCHMARKS))
    common = importlib.import_module("common")
    overrides = ["dataset=procedural", "train.rounds=2"]
    config = common.resolved([*overrides, "train.progress=false"])
    config["model"].pop("pose_lr")  # a run recorded before the setting existed
    (tmp_path / "results.json").write_text(json.dumps({"config": config}))
    assert common.finished(tmp_path, overrides)
    refining = [*overrides, "model.refine_poses=frames"]
    config = common.resolved([*refining, "train.progress=false"])
    config["model"]["pose_lr"] *= 3
    (tmp_path / "results.json").write_text(json.dumps({"config": config}))
    assert not common.finished(tmp_path, refining)


def test_the_trust_report_compares_the_same_agents_and_finds_the_floor(monkeypatch):
    """byzantine.py: a cell's Δ is its honest agents against the same agents of the clean run
    (not against the whole clean team), and a cell below its floor (the scale attack from the
    same round, every lie refused) says by how much."""
    import types

    monkeypatch.syspath_prepend(str(BENCHMARKS))
    byzantine = importlib.import_module("byzantine")

    def job(psnr: dict, refused=0, sent=0):
        return {"per_rank": psnr, "honest": [r for r in psnr if r != 1], "refused": refused,
                "sent": sent}

    by = {
        "f-g-s0-clean-none": job({0: 20.0, 1: 26.0, 2: 22.0}),
        "f-g-s0-scale3-auto": job({0: 19.5, 1: 0.0, 2: 21.7}, refused=10, sent=10),
        "f-g-s0-sign3-auto": job({0: 19.0, 1: 0.0, 2: 21.0}, refused=4, sent=10),
    }
    by["f-g-s0-clean-none"]["honest"] = [0, 1, 2]
    assert byzantine.deltas(by, "f-g", [0], "scale3") == pytest.approx([-0.4])
    args = types.SimpleNamespace(starts=[3], attacks=["scale", "sign"])
    below = dict((name, d) for d, name in byzantine.beyond_floor(by, "f-g", [0], args))
    assert below == pytest.approx({"scale from round 3, seed 0": 0.0,
                                   "sign from round 3, seed 0": -0.6})
    by["f-g-s0-scale3-auto"]["refused"] = 9  # a lie used: no floor to read against
    assert byzantine.beyond_floor(by, "f-g", [0], args) == []
