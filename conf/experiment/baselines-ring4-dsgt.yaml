# @package _global_
# Baselines sweep: DSGT, 4 agents on a ring graph; run at every step size of the grid in benchmarks/baselines.py.
defaults:
  - override /algorithm: dsgt
  - override /topology: ring
agents: 4
