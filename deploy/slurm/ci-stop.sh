#!/usr/bin/env bash
# Stops the slurmctld and slurmd that deploy/slurm/ci-start.sh started (by their pid files;
# munged is left running, other services may use it).
set -euo pipefail
DIR=${TDYN_SLURM_DIR:-/var/spool/tdyn-slurm}
for d in slurmd slurmctld; do
    if [ -s "$DIR/$d.pid" ] && kill -0 "$(cat "$DIR/$d.pid")" 2>/dev/null; then
        kill "$(cat "$DIR/$d.pid")"
        echo "ci-stop.sh: stopped $d"
    fi
done
