# @package _global_
# Baselines sweep: DSGT, 4 agents on a complete graph; run at every step size of the grid in benchmarks/baselines.py.
defaults:
  - override /algorithm: dsgt
  - override /topology: complete
agents: 4
