#!/usr/bin/env bash
# Stop the one-node CI Slurm started by start.sh: cancel its jobs, then stop each daemon by PID.
set -uo pipefail

STATE="${COTRAINCTL_SLURM_STATE:-/tmp/cotrainctl-slurm}"
export SLURM_CONF="$STATE/etc/slurm.conf"

log() { echo "stop.sh: $*" >&2; }

stop_pid() {  # stop_pid NAME: TERM the pid in run/NAME.pid, KILL it after 20 s
    local pidfile="$STATE/run/$1.pid" pid
    [ -s "$pidfile" ] || return 0
    pid="$(cat "$pidfile")"
    if kill -0 "$pid" 2>/dev/null; then
        log "stopping $1 (pid $pid)"
        kill -TERM "$pid"
        for _ in $(seq 1 40); do
            kill -0 "$pid" 2>/dev/null || break
            sleep 0.5
        done
        if kill -0 "$pid" 2>/dev/null; then
            log "$1 (pid $pid) ignored TERM; sending KILL"
            kill -KILL "$pid"
        fi
    fi
    rm -f "$pidfile"
}

if [ -s "$STATE/run/slurmctld.pid" ] && kill -0 "$(cat "$STATE/run/slurmctld.pid")" 2>/dev/null; then
    jobs="$(squeue -h -o '%A' 2>/dev/null | sort -u)"
    if [ -n "$jobs" ]; then
        log "cancelling jobs: $(echo $jobs)"
        # shellcheck disable=SC2086
        scancel $jobs
        for _ in $(seq 1 40); do
            [ -z "$(squeue -h -o '%A' 2>/dev/null)" ] && break
            sleep 0.5
        done
    fi
fi

for daemon in slurmd slurmctld slurmdbd mariadbd munged; do
    stop_pid "$daemon"
done
log "stopped"
