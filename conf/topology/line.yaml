defaults:
  - schema_line
  - _self_
name: line
