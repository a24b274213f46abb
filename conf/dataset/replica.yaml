# An RGB-D sequence in NICE-SLAM's Replica layout (results/frame*.jpg, results/depth*.png,
# traj.txt) or Apartment layout (color/, depth/, scene/trajectory.log): pass dataset.root=PATH.
# The camera comes from cam_params.json in root or its parent, else the layout's default;
# dataset.depth_scale overrides its PNG depth scale. Every hold_every-th frame is a test view;
# the contiguous partition gives each agent one stretch of the trajectory. Metres.
defaults:
  - schema_replica
  - _self_
name: replica
root: null
partition: contiguous
near: 0.05
far: 12.0
white_background: false
hold_every: 8
test_views: null
