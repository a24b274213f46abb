# A generated apartment (ddnerf/data/scenes/apartment.py): a seeded floor plan, one exploring robot
# per zone, exact RGB-D and a ground-truth mesh. 3 robots x 80 frames at 80x60; every 16th
# frame of each trajectory is held out, so each robot trains on 75.
defaults:
  - schema_apartment
  - _self_
name: apartment
partition: contiguous
white_background: false
test_views: null
near: 0.05
far: 20.0
frames: 80
hold_every: 16
trajectories: 3
