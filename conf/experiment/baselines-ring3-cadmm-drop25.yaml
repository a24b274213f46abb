# @package _global_
# Baselines sweep: C-ADMM, 3 agents on a ring, each link down with probability 0.25 per round; at the grid's middle step size.
defaults:
  - override /algorithm: cadmm
  - override /topology: ring
agents: 3
algorithm:
  lr: 0.01
  lr_final: 0.001
comm:
  drop_prob: 0.25
