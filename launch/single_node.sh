#!/usr/bin/env bash
# N agents on this machine, one process each, started by torchrun.
#   launch/single_node.sh 3 dataset=blender dataset.root=/data/lego dataset.downscale=2
set -euo pipefail
n=${1:-3}
shift || true
exec torchrun --standalone --nproc_per_node "$n" -m ddnerf.train agents="$n" "$@"
