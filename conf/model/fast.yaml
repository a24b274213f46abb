# Hash-grid field with empty-space skipping: 8 levels of 2^14 entries x 2 features (16 to 256
# cells per side), 64-unit MLPs, 128 samples per ray of which the occupancy grid skips the
# empty ones. Train it with +experiment=fast (its step sizes: Adam 1e-2, rho 1e-4).
defaults:
  - schema_hashgrid
  - _self_
name: fast
width: 64
dir_freqs: 4
n_coarse: 128
hash_levels: 8
hash_features: 2
hash_log2_table: 14
hash_base_res: 16
hash_max_res: 256
geo_features: 15
bound: 1.5
occ_resolution: 64
occ_threshold: 0.5
occ_decay: 0.8
occ_every: 16
