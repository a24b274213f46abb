# Fewer bytes: the change since the last message as values in [-2, 2], a float32 scale per 1024
# (int4 with comm.int_levels=2; error feedback sends what they round away later), then zstd.
# python -m ddnerf.train comm=lean; any setting can still be overridden beside it, e.g.
# comm=lean comm.int_levels=7 (int4's full range: fewer rounding steps, more bytes).
# benchmarks/results/bytes.md: what it saves and costs.
defaults:
  - default
  - _self_

compress: int4
int_levels: 2
entropy: zstd
zstd_level: 3
