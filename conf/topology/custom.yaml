# Your own graph: topology.edges="[[0,1],[1,2]]" (node ids 0..agents-1).
name: custom
edges: ???
