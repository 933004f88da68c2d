#!/usr/bin/env bash
# A one-node Slurm cluster on localhost for tests/slurm.rs, with accounting: installs
# Debian's slurm-wlm, munge, slurmdbd and mariadb-server (if missing), writes
# /etc/slurm/slurm.conf and slurmdbd.conf for this host, creates the munge key, starts
# munged, MariaDB (a database and user for slurmdbd), slurmdbd, slurmctld and slurmd as
# root, registers the cluster, and waits until `sinfo` shows the node idle.
#
# Idempotent: packages, key and config are only created when missing or different, and
# daemons already running are left alone (a node left DOWN/DRAIN is resumed). Needs root.
# Finished jobs stay visible to `scontrol show job` and `squeue --states=all` for
# MinJobAge seconds, and to `sacct` (slurmdbd) for good.
set -euo pipefail

log() { echo "slurm-up: $*" >&2; }
die() {
    log "error: $*"
    for f in /var/log/slurm/slurmctld.log /var/log/slurm/slurmd.log /var/log/slurm/slurmdbd.log \
        /var/log/mysql/hangar-ci.err /var/log/munge/munged.log; do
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
    ! command -v munged >/dev/null || ! command -v slurmdbd >/dev/null || ! command -v mariadbd >/dev/null; then
    log "installing slurm-wlm, munge, slurmdbd and mariadb-server"
    export DEBIAN_FRONTEND=noninteractive
    ok=""
    for i in 1 2 3; do
        if apt-get update -qq && apt-get install -y -qq --no-install-recommends slurm-wlm munge slurmdbd \
            mariadb-server >/dev/null; then
            ok=1
            break
        fi
        log "apt-get failed (try $i of 3); retrying in 5 s"
        sleep 5
    done
    [ -n "$ok" ] || die "cannot install slurm-wlm, munge, slurmdbd and mariadb-server with apt-get"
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

# 3. MariaDB for slurmdbd: a server on the local socket only, a database user for it.
mkdir -p /run/mysqld /var/log/mysql
chown mysql:mysql /run/mysqld /var/log/mysql
if [ ! -d /var/lib/mysql/mysql ]; then
    log "initialising the MariaDB data directory"
    mariadb-install-db --user=mysql --datadir=/var/lib/mysql >/dev/null || die "mariadb-install-db failed"
fi
if ! mariadb-admin --protocol=socket ping >/dev/null 2>&1; then
    log "starting MariaDB"
    setsid /usr/sbin/mariadbd --user=mysql --skip-networking --log-error=/var/log/mysql/hangar-ci.err \
        </dev/null >/dev/null 2>&1 &
    for _ in $(seq 1 100); do
        mariadb-admin --protocol=socket ping >/dev/null 2>&1 && break
        sleep 0.2
    done
    mariadb-admin --protocol=socket ping >/dev/null 2>&1 || die "MariaDB does not answer (mariadb-admin ping)"
fi
dbpass=hangar-ci-accounting
mariadb --protocol=socket -e "CREATE USER IF NOT EXISTS 'slurm'@'localhost' IDENTIFIED BY '$dbpass';
    GRANT ALL ON slurm_acct_db.* TO 'slurm'@'localhost';" || die "cannot create the slurmdbd database user"

# 4. slurmdbd.conf (secret: root-only) and the accounting daemon.
mkdir -p /etc/slurm /var/log/slurm /run/slurm
dbdconf="$(
    cat <<EOF
# Written by .ci/slurm-up.sh: accounting for the one-node test cluster.
AuthType=auth/munge
DbdHost=localhost
SlurmUser=root
PidFile=/run/slurm/slurmdbd.pid
LogFile=/var/log/slurm/slurmdbd.log
StorageType=accounting_storage/mysql
StorageHost=localhost
StorageUser=slurm
StoragePass=$dbpass
StorageLoc=slurm_acct_db
EOF
)"
dbdrestart=""
if [ ! -f /etc/slurm/slurmdbd.conf ] || [ "$(cat /etc/slurm/slurmdbd.conf)" != "$dbdconf" ]; then
    log "writing /etc/slurm/slurmdbd.conf"
    (umask 077 && printf '%s\n' "$dbdconf" >/etc/slurm/slurmdbd.conf)
    dbdrestart=1
fi
chmod 0600 /etc/slurm/slurmdbd.conf

# 5. slurm.conf for this host, from what slurmd detects (CPUs, sockets, memory).
mkdir -p /etc/slurm /var/spool/slurmctld /var/spool/slurmd /var/log/slurm /run/slurm
node="$(slurmd -C 2>/dev/null | grep '^NodeName=' | head -n 1)" || true
[ -n "$node" ] || die "slurmd -C did not describe this node"
# The node offers 16 job slots whatever its cores (config_overrides below): test jobs are
# tiny, and Slurm starts at most one wave of tasks a second on a node, so a fan-out of
# hundreds of them is bound by slots, not by the CPU.
node="$(echo "$node" | sed -E "s/^NodeName=[^ ]+/NodeName=$host/; s/ UpTime=.*//;
    s/ (CPUs|Boards|SocketsPerBoard|CoresPerSocket|ThreadsPerCore)=[0-9]+//g; s/^(NodeName=[^ ]+)/\1 CPUs=16/")"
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
AccountingStorageType=accounting_storage/slurmdbd
AccountingStorageHost=localhost
# MaxRSS per step, sampled every second (short test jobs end between samples otherwise).
JobAcctGatherType=jobacct_gather/linux
JobAcctGatherFrequency=task=1
JobCompType=jobcomp/none
# Finished jobs stay visible to scontrol/squeue for 10 minutes; sacct has them after that.
MinJobAge=600
# Room for the submission bench's 10,000 jobs twice over while they are remembered.
MaxJobCount=50000
MaxArraySize=1001
# Start ready tasks as jobs end rather than every few seconds.
SchedulerParameters=batch_sched_delay=0,sched_min_interval=0
SlurmdParameters=config_overrides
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

if [ -n "$restart" ] || [ -n "$dbdrestart" ]; then
    stop slurmd
    stop slurmctld
fi
if [ -n "$dbdrestart" ]; then
    stop slurmdbd
fi

# 6. Daemons: slurmdbd first (slurmctld registers with it), then the cluster in it.
if ! running slurmdbd; then
    log "starting slurmdbd"
    /usr/sbin/slurmdbd || die "slurmdbd did not start"
fi
for _ in $(seq 1 100); do
    sacctmgr -n -P show cluster >/dev/null 2>&1 && break
    sleep 0.2
done
sacctmgr -n -P show cluster >/dev/null 2>&1 || die "slurmdbd does not answer (sacctmgr show cluster)"
if ! sacctmgr -n -P show cluster format=cluster 2>/dev/null | grep -qx hangar-ci; then
    log "registering cluster hangar-ci with slurmdbd"
    sacctmgr -i add cluster hangar-ci >/dev/null || die "sacctmgr add cluster failed"
fi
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

# 7. Wait for the node to be idle (resume it if an earlier run left it down or drained).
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
