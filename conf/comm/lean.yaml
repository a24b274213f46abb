# Fewer bytes: 4-bit changes with error feedback, then zstd; and a link sends only when the
# weights have moved by more than trigger_threshold (||x - x_last|| / ||x_last||) since the last
# value it sent. python -m ddnerf.train comm=lean; any setting can still be overridden beside it,
# e.g. comm=lean comm.trigger_threshold=0.1. benchmarks/results/bytes.md: what it saves and costs.
defaults:
  - default
  - _self_

compress: int4
entropy: zstd
zstd_level: 3
trigger: relative
trigger_threshold: 0.25
