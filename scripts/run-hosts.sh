#!/usr/bin/env bash
# Run an experiment with the real daemons on separate hosts, started over ssh.
#
#   scripts/run-hosts.sh [--dry-run] [--web [ADDR]] [--web-db FILE] [--set KEY=VALUE]... FILE
#
# `--set` overrides keys of FILE as in run-local.sh (FILE is resolved with them first, and
# that is what every host gets). The progress line shows the elapsed time only: the
# controller's trace is on its host until the end.
#
# Each node runs on the host named in `[nodes.<role>] host` (no host: this machine, without
# ssh) and listens on `[nodes.<role>] address`, which must be an address of that host that
# the others can reach (port 0: a fixed default, 47001 plant, 47002 sensor, 47003 controller,
# 47004 actuator, 47005 supervisor, so firewalls can be opened in advance). The script:
#   1. copies FILE (key-file made absolute) to NCS_REMOTE_DIR on every host (scp);
#   2. starts `clocksync serve` on the reference node's host (`[clock] reference`), on its
#      node address's IP, port NCS_CLOCK_PORT (47000); then plant-sim, actuator-node,
#      controller-node and sensor-node, each on its host with `--clock-server` and the others'
#      addresses (with `[controller.servo] supervision = "remote"` also supervisor-node, on
#      `[nodes.supervisor] host`, before the controller that sends it the servo's state);
#      waits for every announce line (they come back through ssh);
#   3. runs `ncs start` ON the reference node's host: the epoch is read from CLOCK_MONOTONIC
#      there, and only there is that reference time;
#   4. waits for the run to end, stops whatever is left (TERM via the pid file each remote
#      command writes, then the ssh clients), copies every host's outputs back into
#      runs/<name>-<stamp>/ (scp) and runs `ncs report` here. A process that dies during the
#      run fails it as in run-local.sh: the others are stopped the same way, the outputs
#      collected, and the report says FAILED and which process died (the time it died is the
#      one its trace shows: the clock of this host is not reference time).
#
# What ends with this script: every remote daemon is started with NCS_EXIT_WITH_PARENT set to
# its sshd session (the remote command's parent), so it gets SIGTERM when that session ends,
# which is when the ssh connection goes; each ssh client runs under `setpriv --pdeathsig TERM`
# (util-linux) when this host has it, so a script killed with SIGKILL takes its ssh clients,
# hence the connections and the remote daemons, with it. Without setpriv the ssh clients
# survive such a script, and with them the remote daemons until their run ends (the clock
# server until it is stopped by hand: `kill $(cat NCS_REMOTE_DIR/clocksync.pid)` on its host).
# No relay is started: the network between the hosts is the real one. To emulate `[network]`
# on it, apply kernel netem with scripts/netem.sh on each sending host (docs/deployment.md).
#
# `--web [ADDR]` also starts the web service, `ncs-web serve`, on the reference node's host
# (like `ncs start`: its run control is stamped with the reference clock), listening on ADDR
# (default: the reference node's IP, port 8080), with commands to the controller and the
# actuator and the controller's and the actuator's telemetry to port NCS_WEB_TELEMETRY_PORT
# (47100) of the same IP. The user database is `--web-db FILE`, a path on that host; with the reference node on
# this host it defaults as for run-local.sh (NCS_WEB_DB, else the run root's web.sqlite).
# The service must list at least one user (`ncs-web user list`, over ssh when remote).
#
# --dry-run prints every command it would run (ssh, scp, the daemons, ncs start/report) and
# runs none, apart from `ncs validate` of FILE here.
#
# Exit codes (docs/exit-codes.md): 0 run and report done; 1 a process failed; 64 bad usage; 69
# a binary is missing here; 78 FILE missing or invalid; 130/143 interrupted.
#
# Environment (all optional):
#   NCS_BIN_DIR     the binaries' directory on EVERY host (default: this checkout's
#                   target/release, so the same path must hold them on each host)
#   NCS_LOCAL_BIN_DIR  where `ncs` is HERE, for `ncs validate` and `ncs report` (default: this
#                   checkout's target/release)
#   NCS_REMOTE_DIR  working directory on each host (default /tmp/ncs-hosts-<name>-<stamp>)
#   NCS_CLOCK_PORT  the clock server's port (47000)
#   NCS_SSH         ssh command (default: ssh -o BatchMode=yes); NCS_SCP likewise (scp -q -o
#                   BatchMode=yes)
#   NCS_RUN_ROOT, NCS_START_LEAD, NCS_ANNOUNCE_TIMEOUT, NCS_RUN_MARGIN, NCS_RUN_NO_REPORT as for
#   run-local.sh.
set -uo pipefail

