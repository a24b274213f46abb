defaults:
  - schema_grid
  - _self_
name: grid
