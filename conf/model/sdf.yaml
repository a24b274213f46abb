# Signed-distance + colour field for RGB-D mapping (Co-SLAM's sizes): 16 hash levels of 2^16
# entries x 2 features (16 to 512 cells along the scene box's longest side) plus a 16-bin
# one-blob encoding, two 32-unit decoders; 32 uniform + 11 near-surface samples per ray.
# Needs depth: dataset=room or dataset=replica. The scene box comes from the depth maps
# unless model.bounds is set.
defaults:
  - schema_sdf
  - _self_
name: sdf
width: 32
n_coarse: 32
hash_levels: 16
hash_features: 2
hash_log2_table: 16
hash_base_res: 16
hash_max_res: 512
geo_features: 15
blob_bins: 16
truncation: 0.1
n_surface: 11
eval_samples: 256
bounds: null
w_color: 5.0
w_depth: 0.1
w_sdf: 10.0
w_free: 10.0
mesh_voxel: 0.03
chunk: 4096
