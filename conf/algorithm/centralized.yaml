# Upper bound: one agent with every training view, same rounds x primal_steps.
defaults:
  - schema_centralized
  - _self_
name: centralized
