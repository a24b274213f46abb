defaults:
  - schema_procedural
  - _self_
name: procedural
root: null
