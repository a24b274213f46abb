# Lower bound: every agent alone on its own views, no communication.
defaults:
  - schema_independent
  - _self_
name: independent
