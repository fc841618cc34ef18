#!/usr/bin/env bash
# One array task = one shard of a tdyn sweep. Submitted by submit.sh, which sets --array
# (0..N-1), --cpus-per-task, --time, --partition, --account, --output and the environment
# below; the script's arguments are the sweep's (--set ..., --scenario ..., --sample ...).
#
#   TDYN_BIN        the tdyn binary (a path every compute node sees)
#   TDYN_SWEEP_OUT  the sweep's output folder on a shared file system; the shard writes
#                   $TDYN_SWEEP_OUT/shards/shard-I-of-N.jsonl
#
#SBATCH --job-name=tdyn-sweep
#SBATCH --ntasks=1
set -euo pipefail
: "${TDYN_BIN:?set TDYN_BIN to the tdyn binary (submit.sh does)}"
: "${TDYN_SWEEP_OUT:?set TDYN_SWEEP_OUT to the sweep folder (submit.sh does)}"
: "${SLURM_ARRAY_TASK_ID:?submit this script as a job array (sbatch --array=0-N-1)}"

# Shard I of N from the array: I counts from the array's first index (0-3 or 1-4 alike).
I=$((SLURM_ARRAY_TASK_ID - ${SLURM_ARRAY_TASK_MIN:-0}))
N=${SLURM_ARRAY_TASK_COUNT}
echo "tdyn sweep shard $I/$N: job ${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID} on $(hostname), ${SLURM_CPUS_PER_TASK:-1} CPU(s)"
# Slurm's time limit sends SIGTERM: the shard stops taking points, keeps the ones written and
# leaves no end mark (merge then names it unfinished; rerun that array index).
exec "$TDYN_BIN" sweep "$@" --shard "$I/$N" --jobs "${SLURM_CPUS_PER_TASK:-1}" \
    --out "$TDYN_SWEEP_OUT" --quiet
