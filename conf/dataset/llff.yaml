# An LLFF forward-facing scene: pass dataset.root=PATH (the folder with poses_bounds.npy).
# downscale picks images_<downscale>/ (fern ships images_8/ only); every 8th image is a test
# view; rays are sampled in NDC, so near/far come from the scene, not from here.
defaults:
  - schema_llff
  - _self_
name: llff
root: ???
downscale: 8
hold_every: 8
ndc: true
test_views: null
white_background: false
