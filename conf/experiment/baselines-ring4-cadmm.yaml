# @package _global_
# Baselines sweep: CADMM, 4 agents on a ring graph; run at every step size of the grid in benchmarks/baselines.py.
defaults:
  - override /algorithm: cadmm
  - override /topology: ring
agents: 4
