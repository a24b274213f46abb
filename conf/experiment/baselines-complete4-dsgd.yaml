# @package _global_
# Baselines sweep: DSGD, 4 agents on a complete graph; run at every step size of the grid in benchmarks/baselines.py.
defaults:
  - override /algorithm: dsgd
  - override /topology: complete
agents: 4
