"""The mapping preset composes with every dataset it makes sense for: ``+experiment=apartment``
with ``dataset=apartment`` (its default), ``dataset=replica`` and ``dataset=rosbag``, composed
with Hydra's compose API from the real ``conf/`` tree and validated as a run validates it."""

from __future__ import annotations

from test_config_schemas import composed, refusal

PRESET = "+experiment=apartment"


def test_with_the_generated_apartment_it_keeps_its_values():
    for cfg in (composed(PRESET), composed(PRESET, "dataset=apartment")):
        d = cfg.dataset
        assert (d.name, d.trajectories, d.frames, d.hold_every) == ("apartment", 3, 80, 16)
        assert (d.partition, d.test_views, d.near, d.far) == ("contiguous", None, 0.05, 20.0)
        assert (cfg.model.kind, cfg.train.mode, cfg.train.rounds) == ("sdf", "online", None)
        assert (cfg.model.truncation, cfg.train.keyframe_every) == (0.05, 1)
    assert composed(PRESET, "agents=4").dataset.trajectories == 4  # one robot per trajectory


def test_with_a_replica_folder_each_robot_holds_out_its_own_frames():
    cfg = composed(PRESET, "dataset=replica", "dataset.root=x", "agents=2")
    assert (cfg.dataset.name, cfg.dataset.trajectories, cfg.model.kind) == ("replica", 2, "sdf")


def test_with_rosbags_one_trajectory_per_bag():
    bags = ["dataset.bags=[a.bag,b.bag,c.bag]", "dataset.pose_topic=/pose"]
    cfg = composed(PRESET, "dataset=rosbag", *bags, "dataset.depth_topic=/depth")
    assert (cfg.dataset.name, cfg.dataset.trajectories, cfg.task) == ("rosbag", 3, "mapping")
    assert cfg.dataset.partition == "contiguous" and cfg.train.mode == "online"
    # what a bag-less command line is told: the bags, nothing about the preset
    assert refusal(PRESET, "dataset=rosbag") == (
        "dataset.bags=[] must be a non-empty list of bag paths"
    )
    assert refusal(PRESET, "dataset=rosbag", *bags, "agents=2") == (
        "dataset.trajectories=2 must be null or 3, the number of bags (one trajectory each)"
    )
