#!/usr/bin/env bash
# A team of agents on a SLURM cluster: one agent per node, torchrun on every node.
#   sbatch --nodes=4 launch/slurm.sbatch dataset=blender dataset.root=/shared/lego
#
# srun starts one torchrun per node; they meet at a c10d rendezvous on the first node. A
# crashed agent brings the group back up to 3 times from the newest common checkpoint;
# resubmitting the job with the same RUN_DIR resumes it too.
#SBATCH --job-name=ddnerf
#SBATCH --nodes=3
#SBATCH --ntasks-per-node=1
#SBATCH --cpus-per-task=8
#SBATCH --time=04:00:00
#SBATCH --output=ddnerf-%j.log
set -euo pipefail
MASTER_ADDR=$(scontrol show hostnames "$SLURM_JOB_NODELIST" | head -n 1)
MASTER_PORT=${MASTER_PORT:-29500}
export GLOO_SOCKET_IFNAME=${GLOO_SOCKET_IFNAME:-eth0}  # the cluster's internal network
export OMP_NUM_THREADS=$SLURM_CPUS_PER_TASK
RUN_DIR=${RUN_DIR:-outputs/slurm-$SLURM_JOB_ID}       # on a shared file system
srun --kill-on-bad-exit=0 torchrun \
  --nnodes "$SLURM_NNODES" --nproc_per_node 1 \
  --rdzv_backend c10d --rdzv_endpoint "$MASTER_ADDR:$MASTER_PORT" --rdzv_id "$SLURM_JOB_ID" \
  --max-restarts 3 \
  -m ddnerf.train agents="$SLURM_NNODES" train.threads="$SLURM_CPUS_PER_TASK" \
  hydra.run.dir="$RUN_DIR" "$@"
