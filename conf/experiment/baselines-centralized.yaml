# @package _global_
# Baselines sweep: the upper bound, one agent with every training view; run at every step size of the grid in benchmarks/baselines.py.
defaults:
  - override /algorithm: centralized
agents: 1