ROOT=$(cd "$(dirname "$0")/.." && pwd)
LAUNCH_TAG=run-hosts
# shellcheck source=lib/launch.sh
. "$ROOT/scripts/lib/launch.sh"

launch_take_sets "$@"
set -- "${LAUNCH_ARGS[@]+"${LAUNCH_ARGS[@]}"}"
DRY_RUN=0
WEB=0
WEB_ADDR=
WEB_DB=
USAGE="usage: $0 [--dry-run] [--web [ADDR]] [--web-db FILE] [--set KEY=VALUE]... FILE"
while [ $# -gt 0 ]; do
    case $1 in
    --dry-run) DRY_RUN=1 ;;
    --web)
        WEB=1
        if [ $# -gt 2 ] && [[ $2 != -* ]]; then
            WEB_ADDR=$2
            shift
        fi
        ;;
    --web=*) WEB=1 WEB_ADDR=${1#--web=} ;;
    --web-db)
        [ $# -gt 1 ] || die 64 "--web-db needs a file"
        WEB_DB=$2
        shift
        ;;
    --web-db=*) WEB_DB=${1#--web-db=} ;;
    -*) die 64 "unknown option $1; $USAGE" ;;
    *) break ;;
    esac
    shift
done
[ $# = 1 ] || die 64 "$USAGE"
FILE=$1
[ -f "$FILE" ] || die 78 "no such experiment file: $FILE"
FILE=$(cd "$(dirname "$FILE")" && pwd)/$(basename "$FILE")
command -v python3 >/dev/null 2>&1 || die 69 "python3 is needed (reading the file)"

BIN=${NCS_BIN_DIR:-${CARGO_TARGET_DIR:-$ROOT/target}/release}
LOCAL_BIN=${NCS_LOCAL_BIN_DIR:-${CARGO_TARGET_DIR:-$ROOT/target}/release}
[ -x "$LOCAL_BIN/ncs" ] || die 69 "missing binary $LOCAL_BIN/ncs (cargo build --release -p ncs -p clocksync)"
read -r -a SSH <<<"${NCS_SSH:-ssh -o BatchMode=yes}"
# The ssh clients of the daemons end with this script (see above), where setpriv can do it.
SSH_DAEMON=("${SSH[@]}")
if command -v setpriv >/dev/null 2>&1 && setpriv --pdeathsig TERM true 2>/dev/null; then
    SSH_DAEMON=(setpriv --pdeathsig TERM "${SSH[@]}")
fi
read -r -a SCP <<<"${NCS_SCP:-scp -q -o BatchMode=yes}"
START_LEAD=${NCS_START_LEAD:-2s}
MARGIN=${NCS_RUN_MARGIN:-20}
RUN_ROOT=${NCS_RUN_ROOT:-$ROOT/runs}
CLOCK_PORT=${NCS_CLOCK_PORT:-47000}

launch_apply_sets "$LOCAL_BIN"
launch_read_experiment "$LOCAL_BIN" "$FILE"
LEAD_MS=$(launch_lead_ms "$START_LEAD")
[ -n "$LEAD_MS" ] || die 64 "NCS_START_LEAD must look like 2s or 1500ms, not $START_LEAD"
STAMP=$(date +%Y%m%d-%H%M%S)
REMOTE_DIR=${NCS_REMOTE_DIR:-/tmp/ncs-hosts-$RUN_NAME-$STAMP}

# ------------------------------------------------------------------------ the node table
ROLES=(plant sensor controller actuator)
[ "$REMOTE_SUPERVISION" = 1 ] && ROLES+=(supervisor)
declare -A HOST ADDR
port=47001
for role in "${ROLES[@]}"; do
    host_var=NODE_HOST_$role
    addr_var=NODE_ADDR_$role
    HOST[$role]=${!host_var}
    a=${!addr_var}
    [ "${a##*:}" = 0 ] && a=${a%:*}:$port
    ADDR[$role]=$a
    port=$((port + 1))
    case ${a%:*} in
    127.* | localhost)
        [ -n "${HOST[$role]}" ] && echo "$LAUNCH_TAG: warning: $role runs on ${HOST[$role]} but listens on $a (loopback): the other hosts cannot reach it" >&2
        ;;
    esac
