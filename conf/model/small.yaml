# CPU default: 4x64 trunk, hierarchical sampling that reuses one network (half the bytes per
# message of a separate fine network).
defaults:
  - schema_nerf
  - _self_
name: small
depth: 4
width: 64
skips: []
pos_freqs: 10
dir_freqs: 4
n_coarse: 32
n_fine: 32
fine: false
