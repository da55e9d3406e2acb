#!/bin/bash
# One `jexo sweep` over N nodes x G GPUs under SLURM: one process per GPU, one table.
#
#   sbatch --nodes=4 --gpus-per-node=8 examples/slurm_sweep.sh runs/cohort \
#       "strength=1,0.6,0.3;guidance=0,0.5,1;terrain=level,ramp_up,stairs_up;subjects=100;duration=18"
#
# Every task runs the same command. `--distributed` lets jax.distributed.initialize find the
# coordinator (the first node), the process count and this task's id in SLURM's environment;
# each process builds and rolls out only its share of every chunk, and process 0 writes
# results.json, results.csv and the figures into --out. Every process logs its share and its
# progress on stderr ("[process i/N] ..."), in the task's own output file below.
#
# Each process compiles the rollout once (about a minute for the default controller); the
# persistent compilation cache on a shared file system lets the later jobs (and processes on
# nodes with the same GPUs) load it instead. The rows are those of one process: the same
# per-device program runs on every device, however many processes share the work.

#SBATCH --job-name=jexo-sweep
#SBATCH --ntasks-per-node=8          # = --gpus-per-node: one process per GPU
#SBATCH --gpus-per-task=1
#SBATCH --cpus-per-task=8
#SBATCH --time=02:00:00
#SBATCH --output=sweep-%j-%t.log

set -euo pipefail
MODEL=${1:?usage: sbatch examples/slurm_sweep.sh RUN_DIR GRID [OUT]}
GRID=${2:?usage: sbatch examples/slurm_sweep.sh RUN_DIR GRID [OUT]}
OUT=${3:-sweep-$SLURM_JOB_ID}

# A cache every node can read (the home or project file system, not node-local /tmp).
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-$HOME/.cache/jexo-jax}
# Conditions per compiled batch, over all processes: 256 per GPU and call.
CHUNK=${CHUNK:-$((SLURM_NTASKS * 256))}

srun --kill-on-bad-exit=1 jexo sweep --distributed --model "$MODEL" --grid "$GRID" \
    --chunk "$CHUNK" --out "$OUT" --impl "${IMPL:-jax}"   # IMPL=warp with mujoco-warp
