#!/usr/bin/env bash
# Submits a tdyn sweep to Slurm: a job array with one task per shard (shard.sbatch), and a
# merge job that runs after every task ended well (merge.sbatch, --dependency=afterok). See
# deploy/slurm/README.md and docs/slurm.md.
#
#   deploy/slurm/submit.sh --shards 16 --out /shared/me/ke-delay [--cpus 4] \
#       [--partition P] [--account A] [--time MIN | --seconds-per-point S | --calibrate [M]] \
#       [--bin /shared/me/tdyn] [--sbatch-opt OPT]... [--wait] [--dry-run] \
#       -- --set plant.environment.stiffness_n_per_m=1e5..1e9:25:log --set plant.torque_delay_cycles=0,1,2
set -euo pipefail

HERE=$(cd "$(dirname "$0")" && pwd)
usage() {
    sed -n '2,9p' "$0" | sed 's/^# \{0,1\}//'
    cat <<'EOF'

  --shards N              array tasks (shards), required
  --out DIR               the sweep's folder, on a file system every node sees, required
  --cpus C                CPUs per shard (the shard's --jobs; default 1)
  --partition P, --account A   Slurm's partition and account
  --time MIN              wall-time limit per shard in minutes, or compute it from:
  --seconds-per-point S   seconds per point on one worker (the "s per point per worker" a
                          shard or merge prints), or
  --calibrate [M]         measure it here first: M points of this sweep (default 4), one worker
  --margin F              time limit = F x the estimate + 2 min (default 1.5)
  --bin PATH              tdyn binary every node sees (default: tdyn on PATH)
  --sbatch-opt OPT        passed to both sbatch calls (repeat: --sbatch-opt=--qos=short)
  --wait                  wait for the merge job and exit with its code
  --dry-run               print the sbatch commands, submit nothing
EOF
}

SHARDS="" OUT="" CPUS=1 PARTITION="" ACCOUNT="" TIME="" SPP="" CALIBRATE="" MARGIN=1.5
BIN=$(command -v tdyn || true) WAIT=0 DRY=0
OPTS=()
while [ $# -gt 0 ]; do
    case "$1" in
    --shards) SHARDS=$2; shift 2 ;;
    --out) OUT=$2; shift 2 ;;
    --cpus) CPUS=$2; shift 2 ;;
    --partition) PARTITION=$2; shift 2 ;;
    --account) ACCOUNT=$2; shift 2 ;;
    --time) TIME=$2; shift 2 ;;
    --seconds-per-point) SPP=$2; shift 2 ;;
    --calibrate)
        if [[ ${2:-} =~ ^[0-9]+$ ]]; then CALIBRATE=$2; shift 2; else CALIBRATE=4; shift; fi ;;
    --margin) MARGIN=$2; shift 2 ;;
    --bin) BIN=$2; shift 2 ;;
    --sbatch-opt=*) OPTS+=("${1#--sbatch-opt=}"); shift ;;
    --sbatch-opt) OPTS+=("$2"); shift 2 ;;
    --wait) WAIT=1; shift ;;
    --dry-run) DRY=1; shift ;;
    -h | --help) usage; exit 0 ;;
    --) shift; break ;;
    *) echo "submit.sh: unknown option $1 (the sweep's own arguments go after --)" >&2; exit 2 ;;
    esac
done
SWEEP=("$@")

