# One rosbag per robot (ROS 1 .bag, ROS 2 sqlite3 folder or MCAP), read with the rosbags
# library: python -m ddnerf.train dataset=rosbag dataset.bags=[robot0.bag,robot1,robot2.mcap]
# agents=3 dataset.pose_topic=/camera/pose ... (ddnerf bag-info BAG... suggests the overrides).
defaults:
  - schema_rosbag
  - _self_
name: rosbag
partition: contiguous
white_background: false
test_views: null
near: 0.05
far: 12.0
hold_every: 8
