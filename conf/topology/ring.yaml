defaults:
  - schema_ring
  - _self_
name: ring