die() { echo "submit.sh: $*" >&2; exit 2; }
[[ $SHARDS =~ ^[1-9][0-9]*$ ]] || die "--shards N: a whole number from 1"
[ -n "$OUT" ] || die "--out DIR: the sweep's folder on a shared file system"
[[ $CPUS =~ ^[1-9][0-9]*$ ]] || die "--cpus C: a whole number from 1"
[ -n "$BIN" ] && [ -x "$BIN" ] || die "--bin PATH: no tdyn binary (${BIN:-none on PATH}); build it (cargo build --release) and give its path on the shared file system"
[ ${#SWEEP[@]} -gt 0 ] || die "no sweep: give the sweep's arguments after --, e.g. -- --set plant.torque_delay_cycles=0,1,2"
for a in "${SWEEP[@]}"; do
    case "$a" in
    --out | --out=* | --shard | --shard=* | --jobs | --jobs=* | --plan)
        die "$a: submit.sh sets --out, --shard and --jobs itself (use its --out and --cpus)" ;;
    esac
done
BIN=$(realpath "$BIN")
OUT=$(realpath -m "$OUT")

# The sweep's size and id, without running it (refuses a bad --set here, not on the cluster).
PLAN=$("$BIN" sweep "${SWEEP[@]}" --shard "0/$SHARDS" --plan) || die "the sweep's arguments were refused (above)"
word() { sed -n "s/.*\b$1=\([^ ]*\).*/\1/p" <<<"$PLAN"; }
POINTS=$(word points)
PER_SHARD=$(word max_shard_points)
SWEEP_ID=$(word sweep_id)

if [ -z "$TIME" ]; then
    if [ -n "$CALIBRATE" ]; then
        # Shard 0 of a split with about M points in it: points spread over the whole grid.
        K=$(((POINTS + CALIBRATE - 1) / CALIBRATE))
        CAL=$(mktemp -d)
        echo "submit.sh: calibrating on $(hostname): shard 0/$K of the sweep ($(((POINTS + K - 1) / K)) points, one worker) ..."
        LINE=$("$BIN" sweep "${SWEEP[@]}" --shard "0/$K" --jobs 1 --quiet --out "$CAL" | grep 's per point per worker') ||
            die "the calibration run failed"
        rm -rf "$CAL"
        SPP=$(sed -n 's/.* \([0-9.]*\) s per point per worker.*/\1/p' <<<"$LINE")
        echo "submit.sh: $LINE"
    fi
    [ -n "$SPP" ] || die "the time per shard: give --time MIN, --seconds-per-point S or --calibrate"
    # The busiest shard's points on its CPUs, times the margin, plus two minutes of start-up.
    TIME=$(awk -v p="$PER_SHARD" -v c="$CPUS" -v s="$SPP" -v m="$MARGIN" \
        'BEGIN { w = int((p + c - 1) / c); t = w * s * m / 60; printf "%d", (t == int(t) ? t : int(t) + 1) + 2 }')
fi
[[ $TIME =~ ^[1-9][0-9]*$ ]] || die "--time $TIME: minutes, a whole number from 1"

COMMON=(--export="ALL,TDYN_BIN=$BIN,TDYN_SWEEP_OUT=$OUT" --chdir="$PWD")
[ -n "$PARTITION" ] && COMMON+=(--partition="$PARTITION")
[ -n "$ACCOUNT" ] && COMMON+=(--account="$ACCOUNT")
COMMON+=("${OPTS[@]}")
ARRAY=(sbatch --parsable "${COMMON[@]}" --array="0-$((SHARDS - 1))" --cpus-per-task="$CPUS"
    --time="$TIME" --output="$OUT/slurm/%x-%A_%a.out" "$HERE/shard.sbatch" "${SWEEP[@]}")
echo "submit.sh: sweep $SWEEP_ID, $POINTS points in $SHARDS shards (at most $PER_SHARD each) on $CPUS CPU(s), $TIME min per shard"
if [ "$DRY" = 1 ]; then
    printf '%q ' "${ARRAY[@]}"; echo
    echo "sbatch --parsable ${COMMON[*]} --dependency=afterok:<array job> --kill-on-invalid-dep=yes --time=10 --output=$OUT/slurm/%x-%j.out $HERE/merge.sbatch"
    exit 0
fi
mkdir -p "$OUT/slurm"
JOB=$("${ARRAY[@]}")
JOB=${JOB%%;*}
MERGE=(sbatch --parsable "${COMMON[@]}" --dependency="afterok:$JOB" --kill-on-invalid-dep=yes
    --time=10 --output="$OUT/slurm/%x-%j.out")
[ "$WAIT" = 1 ] && MERGE+=(--wait)
echo "submit.sh: array job $JOB; progress: $BIN sweep status $OUT"
if [ "$WAIT" = 1 ]; then
    echo "submit.sh: waiting for the merge job ..."
    MJOB=$("${MERGE[@]}" "$HERE/merge.sbatch") || {
        rc=$?
        echo "submit.sh: the merge job failed or was cancelled (a shard failed?): logs in $OUT/slurm/" >&2
        exit "$rc"
    }
    echo "submit.sh: merge job ${MJOB%%;*} done: $OUT/sweep.csv"
else
    MJOB=$("${MERGE[@]}" "$HERE/merge.sbatch")
    echo "submit.sh: merge job ${MJOB%%;*} (after the array); result: $OUT/sweep.csv"
fi
