# @package _global_
# Baselines sweep: the upper bound, one agent with every training view; step-size grid point (lr decays 10x over the run).
defaults:
  - override /algorithm: centralized
agents: 1
algorithm:
  lr: 0.04
  lr_final: 0.004
