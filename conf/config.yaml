# ddnerf: three agents learn one hash-grid NeRF of the built-in procedural scene with C-ADMM on
# a ring.
defaults:
  - base_config
  - dataset: procedural
  - algorithm: cadmm
  - model: fast  # after algorithm: the field's step sizes replace the algorithm's
  - topology: ring
  - comm: default
  - _self_

agents: null  # torchrun's WORLD_SIZE under torchrun, else 3
seed: 0

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}_${hydra.job.override_dirname}
  job:
    chdir: false