done
case $REFERENCE in plant | sensor | controller | actuator) ;; *) die 78 "unknown [clock] reference $REFERENCE" ;; esac
REF_HOST=${HOST[$REFERENCE]}
CLOCK=${ADDR[$REFERENCE]%:*}:$CLOCK_PORT
if [ $WEB = 1 ]; then
    [ -n "$WEB_ADDR" ] || WEB_ADDR=${ADDR[$REFERENCE]%:*}:8080
    WEB_TEL=${ADDR[$REFERENCE]%:*}:${NCS_WEB_TELEMETRY_PORT:-47100}
    if [ -z "$REF_HOST" ]; then
        [ -n "$WEB_DB" ] || WEB_DB=${NCS_WEB_DB:-$RUN_ROOT/web.sqlite}
        [ $DRY_RUN = 1 ] || [ -f "$WEB_DB" ] || die 78 "no such user database: $WEB_DB (--web-db FILE, NCS_WEB_DB, else the run root's web.sqlite; make one with: ncs-web user add NAME --level 2 --password-file PASSWORD_FILE --db $WEB_DB)"
    else
        [ -n "$WEB_DB" ] || die 64 "--web with the reference node on $REF_HOST needs --web-db FILE, the user database's path on $REF_HOST"
    fi
fi
HOSTS=()
for role in "${ROLES[@]}"; do
    h=${HOST[$role]}
    [ -z "$h" ] && continue
    case " ${HOSTS[*]} " in *" $h "*) ;; *) HOSTS+=("$h") ;; esac
done

# ----------------------------------------------------------------------- command helpers
quote() { printf '%q ' "$@"; }

# x COMMAND...: run it, or print it in a dry run.
x() {
    if [ $DRY_RUN = 1 ]; then
        echo "$(quote "$@")"
    else
        "$@"
    fi
}

# node NAME HOST COMMAND...: start COMMAND on HOST in the background as NAME (printed only,
# in a dry run).
node() {
    local name=$1 host=$2 line
    shift 2
    REMOTE_NAME=$name
    if [ -z "$host" ]; then
        if [ $DRY_RUN = 1 ]; then
            echo "[background $name] $(quote "$@")"
        else
            start "$name" "$@"
        fi
        return
    fi
    # The remote daemon's parent is its sshd session ($PPID of the remote shell, which execs
    # it): it ends with the session.
    line=(
        "${SSH_DAEMON[@]}" "$host"
        "cd $(quote "$REMOTE_DIR") && echo \$\$ > $(quote "$name.pid") && exec env NCS_EXIT_WITH_PARENT=\$PPID $(quote "$@")"
    )
    if [ $DRY_RUN = 1 ]; then
        echo "[background $name] $(quote "${line[@]}")"
    else
        start "$name" "${line[@]}"
        REMOTE_STARTED+=("$host $name")
    fi
}

# The config as each host gets it: resolved (hinf gains inline; key file and explicit tree by
# absolute paths, which must be the same on every host).
WORK=$(mktemp -d /tmp/ncs-hosts.XXXXXX) || die 1 "no temporary directory"
"$LOCAL_BIN/ncs" resolve "$FILE" >"$WORK/experiment.toml" || die 78 "cannot resolve $FILE"

