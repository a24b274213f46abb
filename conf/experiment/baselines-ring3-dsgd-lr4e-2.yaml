# @package _global_
# Baselines sweep: DSGD, 3 agents on a ring graph; step-size grid point (lr decays 10x over the run).
defaults:
  - override /algorithm: dsgd
  - override /topology: ring
agents: 3
algorithm:
  lr: 0.04
  lr_final: 0.004
