#!/usr/bin/env bash
# A one-node Slurm cluster on this machine, to try the Slurm path of launch.sweep and to test it.
#
#   launch/slurm_local.sh start DIR   # install if missing, configure, start; prints the SLURM_CONF to export
#   launch/slurm_local.sh stop DIR    # stop the daemons this script started in DIR (by their PIDs)
#
# Needs root and apt-get (Debian's slurmctld, slurmd, slurm-client and munge: Slurm 22.05). Everything
# the cluster writes (config, state, spool, logs, PIDs) lives under DIR, munged's socket in a /tmp folder;
# the daemons run in the foreground (-D) in the background of this shell, since the machine may have no
# service manager.
# The node is this host (`hostname -s`) with the CPUs and memory `slurmd -C` finds, in partition
# `debug`. A requeued job waits AuthInfo's cred_expire (REQUEUE_HOLD_S, 30 here, Slurm's default 120)
# before it may start again; `scontrol update JobId=<id> StartTime=now` releases it at once.
# A step told to end gets SIGKILL KillWait (5 s here, Slurm's default 30) after SIGTERM.
# SLURM_LOCAL_PORT (6817) and the next port are slurmctld's and slurmd's.
set -euo pipefail

usage() { echo "usage: $0 start|stop DIR" >&2; exit 2; }
[[ $# -eq 2 ]] || usage
action=$1
dir=$(mkdir -p "$2" && cd "$2" && pwd)
port=${SLURM_LOCAL_PORT:-6817}
hold=${REQUEUE_HOLD_S:-30}
host=$(hostname -s)

fail() { echo "slurm_local: $*" >&2; exit 1; }

stop() {
    local name pid pids=()
    for name in slurmd slurmctld munged; do  # all at once: each takes a second or two to exit
        [[ -f $dir/$name.pid ]] || continue
        pid=$(cat "$dir/$name.pid")
        kill -TERM "$pid" 2>/dev/null && pids+=("$pid")
        rm -f "$dir/$name.pid"
    done
    for pid in "${pids[@]}"; do
        for _ in $(seq 100); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
        kill -KILL "$pid" 2>/dev/null || true
    done
    if [[ -f $dir/munge.dir ]]; then
        rm -rf "$(cat "$dir/munge.dir")" "$dir/munge.dir"
    fi
}

install() {
    local missing=()
    command -v slurmctld >/dev/null || missing+=(slurmctld)
    command -v slurmd >/dev/null || missing+=(slurmd)
    command -v sbatch >/dev/null || missing+=(slurm-client)
    command -v munged >/dev/null || missing+=(munge)
    [[ ${#missing[@]} -eq 0 ]] && return
    command -v apt-get >/dev/null || fail "missing ${missing[*]} and no apt-get to install them"
    echo "slurm_local: installing ${missing[*]}" >&2
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${missing[@]}" >"$dir/apt.log" 2>&1 \
        || { DEBIAN_FRONTEND=noninteractive apt-get update -q >>"$dir/apt.log" 2>&1 &&
             DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${missing[@]}" \
                 >>"$dir/apt.log" 2>&1; } || fail "apt-get install ${missing[*]} failed; see $dir/apt.log"
}

start_munge() {
    # munged refuses a socket or key others could write, and runs as the munge user, so its folder is one that
    # user can reach (DIR's parents may be private, as pytest's are): a fresh one under /tmp, named in DIR.
    [[ -s /etc/munge/munge.key ]] || { mungekey --create --keyfile=/etc/munge/munge.key &&
                                       chown munge:munge /etc/munge/munge.key && chmod 0400 /etc/munge/munge.key; }
    munge_dir=$(mktemp -d /tmp/slurm_local_munge.XXXXXX)
    echo "$munge_dir" >"$dir/munge.dir"
    chown munge:munge "$munge_dir" && chmod 0755 "$munge_dir"
    setpriv --reuid=munge --regid=munge --init-groups munged --foreground --socket="$munge_dir/munge.socket" \
        --pid-file="$munge_dir/munged.pid" --log-file="$munge_dir/munged.log" --seed-file="$munge_dir/munged.seed" \
        >"$dir/munged.out" 2>&1 &
    echo $! >"$dir/munged.pid"
    for _ in $(seq 100); do [[ -S $munge_dir/munge.socket ]] && return; sleep 0.1; done
    fail "munged did not start; see $dir/munged.out"
}

write_conf() {
    local node
    node=$(slurmd -C | head -1)  # NodeName=<host> CPUs=.. Boards=.. ... RealMemory=..
    [[ $node == NodeName=$host* ]] || fail "slurmd -C printed '$node', not this host ($host)"
    mkdir -p "$dir/state" "$dir/spool"
    cat >"$dir/slurm.conf" <<EOF
ClusterName=local
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
SlurmctldPort=$port
SlurmdPort=$((port + 1))
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$munge_dir/munge.socket,cred_expire=$hold
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.daemon.pid
SlurmdPidFile=$dir/slurmd.daemon.pid
SlurmctldLogFile=$dir/slurmctld.log
SlurmdLogFile=$dir/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
SchedulerType=sched/backfill
MpiDefault=none
ReturnToService=2
MinJobAge=600
KillWait=5
$node State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
}

start() {
    [[ $EUID -eq 0 ]] || fail "needs root (SlurmUser=root, munged started as the munge user)"
    stop
    install
    start_munge
    write_conf
    export SLURM_CONF=$dir/slurm.conf
    slurmctld -D -c -f "$SLURM_CONF" >"$dir/slurmctld.out" 2>&1 &
    echo $! >"$dir/slurmctld.pid"
    slurmd -D -f "$SLURM_CONF" >"$dir/slurmd.out" 2>&1 &
    echo $! >"$dir/slurmd.pid"
    local state=""
    for _ in $(seq 300); do
        state=$(sinfo -h -n "$host" -o %T 2>/dev/null || true)
        [[ $state == idle ]] && { echo "export SLURM_CONF=$SLURM_CONF"; return; }
        for name in slurmctld slurmd; do
            kill -0 "$(cat "$dir/$name.pid")" 2>/dev/null || { stop; fail "$name exited; see $dir/$name.log"; }
        done
        sleep 0.2
    done
    stop
    fail "node $host not idle after 60 s (state '$state'); see $dir/slurmctld.log and $dir/slurmd.log"
}

case $action in
    start) start ;;
    stop) stop ;;
    *) usage ;;
esac
