# A nerfstudio / instant-ngp scene: pass dataset.root=PATH (the folder with transforms.json).
# Splits come from its train_filenames / val_filenames (or test_filenames) when present, else
# every hold_every-th frame is a test view. Poses are used as they are, so set near/far (scene
# units) to bound your scene; real captures have no alpha, hence a black background.
defaults:
  - schema_nerfstudio
  - _self_
name: nerfstudio
root: ???
downscale: 1
hold_every: 8
test_views: null
white_background: false
near: 0.1
far: 10.0
