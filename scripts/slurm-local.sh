#!/usr/bin/env bash
# A one-node Slurm on this machine, for the Slurm integration test and for trying
# `delayrl sweep --slurm` by hand. Needs root (there is no systemd: the daemons are started
# by hand, in the background).
#
#   bash scripts/slurm-local.sh start    # install (Debian's slurm-wlm, munge), configure, start, wait for the node
#   bash scripts/slurm-local.sh stop     # stop the daemons
#   bash scripts/slurm-local.sh status   # sinfo
#
# The configuration: one node (this host, CPUs = the core count), one partition `debug`,
# proctrack/linuxproc and task/none (no cgroups), no accounting database (sacct has
# nothing to report; delayrl records failures in the sweep directory itself).
set -euo pipefail
what=${1:-start}
state=/var/lib/delayrl-slurm
conf=/etc/slurm/slurm.conf

stop() {
    for d in slurmd slurmctld munged; do
        pkill -x "$d" 2>/dev/null || true
    done
    for _ in $(seq 50); do
        pgrep -x slurmd >/dev/null || pgrep -x slurmctld >/dev/null || pgrep -x munged >/dev/null || return 0
        sleep 0.1
    done
}

case "$what" in
stop)
    stop
    echo "slurm-local: stopped"
    exit 0
    ;;
status)
    sinfo
    exit 0
    ;;
start) ;;
*)
    echo "usage: bash scripts/slurm-local.sh start|stop|status" >&2
    exit 2
    ;;
esac

if [ "$(id -u)" != 0 ]; then
    echo "slurm-local: needs root to install and start Slurm" >&2
    exit 3
fi
if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null || ! command -v munged >/dev/null; then
    echo "slurm-local: installing slurm-wlm and munge from Debian"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge >/dev/null
fi
stop

host=$(hostname -s)
cpus=$(nproc)
mkdir -p /etc/slurm /etc/munge /run/munge /var/log/munge /var/lib/munge "$state/ctld" "$state/d" /var/log/slurm
if [ ! -s /etc/munge/munge.key ]; then
    dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
fi
chown -R munge:munge /etc/munge /run/munge /var/log/munge /var/lib/munge 2>/dev/null || true
chmod 0700 /etc/munge /var/log/munge /var/lib/munge
chmod 0400 /etc/munge/munge.key
chmod 0755 /run/munge

cat >"$conf" <<CONF
# Written by delayrl's scripts/slurm-local.sh: a one-node cluster on this host.
ClusterName=delayrl-local
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$state/ctld
SlurmdSpoolDir=$state/d
SlurmctldPidFile=$state/slurmctld.pid
SlurmdPidFile=$state/slurmd.pid
SlurmctldLogFile=/var/log/slurm/slurmctld.log
SlurmdLogFile=/var/log/slurm/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
MpiDefault=none
ReturnToService=2
SchedulerType=sched/backfill
SchedulerParameters=sched_interval=1
MinJobAge=300
KillWait=2
InactiveLimit=0
SlurmctldTimeout=30
SlurmdTimeout=30
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
cat >/etc/slurm/cgroup.conf <<CONF
# No cgroups here: proctrack/linuxproc and task/none need none.
CgroupPlugin=autodetect
IgnoreSystemd=yes
CONF

su -s /bin/sh munge -c "munged --force" 2>/dev/null || munged --force
# -c: start with an empty queue, not the jobs a previous start left behind.
slurmctld -c
slurmd
for _ in $(seq 300); do
    if sinfo -h -o "%T" 2>/dev/null | grep -qx "idle"; then
        echo "slurm-local: node $host idle ($cpus CPUs), partition debug"
        exit 0
    fi
    sleep 0.2
done
echo "slurm-local: the node did not come up; the logs:" >&2
tail -n 20 /var/log/slurm/slurmctld.log /var/log/slurm/slurmd.log >&2 || true
exit 1
