# @package _global_
# Baselines sweep: DSGT, 4 agents on a ring graph; step-size grid point (lr decays 10x over the run).
defaults:
  - override /algorithm: dsgt
  - override /topology: ring
agents: 4
algorithm:
  lr: 0.04
  lr_final: 0.004
