# @package _global_
# Moving robots: CADMM, 3 agents linked while within topology.radius (5.5: the graph is
# disconnected in about half of the rounds on lego and on the procedural scene).
defaults:
  - override /algorithm: cadmm
  - override /topology: proximity
agents: 3
algorithm:
  lr: 0.01
  lr_final: 0.001
