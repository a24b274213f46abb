# @package _global_
# Baselines sweep: DSGD, 3 agents on a ring graph; run at every step size of the grid in benchmarks/baselines.py.
defaults:
  - override /algorithm: dsgd
  - override /topology: ring
agents: 3
