# Your own graph: topology.edges="[[0,1],[1,2]]" (node ids 0..agents-1).
defaults:
  - schema_custom
  - _self_
name: custom
edges: ???