REMOTE_STARTED=()
# Remote daemons do not see the ssh client's signals: TERM them through their pid files.
stop_remote() {
    local entry host name
    for entry in "${REMOTE_STARTED[@]}"; do
        read -r host name <<<"$entry"
        "${SSH[@]}" "$host" "cd $(quote "$REMOTE_DIR") && [ -f $name.pid ] && kill -TERM \$(cat $name.pid) 2>/dev/null; true" </dev/null >/dev/null 2>&1
    done
}
# stop_remote_and_wait: TERM the remote daemons, then give their ssh clients 10 s to end with
# them (a daemon that ends its run writes its trace and stats; stopping its ssh client first
# would end its session, and the daemon with it, a second time).
stop_remote_and_wait() {
    launch_mark_stopped
    stop_remote
    launch_wait_ended 100 || echo "$LAUNCH_TAG: some processes still running 10 s after TERM; stopping them" >&2
}
# collect_outputs: every host's outputs into RUN.
collect_outputs() {
    local h
    for h in "${HOSTS[@]}"; do
        x "${SCP[@]}" -r "$h:$REMOTE_DIR/." "$RUN/"
    done
    [ $DRY_RUN = 0 ] && rm -f "$RUN"/*.pid
    return 0
}
LAUNCH_PRE_STOP=stop_remote_and_wait
LAUNCH_COLLECT=collect_outputs
LAUNCH_BIN=$LOCAL_BIN
# This host's clock is reference time only when every process runs here.
LAUNCH_SAME_CLOCK=1
[ ${#HOSTS[@]} -gt 0 ] && LAUNCH_SAME_CLOCK=0
hosts_cleanup() {
    [ $DRY_RUN = 0 ] && [ $LAUNCH_CLEANED = 0 ] && stop_remote
    launch_cleanup
    rm -rf "$WORK"
}
trap hosts_cleanup EXIT
trap 'echo "$LAUNCH_TAG: interrupted; stopping everything" >&2; exit 130' INT
trap 'echo "$LAUNCH_TAG: terminated; stopping everything" >&2; exit 143' TERM

if [ $DRY_RUN = 1 ]; then
    RUN=$RUN_ROOT/$RUN_NAME-$STAMP
    LOGS=$RUN/logs
    echo "# run-hosts dry run of $FILE (reference: $REFERENCE on ${REF_HOST:-this host})"
    echo "mkdir -p $(quote "$LOGS")"
else
    launch_make_run_dir "$RUN_ROOT" "$RUN_NAME" "$FILE" "$LOCAL_BIN"
fi
if [ -z "$KEY_FILE" ]; then
    echo "$LAUNCH_TAG: WARNING: FILE names no [nodes] key-file: packets are not authenticated and anyone who can reach a node can command the plant; put a key (mode 600) at the same path on every host" >&2
fi
if [ -n "$KEY_FILE" ]; then
    echo "$LAUNCH_TAG: each host needs the key file at $KEY_FILE (mode 600)" >&2
fi

# ----------------------------------------------------------------------- copy the config
for h in "${HOSTS[@]}"; do
    x "${SSH[@]}" "$h" "mkdir -p $(quote "$REMOTE_DIR")"
    x "${SCP[@]}" "$WORK/experiment.toml" "$h:$REMOTE_DIR/experiment.toml"
done
# The path each node reads the file from, and writes its outputs to.
conf_of() { if [ -z "${HOST[$1]}" ]; then echo "$FILE"; else echo "$REMOTE_DIR/experiment.toml"; fi; }
out_of() { if [ -z "${HOST[$1]}" ]; then echo "$RUN"; else echo "$REMOTE_DIR"; fi; }

# ------------------------------------------------------------------------------- processes
key_args=()
[ -n "$KEY_FILE" ] && key_args=(--key-file "$KEY_FILE")
node clocksync "$REF_HOST" env RUST_LOG=info "$BIN/clocksync" serve --listen "$CLOCK" "${key_args[@]}"
[ $DRY_RUN = 0 ] && wait_stderr clocksync Listening
clock_args=(--clock-server "$CLOCK")
node plant "${HOST[plant]}" "$BIN/plant-sim" --config "$(conf_of plant)" --out "$(out_of plant)" \
    --daq "${ADDR[plant]}" "${clock_args[@]}"
DAQ=${ADDR[plant]}
telemetry_args=()
if [ $WEB = 1 ]; then
    users_cmd=("$BIN/ncs-web" user list --db "$WEB_DB")
    [ -n "$REF_HOST" ] && users_cmd=("${SSH[@]}" "$REF_HOST" "$(quote "${users_cmd[@]}")")
    if [ $DRY_RUN = 1 ]; then
        echo "$(quote "${users_cmd[@]}")   # must list a user"
    else
        WEB_USERS=$("${users_cmd[@]}" </dev/null) || die 78 "cannot read the user database $WEB_DB${REF_HOST:+ on $REF_HOST}"
        [ -n "$WEB_USERS" ] || die 78 "the user database $WEB_DB has no users: add one with
    ncs-web user add NAME --level 2 --password-file PASSWORD_FILE --db $WEB_DB"
    fi
    node web "$REF_HOST" env RUST_LOG=info "$BIN/ncs-web" serve --db "$WEB_DB" --listen "$WEB_ADDR" \
        --experiment "$(conf_of "$REFERENCE")" --telemetry "$WEB_TEL" \
        --to "controller=${ADDR[controller]}" --to "actuator=${ADDR[actuator]}"
    if [ $DRY_RUN = 0 ]; then
        wait_stderr web Serving
        echo "$LAUNCH_TAG: web: $(grep -m1 '^http' "$LOGS/web.out")" >&2
    fi
    telemetry_args=(--telemetry "$WEB_TEL")
fi
node actuator "${HOST[actuator]}" "$BIN/actuator-node" --config "$(conf_of actuator)" \
    --out "$(out_of actuator)" --listen "${ADDR[actuator]}" --controller "${ADDR[controller]}" \
    --sensor "${ADDR[sensor]}" --daq "$DAQ" "${telemetry_args[@]}" "${clock_args[@]}"
supervisor_args=()
if [ "$REMOTE_SUPERVISION" = 1 ]; then
    node supervisor "${HOST[supervisor]}" env RUST_LOG=info "$BIN/supervisor-node" \
        --config "$(conf_of supervisor)" --out "$(out_of supervisor)" --listen "${ADDR[supervisor]}" \
        --controller "${ADDR[controller]}" "${clock_args[@]}"
    supervisor_args=(--supervisor "${ADDR[supervisor]}")
fi
node controller "${HOST[controller]}" "$BIN/controller-node" --config "$(conf_of controller)" \
    --out "$(out_of controller)" --listen "${ADDR[controller]}" --actuator "${ADDR[actuator]}" \
    "${telemetry_args[@]}" "${supervisor_args[@]}" "${clock_args[@]}"
node sensor "${HOST[sensor]}" "$BIN/sensor-node" --config "$(conf_of sensor)" --out "$(out_of sensor)" \
    --listen "${ADDR[sensor]}" --controller "${ADDR[controller]}" --daq "$DAQ" "${clock_args[@]}"
if [ $DRY_RUN = 0 ]; then
    for role in "${ROLES[@]}"; do announced "$role"; done
    echo "$LAUNCH_TAG: every node is up (reference clock: $REFERENCE on ${REF_HOST:-this host}, $CLOCK)" >&2
fi

# ------------------------------------------------------------------------------------ run
REMOTE_NAME=start
start_cmd=("$BIN/ncs" start --config "$(conf_of "$REFERENCE")" --to "plant=$DAQ" --to "sensor=${ADDR[sensor]}"
    --to "controller=${ADDR[controller]}" --to "actuator=${ADDR[actuator]}" --lead "$START_LEAD")
if [ -z "$REF_HOST" ]; then
    start_line=("${start_cmd[@]}")
else
    start_line=("${SSH[@]}" "$REF_HOST" "$(quote "${start_cmd[@]}")")
fi
if [ $DRY_RUN = 1 ]; then
    echo "$(quote "${start_line[@]}") > $(quote "$RUN/start.json")"
    echo "# wait for plant, sensor, controller, actuator to end ($((RUN_MS / 1000)) s run)"
else
    "${start_line[@]}" >"$RUN/start.json" 2>"$LOGS/start.err" </dev/null || {
        tail_stderr start
        exit 1
    }
    launch_run_started
    echo "$LAUNCH_TAG: started; the run lasts $((RUN_MS / 1000)).$(printf %03d $((RUN_MS % 1000))) s" >&2
    wait_nodes_done $(((LEAD_MS + RUN_MS) / 100 + MARGIN * 10)) plant sensor controller actuator
    check_all
    stop_remote_and_wait
    stop_all
fi

# --------------------------------------------------------------------- collect the outputs
if [ $DRY_RUN = 1 ]; then
    collect_outputs
    echo "$(quote "$LOCAL_BIN/ncs" report "$RUN") > $(quote "$RUN/report.txt")"
    exit 0
fi
collect_outputs
launch_cleanup
launch_report "$LOCAL_BIN"
