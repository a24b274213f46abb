# @package _global_
# Hash-grid field with empty-space skipping: 8 levels of 2^14 entries x 2 features (16 to 256
# cells per side), 64-unit MLPs, 128 samples per ray (32 on NDC rays) of which the occupancy grid
# skips the empty ones. The default field. Choosing it also chooses its step sizes (Adam 1e-2 -> 1e-3, beta2 0.99;
# C-ADMM takes the hash grid's own rho, 1e-4) and its budget, 300 rounds x 5 steps (the default
# run: benchmarks/results/default_run.md), which an override on the command line replaces.
defaults:
  - schema_hashgrid@model
  - _self_
model:
  name: fast
  width: 64
  dir_freqs: 4
  n_coarse: 128
  n_coarse_ndc: 32    # on NDC rays (forward-facing scenes): benchmarks/results/fast_field_fern.md
  hash_levels: 8
  hash_features: 2
  hash_log2_table: 14
  hash_base_res: 16
  hash_max_res: 256
  geo_features: 15
  bound: null        # the scene box from the cameras (ddnerf/data/scene_box.py); a number: [-bound, bound]^3
  occ_resolution: 64
  occ_threshold: 0.75  # density x the box half-side
  occ_decay: 0.8
  occ_every: 16
algorithm:
  lr: 0.01
  lr_final: 0.001
  betas: [0.9, 0.99]  # Adam's beta2 0.99: +0.1-0.2 dB on lego (benchmarks/results/fast_field_lego.md)
train:
  rounds: 300
