"""The trainer on damaged input: one error line naming the file or field, no results (real runs)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from test_data_blender import _make_scene as make_blender
from test_properties_readers import _edit
from test_train import TINY_RUN, run


def _truncate_image(root: Path) -> None:
    path = root / "train" / "r_1.png"
    path.write_bytes(path.read_bytes()[:40])


def _nan_pose(root: Path) -> None:
    nan = np.full((4, 4), np.nan).tolist()
    _edit(root, "transforms_train.json", lambda m: m["frames"][2].update(transform_matrix=nan))


END_TO_END = {
    "truncated image": (_truncate_image, [], "r_1.png"),
    "nan pose": (_nan_pose, [], "transforms_train.json"),
    "near below zero": (None, ["dataset.near=-1"], "dataset.near"),
    "skip outside the trunk": (None, ["model.skips=[9]"], "model.skips"),
}
"""Case -> (damage to the valid scene, extra overrides, what the error line must name)."""


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(END_TO_END))
def test_trainer_reports_bad_input_in_one_line_and_writes_no_results(tmp_path, case) -> None:
    damage, overrides, expected = END_TO_END[case]
    scene = make_blender(tmp_path / "scene", n=3)
    shutil.copy(scene / "transforms_train.json", scene / "transforms_test.json")
    if damage is not None:
        damage(scene)
    args = [*TINY_RUN, "agents=1", "train.rounds=2", "dataset=blender", f"dataset.root={scene}"]
    proc = run([*args, *overrides], tmp_path / "run")
    assert proc.returncode != 0, proc.stderr[-3000:]
    errors = [line for line in proc.stderr.splitlines() if "ddnerf: error:" in line]
    assert len(errors) == 1 and errors[0].startswith("ddnerf: error:"), proc.stderr[-3000:]
    assert expected in errors[0], errors[0]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    assert not (tmp_path / "run" / "results.json").exists()
