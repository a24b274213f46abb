# @package _global_
# Baselines sweep: DSGT, 3 agents on a ring graph; run at every step size of the grid in benchmarks/baselines.py.
defaults:
  - override /algorithm: dsgt
  - override /topology: ring
agents: 3
