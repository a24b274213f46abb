"""RGB-D mapping end to end (real agent processes, the procedural room) and its evaluation."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from test_reliability import results
from test_train import metrics, run

from ddnerf.data.views import Views
from ddnerf.eval import mapping

pytestmark = pytest.mark.slow

# a field of a few thousand weights, online, 3 rounds of 10 steps
TINY_SDF = [
    "model=sdf", "train.mode=online", "train.rounds=3", "train.frames_per_round=3",
    "train.keyframe_every=2", "algorithm.primal_steps=10", "algorithm.lr=0.02",
    "train.batch_rays=128",
    "train.log_every=1", "model.hash_levels=2", "model.hash_log2_table=8",
    "model.hash_max_res=16", "model.width=8", "model.n_coarse=8", "model.n_surface=4",
    "model.eval_samples=48", "model.mesh_voxel=0.12", "train.progress=false",
]
# the room at test size: 2 trajectories of 8 frames at 16 x 12
TINY_ROOM = ["dataset=room", "agents=2", "dataset.resolution=16", "dataset.frames=8"]
TINY_ROOM += ["dataset.trajectories=2", *TINY_SDF]


@pytest.fixture(scope="module")
def online(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("online")
    proc = run([*TINY_ROOM, "algorithm=cadmm"], run_dir)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return run_dir, proc


def test_online_cadmm_maps_the_room(online):
    run_dir, proc = online
    res = results(run_dir)
    assert res["mapping"]["mode"] == "online" and res["mapping"]["gt_mesh"].endswith("mesh.ply")
    for agent in res["per_agent"]:
        assert len(agent["train_views"]) == 7  # 8 frames, every 8th held out: frame 0
        mesh = agent["mesh"]
        assert 0 <= mesh["completion_ratio"] <= 100 and np.isfinite(mesh["accuracy_cm"])
        assert len(mesh["completion_unseen"]) == 2 and mesh["gt_points"] > 1000
        assert agent["depth_l1_cm"] > 0 and agent["lpips"] is None
        ply = trimesh.load(run_dir / "meshes" / f"agent_{agent['rank']}.ply", process=False)
        assert len(ply.faces) == mesh["mesh_faces"]
    assert (run_dir / "meshes.png").stat().st_size > 0
    # frames arrive 3 per round per trajectory, until the 7 of each have arrived
    rows = [r for r in metrics(run_dir) if r["agent"] == 0]
    assert [r["frames"] for r in rows] == [3, 6, 7]
    assert "unseen comp" in proc.stdout


@pytest.mark.parametrize("solver, mode", [("joint", "frames+frame"), ("track", "frames")])
def test_refined_poses_stay_on_the_agent_and_the_wire_carries_the_field_alone(
    online, tmp_path, solver, mode
):
    """Drifted robots in frames of their own refine their poses (and, jointly, their frames)
    by either solver; the messages are the same bytes as the exact-pose run's (no pose
    crosses the wire)."""
    exact_dir, _ = online
    run_dir = tmp_path / "refined"
    drifted = ["dataset.drift=0.03", "dataset.frame_offset_m=0.05", "dataset.frame_offset_deg=2"]
    refine = [f"model.refine_poses={mode}", f"model.pose_solver={solver}"]
    proc = run([*TINY_ROOM, "algorithm=cadmm", *drifted, *refine], run_dir)
    assert proc.returncode == 0, proc.stderr[-3000:]
    exact, refined = results(exact_dir), results(run_dir)
    for key in ("bytes_sent", "bytes_received"):
        assert [a[key] for a in refined["per_agent"]] == [a[key] for a in exact["per_agent"]]
    assert refined["communication"] == exact["communication"]
    robot0, robot1 = refined["per_agent"]
    for agent in (robot0, robot1):
        assert agent["ate_given"]["raw"]["translation_cm"] > 0.5  # the drift
        assert set(agent["ate_refined"]) == {"raw", "aligned"}
        assert agent["own_depth_residual_cm"] >= 0
    assert "frame_error" not in robot0  # robot 0's frame is the team's: never learned
    saved = np.load(run_dir / "poses" / "agent_1.npz")
    assert sorted(saved.files) == ["given", "refined", "true"]
    assert not np.allclose(saved["refined"], saved["given"])  # the poses moved
    assert (run_dir / "trajectories.png").stat().st_size > 0
    assert "poses (absolute trajectory error" in proc.stdout
    if mode == "frames":
        assert "frame_error" not in robot1
        return
    assert "registration" not in robot0  # nobody to register against: the team's frame
    assert "agent 1: its frame is registered against its neighbours' maps" in proc.stderr
    assert "agent 0: its frame is registered" not in proc.stderr
    fits = robot1["registration"]["rounds"]
    assert [f["round"] for f in fits] == [1, 2]  # each round heard, from the first trained
    assert all(f["error_cm"] is not None for f in fits)  # the generated room knows the truth
    assert (run_dir / "registration.png").stat().st_size > 0
    (frame,) = robot1["frame_error"]
    start = 100 * np.linalg.norm(saved["given"][0, :3, 3] - saved["true"][0, :3, 3])
    assert frame["given"]["translation_cm"] == pytest.approx(start) and start > 4  # the offset


def test_online_mode_needs_an_rgbd_field(tmp_path):
    proc = run(["train.mode=online", "model=tiny", "train.progress=false"], tmp_path / "run")
    assert proc.returncode != 0 and proc.stderr.count("ddnerf: error:") == 1, proc.stderr
    assert "train.mode=online" in proc.stderr and "Traceback" not in proc.stderr


def test_a_bad_trajectory_stops_the_run_naming_the_file(tmp_path):
    """A Replica sequence whose traj.txt has one line too few: one line, no results."""
    root = tmp_path / "seq"
    (root / "results").mkdir(parents=True)
    import cv2

    for i in range(3):
        cv2.imwrite(str(root / "results" / f"frame{i:06d}.jpg"), np.zeros((12, 16, 3), np.uint8))
        depth = np.full((12, 16), 6553, np.uint16)
        cv2.imwrite(str(root / "results" / f"depth{i:06d}.png"), depth)
    (root / "traj.txt").write_text("\n".join([" ".join(map(str, np.eye(4).ravel()))] * 2))
    camera = {"camera": {"w": 16, "h": 12, "fx": 8.0, "fy": 8.0, "cx": 7.5, "cy": 5.5}}
    (root / "cam_params.json").write_text(json.dumps(camera))
    args = [*TINY_SDF, "dataset=replica", f"dataset.root={root}", "agents=1"]
    proc = run([*args, "algorithm=independent"], tmp_path / "run")
    assert proc.returncode != 0 and proc.stderr.count("ddnerf: error:") == 1, proc.stderr
    assert "traj.txt" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert not (tmp_path / "run" / "results.json").exists()


def test_a_bad_ground_truth_mesh_stops_the_run_before_training(tmp_path):
    mesh = tmp_path / "broken_mesh.ply"
    mesh.write_text("ply\nthis is not a mesh\n")
    proc = run([*TINY_ROOM, "algorithm=independent", f"dataset.gt_mesh={mesh}"], tmp_path / "run")
    assert proc.returncode != 0 and proc.stderr.count("ddnerf: error:") == 1, proc.stderr
    assert "broken_mesh.ply" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert not (tmp_path / "run" / "metrics.jsonl").exists()
    assert not (tmp_path / "run" / "results.json").exists()


def wall_views(xs: list[float]) -> Views:
    """One camera per x at the origin's height, looking down −z at the plane z = −1 (16 × 16
    pixels, 90° field of view: each sees the square |x − x_i| ≤ 1, |y| ≤ 1 of the plane)."""
    poses = np.tile(np.eye(4, dtype=np.float32), (len(xs), 1, 1))
    poses[:, 0, 3] = xs
    return Views(
        images=np.zeros((len(xs), 16, 16, 3), np.float32), poses=poses, focal=8.0, height=16,
        width=16, near=0.1, far=5.0, names=[f"v{i}" for i in range(len(xs))],
        depths=np.ones((len(xs), 16, 16), np.float32),
    )


def patch(x0: float, x1: float) -> trimesh.Trimesh:
    """The rectangle x0 ≤ x ≤ x1, |y| ≤ 1 of the plane z = −1, finely split."""
    box = trimesh.creation.box(extents=[x1 - x0, 2.0, 1e-3])
    box.apply_translation([(x0 + x1) / 2, 0.0, -1.0])
    return mapping.small_faces(box, 0.1)


def test_unseen_completion_counts_only_what_the_others_saw():
    """Agent 0's camera sees x ∈ [−4, −2], agent 1's x ∈ [2, 4]. A map of agent 0's part only
    completes everything agent 0 did not see... of what agent 1 saw: 0 %; and all of the part
    only agent 0 saw: 100 % for agent 1's unseen part."""
    cameras = wall_views([-3.0, 3.0])
    gt = mapping.GroundTruth(patch(-4.0, 4.0), cameras, np.array([0, 1]), 20_000, 0)
    assert np.all(np.abs(np.abs(gt.points[:, 0]) - 3.0) <= 1.0 + 1e-6)  # culled to the views
    score = gt.score(patch(-4.0, -2.0), 20_000, 1)
    assert score["completion_unseen"][0] == 0.0  # agent 1's wall: missing
    assert score["completion_unseen"][1] == 100.0  # agent 0's wall: there
    assert score["completion_ratio"] == pytest.approx(50.0, abs=2.0)
    assert score["accuracy_cm"] < 3.0  # sampling spacing only: the surfaces coincide


def test_the_apartment_preset_as_the_readme_gives_it(tmp_path):
    """``+experiment=apartment`` with no team size and no mesh path: 3 robots, the budget from
    the frame count (2 rounds to arrive at 3 frames per round, then half as many again) and
    the mesh metrics against the apartment's own ground truth."""
    tiny = [a for a in TINY_SDF if not a.startswith(("train.rounds=", "train.frames_per_round="))]
    small = ["dataset.frames=7", "dataset.resolution=16", "dataset.hold_every=4"]
    args = ["+experiment=apartment", *tiny, *small, "train.frames_per_round=3"]
    proc = run([*args, "train.after_arrival=0.5"], tmp_path / "run")
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = results(tmp_path / "run")
    assert len(out["per_agent"]) == 3 and out["rounds"] == 2 + 1
    assert all(len(a["train_views"]) == 5 for a in out["per_agent"])  # 7 frames, 2 held out
    assert out["mapping"]["gt_mesh"].endswith("mesh.ply")
    assert all(0.0 <= a["mesh"]["completion_ratio"] <= 100.0 for a in out["per_agent"])
