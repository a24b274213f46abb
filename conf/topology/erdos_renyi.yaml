defaults:
  - schema_erdos_renyi
  - _self_
name: erdos_renyi
p: 0.5
seed: 0
