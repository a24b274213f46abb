# @package _global_
# Baselines sweep: C-ADMM, 3 agents on a ring, 50 % communication frequency; at the grid's middle step size.
defaults:
  - override /algorithm: cadmm
  - override /topology: ring
agents: 3
algorithm:
  lr: 0.01
  lr_final: 0.001
comm:
  every: 2
