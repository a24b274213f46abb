# @package _global_
# Baselines sweep: CADMM, 4 agents on a ring graph; step-size grid point (lr decays 10x over the run).
defaults:
  - override /algorithm: cadmm
  - override /topology: ring
agents: 4
algorithm:
  lr: 0.04
  lr_final: 0.004
