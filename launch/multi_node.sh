#!/usr/bin/env bash
# One robot (or machine) per node, agents spread over nodes; run this on every node.
#   NNODES=3 NODE_RANK=0 MASTER_ADDR=10.0.0.1 GLOO_SOCKET_IFNAME=wlan0 launch/multi_node.sh \
#       dataset=blender dataset.root=/data/lego
#
# NNODES       number of machines                       (required)
# NODE_RANK    this machine, 0..NNODES-1                 (required)
# MASTER_ADDR  address of node 0, reachable from all     (required)
# MASTER_PORT  rendezvous port on node 0                 (default 29500)
# PER_NODE     agent processes on this machine           (default 1)
# GLOO_SOCKET_IFNAME  network interface gloo binds to, e.g. wlan0 or eth0 (default: the one
#              the host name resolves to); use an interface on a trusted network only
# MAX_RESTARTS restarts of the whole group after a crashed agent (default 3); each restart
#              resumes from the newest checkpoint every agent has
# RUN_DIR      run folder, the same path on every node, shared or local (default
#              outputs/multinode); each agent keeps its checkpoints in it, node 0 the results
#
# Every node must pass the same config overrides. Between the nodes, the rendezvous port and
# the ports gloo opens (any TCP port on GLOO_SOCKET_IFNAME) must be reachable.
set -euo pipefail
: "${NNODES:?set NNODES}" "${NODE_RANK:?set NODE_RANK}" "${MASTER_ADDR:?set MASTER_ADDR}"
PER_NODE=${PER_NODE:-1}
PORT=${MASTER_PORT:-29500}
RUN_DIR=${RUN_DIR:-outputs/multinode}
exec torchrun --nnodes "$NNODES" --node_rank "$NODE_RANK" --nproc_per_node "$PER_NODE" \
  --rdzv_backend c10d --rdzv_endpoint "$MASTER_ADDR:$PORT" --rdzv_id "${RDZV_ID:-ddnerf}" \
  --max-restarts "${MAX_RESTARTS:-3}" \
  -m ddnerf.train agents=$((NNODES * PER_NODE)) hydra.run.dir="$RUN_DIR" "$@"
