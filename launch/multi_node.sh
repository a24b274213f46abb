#!/usr/bin/env bash
# One robot (or machine) per node, agents spread over nodes; run this on every node.
#   NNODES=3 NODE_RANK=0 MASTER_ADDR=10.0.0.1 launch/multi_node.sh dataset.root=/data/lego
# Every node must see the same config and pass the same hydra.run.dir (a shared or local path).
# GLOO_SOCKET_IFNAME picks the network interface gloo binds to (e.g. wlan0 on a robot).
set -euo pipefail
: "${NNODES:?set NNODES}" "${NODE_RANK:?set NODE_RANK}" "${MASTER_ADDR:?set MASTER_ADDR}"
PER_NODE=${PER_NODE:-1}
PORT=${MASTER_PORT:-29500}
RUN_DIR=${RUN_DIR:-outputs/multinode}
exec torchrun --nnodes "$NNODES" --node_rank "$NODE_RANK" --nproc_per_node "$PER_NODE" \
  --rdzv_backend c10d --rdzv_endpoint "$MASTER_ADDR:$PORT" --rdzv_id "${RDZV_ID:-ddnerf}" \
  -m ddnerf.train agents=$((NNODES * PER_NODE)) hydra.run.dir="$RUN_DIR" "$@"
