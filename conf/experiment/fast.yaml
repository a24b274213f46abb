# @package _global_
# The fast field with the step sizes it trains well with (Adam 1e-2 -> 1e-3, beta2 0.99; C-ADMM takes the
# hash grid's own rho, 1e-5, as the tables' gradients are small): python -m ddnerf.train +experiment=fast ...
defaults:
  - override /model: fast
algorithm:
  lr: 0.01
  lr_final: 0.001
  betas: [0.9, 0.99]  # Adam's beta2 0.99: +0.1-0.2 dB on lego (benchmarks/results/fast_field_lego.md)
