#!/usr/bin/env bash
# Joins the shards of a tdyn sweep into sweep.csv, sweep.json and the pictures, once every
# array task ended well (submit.sh submits it with --dependency=afterok:<array job>).
#
#   TDYN_BIN, TDYN_SWEEP_OUT  as in shard.sbatch
#
#SBATCH --job-name=tdyn-sweep-merge
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=1
set -euo pipefail
: "${TDYN_BIN:?set TDYN_BIN to the tdyn binary (submit.sh does)}"
: "${TDYN_SWEEP_OUT:?set TDYN_SWEEP_OUT to the sweep folder (submit.sh does)}"
exec "$TDYN_BIN" sweep merge "$TDYN_SWEEP_OUT"
