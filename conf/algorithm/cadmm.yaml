# Consensus ADMM (paper Algorithm 1).
defaults:
  - schema_cadmm
  - _self_
name: cadmm
