# @package _global_
# Room-scale RGB-D mapping on 2 CPU cores: the procedural room, three robots whose frames
# arrive online (5 per round), and a CPU-sized SDF field (8 hash levels of 2^14 x 2 features,
# about 1 MB per message; conf/model/sdf.yaml has Co-SLAM's sizes, 6.85 MB). Each trajectory
# has 80 frames, every 16th held out: its 75 training frames arrive in 15 rounds, the run's length.
#   python -m ddnerf.train +experiment=room algorithm=cadmm
defaults:
  - override /dataset: room
  - override /model: sdf
dataset:
  frames: 80
  hold_every: 16
model:
  hash_levels: 8
  hash_log2_table: 14
  hash_max_res: 256
  eval_samples: 128
train:
  mode: online
  frames_per_round: 5
  keyframe_every: 5
  rounds: 15
  batch_rays: 1024
  log_every: 2
  checkpoint_every: 0
algorithm:
  primal_steps: 20
  lr: 0.01
  lr_final: 0.001  # C-ADMM takes the SDF field's own rho, 1e-2 (models/sdf.py)
