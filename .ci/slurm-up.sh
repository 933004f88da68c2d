#!/usr/bin/env bash
# A one-node Slurm cluster on localhost for tests/slurm.rs: installs Debian's slurm-wlm and
# munge (if missing), writes /etc/slurm/slurm.conf for this host, creates the munge key,
# starts munged, slurmctld and slurmd as root, and waits until `sinfo` shows the node idle.
#
# Idempotent: packages, key and config are only created when missing or different, and
# daemons already running are left alone (a node left DOWN/DRAIN is resumed). Needs root.
# Accounting is off (no slurmdbd): finished jobs stay visible to `scontrol show job` and
# `squeue --states=all` for MinJobAge seconds.
set -euo pipefail

log() { echo "slurm-up: $*" >&2; }
die() {
    log "error: $*"
    for f in /var/log/slurm/slurmctld.log /var/log/slurm/slurmd.log /var/log/munge/munged.log; do
        if [ -f "$f" ]; then
            echo "---- last lines of $f" >&2
            tail -n 20 "$f" >&2 || true
        fi
    done
    exit 1
}

[ "$(id -u)" = 0 ] || die "must run as root (it installs packages and starts the Slurm daemons)"

host="$(hostname -s)"
[ -n "$host" ] || die "hostname -s printed nothing"

# 1. Packages.
if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null || ! command -v sbatch >/dev/null ||
    ! command -v munged >/dev/null; then
    log "installing slurm-wlm and munge"
    export DEBIAN_FRONTEND=noninteractive
    ok=""
    for i in 1 2 3; do
        if apt-get update -qq && apt-get install -y -qq --no-install-recommends slurm-wlm munge >/dev/null; then
            ok=1
            break
        fi
        log "apt-get failed (try $i of 3); retrying in 5 s"
        sleep 5
    done
    [ -n "$ok" ] || die "cannot install slurm-wlm and munge with apt-get"
fi

# 2. Munge key and daemon.
mkdir -p /etc/munge /var/lib/munge /var/log/munge /run/munge
if [ ! -s /etc/munge/munge.key ]; then
    log "creating /etc/munge/munge.key"
    if command -v mungekey >/dev/null; then
        mungekey --create --force --keyfile=/etc/munge/munge.key
    else
        dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
    fi
fi
if id munge >/dev/null 2>&1; then
    chown munge:munge /etc/munge /etc/munge/munge.key /var/lib/munge /var/log/munge /run/munge
fi
chmod 0700 /etc/munge
chmod 0400 /etc/munge/munge.key
if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
    log "starting munged"
    if id munge >/dev/null 2>&1; then
        runuser -u munge -- /usr/sbin/munged --force || die "munged did not start"
    else
        /usr/sbin/munged --force || die "munged did not start"
    fi
    for _ in $(seq 1 50); do
        munge -n 2>/dev/null | unmunge >/dev/null 2>&1 && break
        sleep 0.2
    done
    munge -n | unmunge >/dev/null || die "munge does not work (munge -n | unmunge failed)"
fi

# 3. slurm.conf for this host, from what slurmd detects (CPUs, sockets, memory).
mkdir -p /etc/slurm /var/spool/slurmctld /var/spool/slurmd /var/log/slurm /run/slurm
node="$(slurmd -C 2>/dev/null | grep '^NodeName=' | head -n 1)" || true
[ -n "$node" ] || die "slurmd -C did not describe this node"
node="$(echo "$node" | sed -E "s/^NodeName=[^ ]+/NodeName=$host/; s/ UpTime=.*//")"
conf="$(
    cat <<EOF
# Written by .ci/slurm-up.sh: a one-node cluster on $host for tests.
ClusterName=hangar-ci
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
MpiDefault=none
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
ReturnToService=2
SlurmctldPidFile=/run/slurm/slurmctld.pid
SlurmdPidFile=/run/slurm/slurmd.pid
SlurmdSpoolDir=/var/spool/slurmd
StateSaveLocation=/var/spool/slurmctld
SlurmctldLogFile=/var/log/slurm/slurmctld.log
SlurmdLogFile=/var/log/slurm/slurmd.log
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
# Finished jobs stay visible to scontrol/squeue for 10 minutes (no slurmdbd here).
MinJobAge=600
KillWait=5
InactiveLimit=0
SlurmctldTimeout=30
SlurmdTimeout=60
$node State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
)"
restart=""
if [ ! -f /etc/slurm/slurm.conf ] || [ "$(cat /etc/slurm/slurm.conf)" != "$conf" ]; then
    log "writing /etc/slurm/slurm.conf"
    printf '%s\n' "$conf" >/etc/slurm/slurm.conf
    restart=1
fi

running() { pgrep -x "$1" >/dev/null 2>&1; }

stop() {
    local pids
    pids="$(pgrep -x "$1" || true)"
    if [ -n "$pids" ]; then
        log "stopping $1 (config changed)"
        # shellcheck disable=SC2086
        kill $pids 2>/dev/null || true
        for _ in $(seq 1 50); do
            running "$1" || return 0
            sleep 0.2
        done
        # shellcheck disable=SC2086
        kill -9 $pids 2>/dev/null || true
    fi
}

if [ -n "$restart" ]; then
    stop slurmd
    stop slurmctld
fi

# 4. Daemons.
if ! running slurmctld; then
    log "starting slurmctld"
    /usr/sbin/slurmctld || die "slurmctld did not start"
fi
for _ in $(seq 1 50); do
    scontrol ping 2>/dev/null | grep -q 'is UP' && break
    sleep 0.2
done
scontrol ping 2>/dev/null | grep -q 'is UP' || die "slurmctld does not answer (scontrol ping)"
if ! scontrol show slurmd >/dev/null 2>&1; then
    # Not answering: still exiting (wait for it), or not running (start it).
    for _ in $(seq 1 25); do
        running slurmd || break
        sleep 0.2
    done
    if ! running slurmd; then
        log "starting slurmd"
        /usr/sbin/slurmd || die "slurmd did not start"
    fi
    for _ in $(seq 1 50); do
        scontrol show slurmd >/dev/null 2>&1 && break
        sleep 0.2
    done
    scontrol show slurmd >/dev/null 2>&1 || die "slurmd does not answer (scontrol show slurmd)"
fi

# 5. Wait for the node to be idle (resume it if an earlier run left it down or drained).
state=""
for i in $(seq 1 60); do
    state="$(sinfo -h -n "$host" -o '%T' 2>/dev/null | head -n 1 || true)"
    case "$state" in
        idle | mixed | allocated | completing) break ;;
        down* | drain* | drained* | fail*)
            if [ $((i % 5)) = 1 ]; then
                log "node $host is $state; resuming it"
                scontrol update NodeName="$host" State=RESUME 2>/dev/null || true
            fi
            ;;
    esac
    sleep 0.5
done
case "$state" in
    idle | mixed | allocated | completing) ;;
    *) die "node $host is not idle after 30 s (sinfo says '${state:-nothing}')" ;;
esac
log "ready: node $host is $state (partition debug)"
