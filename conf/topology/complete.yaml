defaults:
  - schema_complete
  - _self_
name: complete
