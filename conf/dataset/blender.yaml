# A Blender / NeRF-synthetic scene on disk: pass dataset.root=PATH (the folder with transforms_*.json).
defaults:
  - schema_blender
  - _self_
name: blender
root: ???
downscale: 1
