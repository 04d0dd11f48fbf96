#!/usr/bin/env bash
# Start a one-node Slurm (munged, mariadbd, slurmdbd, slurmctld, slurmd) on loopback.
#
# Every daemon writes its PID file under $COTRAINCTL_SLURM_STATE/run; stop.sh stops them by PID.
# On success the environment clients need is written to $COTRAINCTL_SLURM_STATE/env.sh and
# printed (source it, or `eval "$(.ci/slurm/start.sh)"`). Progress goes to stderr.
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
STATE="${COTRAINCTL_SLURM_STATE:-/tmp/cotrainctl-slurm}"
CLUSTER="${COTRAINCTL_SLURM_CLUSTER:-cotrainci}"
PARTITION="${COTRAINCTL_SLURM_PARTITION:-ci}"
CTLD_PORT="${COTRAINCTL_SLURMCTLD_PORT:-16817}"
SLURMD_PORT="${COTRAINCTL_SLURMD_PORT:-16818}"
DBD_PORT="${COTRAINCTL_SLURMDBD_PORT:-16819}"
DB_PORT="${COTRAINCTL_SLURM_DB_PORT:-16306}"
GPUS="${COTRAINCTL_SLURM_FAKE_GPUS:-2}"
CPUS="$(nproc)"
# Leave the machine 2 GiB; Slurm refuses jobs that ask for more than RealMemory.
MEMORY_MB="$(awk '/MemTotal/ {m = int($2 / 1024) - 2048; print (m > 1024 ? m : 1024)}' /proc/meminfo)"
USER_NAME="$(id -un)"
DB_PASS="cotrainci"
MUNGE_SOCKET="$STATE/munge/munge.socket"

log() { echo "start.sh: $*" >&2; }
die() { echo "start.sh: error: $*" >&2; exit 1; }

alive() {  # alive NAME: whether the daemon with pid file run/NAME.pid is running
    local pidfile="$STATE/run/$1.pid"
    [ -s "$pidfile" ] && kill -0 "$(cat "$pidfile")" 2>/dev/null
}

wait_for() {  # wait_for SECONDS DESCRIPTION COMMAND...
    local seconds="$1" what="$2"; shift 2
    local deadline=$((SECONDS + seconds))
    until "$@" >/dev/null 2>&1; do
        [ $SECONDS -lt $deadline ] || die "timed out after ${seconds}s waiting for $what (logs: $STATE/log)"
        sleep 0.5
    done
}

