# @package _global_
# Baselines sweep: the lower bound, 3 agents alone on their own views; step-size grid point (lr decays 10x over the run).
defaults:
  - override /algorithm: independent
agents: 3
algorithm:
  lr: 0.04
  lr_final: 0.004
