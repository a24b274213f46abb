# For tests: a training step takes a few milliseconds.
defaults:
  - schema_nerf
  - _self_
name: tiny
depth: 2
width: 32
skips: []
pos_freqs: 4
dir_freqs: 2
n_coarse: 16
n_fine: 0
fine: false
chunk: 4096
