defaults:
  - schema_disk
  - _self_
name: disk
radius: 0.6
seed: 1
