# The built-in room: three zones behind partition walls, one camera trajectory per zone, exact
# RGB-D, generated into the cache (or dataset.root) in the NICE-SLAM Replica layout. resolution
# is the image width (80x60). With frames a multiple of hold_every, the contiguous partition of
# the training views gives agent a exactly trajectory a. Metres.
defaults:
  - schema_room
  - _self_
name: room
root: null
partition: contiguous
near: 0.05
far: 8.0
white_background: false
resolution: 80
frames: 40
trajectories: 3
hold_every: 8
test_views: null
