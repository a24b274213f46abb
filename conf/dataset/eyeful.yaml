# A VR-NeRF Eyeful Tower scene: pass dataset.root=PATH (the folder with cameras.json and
# splits.json). images=null reads the smallest images-jpeg-* folder present; name one, e.g.
# dataset.images=images-jpeg-2k, to choose. near/far are scene units, metres for Eyeful
# (rooms a few metres across).
defaults:
  - schema_eyeful
  - _self_
name: eyeful
root: ???
images: null
downscale: 1
test_views: null
white_background: false
near: 0.1
far: 8.0