port_busy() {  # port_busy PORT: whether something listens on 127.0.0.1:PORT
    (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null
}

claim_port() {  # claim_port PORT DAEMON: fail clearly when another process holds the port
    if port_busy "$1"; then
        die "port $1 for $2 is already in use (another CI Slurm? stop it with its state folder: COTRAINCTL_SLURM_STATE=... .ci/slurm/stop.sh, or set COTRAINCTL_SLURM*_PORT)"
    fi
}

render() {  # render TEMPLATE OUTPUT
    sed -e "s|@STATE@|$STATE|g" -e "s|@CLUSTER@|$CLUSTER|g" -e "s|@PARTITION@|$PARTITION|g" \
        -e "s|@CTLD_PORT@|$CTLD_PORT|g" -e "s|@SLURMD_PORT@|$SLURMD_PORT|g" \
        -e "s|@DBD_PORT@|$DBD_PORT|g" -e "s|@DB_PORT@|$DB_PORT|g" -e "s|@DB_PASS@|$DB_PASS|g" \
        -e "s|@USER@|$USER_NAME|g" -e "s|@CPUS@|$CPUS|g" -e "s|@MEMORY_MB@|$MEMORY_MB|g" \
        -e "s|@GPUS@|$GPUS|g" -e "s|@LAST_GPU@|$((GPUS - 1))|g" "$1" > "$2"
}

[ "$(id -u)" -eq 0 ] || die "the CI Slurm runs its daemons as root; run start.sh as root"
command -v slurmctld >/dev/null || die "slurmctld not found; run .ci/slurm/install.sh first"
[ "$GPUS" -ge 1 ] || die "COTRAINCTL_SLURM_FAKE_GPUS must be >= 1, got $GPUS"

for daemon_port in "mariadbd $DB_PORT" "slurmdbd $DBD_PORT" "slurmctld $CTLD_PORT" \
    "slurmd $SLURMD_PORT"; do
    read -r daemon port <<< "$daemon_port"
    [ -s "$STATE/run/$daemon.pid" ] && kill -0 "$(cat "$STATE/run/$daemon.pid")" 2>/dev/null \
        || claim_port "$port" "$daemon"
done

mkdir -p "$STATE"/{run,log,ctld,slurmd,etc,dev,munge,mysql}
chmod 755 "$STATE"
export SLURM_CONF="$STATE/etc/slurm.conf"

# --- configuration ----------------------------------------------------------------------------
render "$HERE/slurm.conf.in" "$STATE/etc/slurm.conf"
render "$HERE/gres.conf.in" "$STATE/etc/gres.conf"
render "$HERE/slurmdbd.conf.in" "$STATE/etc/slurmdbd.conf"
chmod 600 "$STATE/etc/slurmdbd.conf"
for ((i = 0; i < GPUS; i++)); do
    [ -c "$STATE/dev/nvidia$i" ] || mknod "$STATE/dev/nvidia$i" c 195 "$i"
done

# --- munge --------------------------------------------------------------------------------------
if ! alive munged; then
    # munged refuses a socket directory others can write to; 711 lets clients reach the socket.
    chmod 711 "$STATE/munge"
    [ -s "$STATE/munge/munge.key" ] || mungekey --create --keyfile="$STATE/munge/munge.key"
    chmod 600 "$STATE/munge/munge.key"
    log "starting munged"
    munged --force --socket="$MUNGE_SOCKET" --key-file="$STATE/munge/munge.key" \
        --pid-file="$STATE/run/munged.pid" --log-file="$STATE/log/munged.log" \
        --seed-file="$STATE/munge/munge.seed"
fi
wait_for 20 "munged" munge --socket="$MUNGE_SOCKET" -n

# --- mariadb ------------------------------------------------------------------------------------
DB_SOCKET="$STATE/mysql/mysqld.sock"
if ! alive mariadbd; then
    if [ ! -d "$STATE/mysql/data/mysql" ]; then
        log "initialising the accounting database"
        mariadb-install-db --no-defaults --user=root --datadir="$STATE/mysql/data" \
            --auth-root-authentication-method=socket > "$STATE/log/mariadb-install.log" 2>&1 \
            || die "mariadb-install-db failed (see $STATE/log/mariadb-install.log)"
    fi
    log "starting mariadbd on 127.0.0.1:$DB_PORT"
    nohup mariadbd --no-defaults --user=root --datadir="$STATE/mysql/data" \
        --socket="$DB_SOCKET" --port="$DB_PORT" --bind-address=127.0.0.1 \
        --pid-file="$STATE/run/mariadbd.pid" --log-error="$STATE/log/mariadbd.log" \
        --innodb-buffer-pool-size=64M > /dev/null 2>&1 &
fi
wait_for 60 "mariadbd" mariadb-admin --no-defaults --socket="$DB_SOCKET" ping
mariadb --no-defaults --socket="$DB_SOCKET" -u root <<SQL
CREATE DATABASE IF NOT EXISTS slurm_acct_db;
CREATE USER IF NOT EXISTS 'slurm'@'127.0.0.1' IDENTIFIED BY '$DB_PASS';
CREATE USER IF NOT EXISTS 'slurm'@'localhost' IDENTIFIED BY '$DB_PASS';
GRANT ALL ON slurm_acct_db.* TO 'slurm'@'127.0.0.1';
GRANT ALL ON slurm_acct_db.* TO 'slurm'@'localhost';
FLUSH PRIVILEGES;
SQL

# --- slurmdbd -----------------------------------------------------------------------------------
if ! alive slurmdbd; then
    log "starting slurmdbd on 127.0.0.1:$DBD_PORT"
    slurmdbd  # reads slurmdbd.conf next to $SLURM_CONF; daemonises, writes run/slurmdbd.pid
fi
wait_for 60 "slurmdbd" sacctmgr -n list cluster
sacctmgr -n list cluster format=cluster%40 | grep -qw "$CLUSTER" \
    || sacctmgr -i add cluster "$CLUSTER" > /dev/null

# --- slurmctld and slurmd -----------------------------------------------------------------------
if ! alive slurmctld; then
    log "starting slurmctld on 127.0.0.1:$CTLD_PORT"
    slurmctld -f "$STATE/etc/slurm.conf"
fi
wait_for 60 "slurmctld" scontrol ping
if ! alive slurmd; then
    log "starting slurmd (node localhost) on port $SLURMD_PORT"
    slurmd -f "$STATE/etc/slurm.conf" -N localhost
fi

node_idle() { sinfo -h -n localhost -o '%t' | grep -Eq '^(idle|mix|alloc)'; }
wait_for 90 "node localhost to become idle" node_idle
wait_for 60 "sacct" sacct -n -X -S now-1minutes

cat > "$STATE/env.sh" <<ENV
export SLURM_CONF=$SLURM_CONF
export COTRAINCTL_SLURM_PARTITION=$PARTITION
export COTRAINCTL_SLURM_STATE=$STATE
ENV
log "slurm is up: partition $PARTITION, $CPUS cpus, ${MEMORY_MB} MB, $GPUS fake gpus"
cat "$STATE/env.sh"
