# @package _global_
# Baselines sweep: the lower bound, 4 agents alone on their own views; run at every step size of the grid in benchmarks/baselines.py.
defaults:
  - override /algorithm: independent
agents: 4
