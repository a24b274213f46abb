# The paper's NeRF (Mildenhall et al.): 8x256 trunk, skip at the middle layer, coarse + fine
# networks, 64 + 128 samples. About 1.19 M parameters (4.8 MB per message). GPU-sized.
defaults:
  - schema_nerf
  - _self_
name: nerf
depth: 8
width: 256
skips: [4]
pos_freqs: 10
dir_freqs: 4
n_coarse: 64
n_fine: 128
fine: true
