# A Blender / NeRF-synthetic scene on disk: pass dataset.root=PATH (the folder with transforms_*.json).
name: blender
root: ???
downscale: 1
