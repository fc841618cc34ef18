#!/usr/bin/env bash
# A real single-node Slurm on this machine, for tests/tests/slurm.rs (CI calls it from .ci/run;
# a developer can run it too). As root, without systemd: installs Debian's slurm-wlm and munge
# if they are missing, writes a minimal slurm.conf for this host into $TDYN_SLURM_DIR (default
# /var/spool/tdyn-slurm; the system's /etc/slurm is left alone), starts munged, slurmctld and
# slurmd, and waits until the node is idle. A second run finds the cluster up and does
# nothing; a run after a change of the host (CPUs, memory) restarts the daemons it started.
#
# Then point Slurm's commands at the configuration:
#     export SLURM_CONF=/var/spool/tdyn-slurm/slurm.conf
# Stop it: deploy/slurm/ci-stop.sh.
set -euo pipefail

DIR=${TDYN_SLURM_DIR:-/var/spool/tdyn-slurm}
CONF=$DIR/slurm.conf
export SLURM_CONF=$CONF

if [ "$(id -u)" != 0 ]; then
    echo "ci-start.sh: run it as root (it installs packages and starts slurmctld, slurmd, munged)" >&2
    exit 2
fi

if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null ||
    ! command -v munged >/dev/null || ! command -v sbatch >/dev/null; then
    echo "ci-start.sh: apt-get install slurm-wlm munge"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge >/dev/null
fi

HOST=$(hostname -s)
# The node as slurmd sees it (CPUs, sockets, cores, threads, memory); RealMemory a little
# below the measure, so that a few MB less at the next start do not drain the node.
NODE=$(slurmd -C | head -n1)
MEM=$(sed -n 's/.*RealMemory=\([0-9]*\).*/\1/p' <<<"$NODE")
NODE=$(sed -e "s/^NodeName=[^ ]*/NodeName=$HOST/" -e "s/RealMemory=[0-9]*/RealMemory=$((MEM * 9 / 10))/" <<<"$NODE")

mkdir -p "$DIR/ctld" "$DIR/d" "$DIR/log"
NEW=$(mktemp)
cat >"$NEW" <<EOF
# Written by deploy/slurm/ci-start.sh: one node, one partition, no accounting, no cgroups.
ClusterName=tdyn-ci
SlurmctldHost=$HOST
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$DIR/ctld
SlurmdSpoolDir=$DIR/d
SlurmctldPidFile=$DIR/slurmctld.pid
SlurmdPidFile=$DIR/slurmd.pid
SlurmctldLogFile=$DIR/log/slurmctld.log
SlurmdLogFile=$DIR/log/slurmd.log
SlurmctldPort=6817
SlurmdPort=6818
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
MpiDefault=none
ReturnToService=2
SlurmdTimeout=300
InactiveLimit=0
MinJobAge=300
KillWait=30
Waittime=0
$NODE State=UNKNOWN
PartitionName=tdyn Nodes=$HOST Default=YES MaxTime=INFINITE State=UP
EOF

running() { [ -s "$1" ] && kill -0 "$(cat "$1" 2>/dev/null)" 2>/dev/null; }

node_state() { sinfo -h -n "$HOST" -o %T 2>/dev/null | head -n1; }

if cmp -s "$NEW" "$CONF" && running "$DIR/slurmctld.pid" && running "$DIR/slurmd.pid"; then
    rm -f "$NEW"
    case "$(node_state)" in
    idle* | mixed* | allocated*)
        echo "ci-start.sh: Slurm already up ($HOST $(node_state)); SLURM_CONF=$CONF"
        exit 0
        ;;
    esac
else
    # Our own daemons only (their pid files), before a new configuration.
    for d in slurmd slurmctld; do
        if running "$DIR/$d.pid"; then
            kill "$(cat "$DIR/$d.pid")"
            for _ in $(seq 50); do running "$DIR/$d.pid" || break; sleep 0.2; done
        fi
    done
    mv "$NEW" "$CONF"
    chmod 644 "$CONF"
fi

# munge: a key (made once), the daemon as the munge user.
if [ ! -s /etc/munge/munge.key ]; then
    if command -v mungekey >/dev/null; then
        mungekey --create --keyfile=/etc/munge/munge.key
    else
        dd if=/dev/urandom bs=1 count=1024 of=/etc/munge/munge.key status=none
    fi
fi
chown munge:munge /etc/munge/munge.key
chmod 400 /etc/munge/munge.key
mkdir -p /run/munge /var/log/munge /var/lib/munge
chown munge:munge /run/munge /var/log/munge /var/lib/munge
if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
    runuser -u munge -- /usr/sbin/munged
    for _ in $(seq 50); do munge -n 2>/dev/null | unmunge >/dev/null 2>&1 && break; sleep 0.2; done
fi
munge -n | unmunge >/dev/null || { echo "ci-start.sh: munged does not answer" >&2; exit 1; }

running "$DIR/slurmctld.pid" || slurmctld -f "$CONF"
running "$DIR/slurmd.pid" || slurmd -f "$CONF"

# Wait for the node (slurmd registers within seconds; a loaded machine may take longer).
for _ in $(seq 120); do
    case "$(node_state)" in
    idle* | mixed* | allocated*)
        echo "ci-start.sh: Slurm up ($HOST $(node_state), $(sed 's/^NodeName=[^ ]* //' <<<"$NODE")); SLURM_CONF=$CONF"
        exit 0
        ;;
    down* | drain*)
        scontrol update NodeName="$HOST" State=RESUME 2>/dev/null || true
        ;;
    esac
    sleep 1
done
echo "ci-start.sh: the node did not become idle (state: $(node_state)); logs in $DIR/log:" >&2
tail -n 20 "$DIR/log/slurmctld.log" "$DIR/log/slurmd.log" >&2 || true
exit 1
