#!/usr/bin/env bash
# Run an experiment with the real daemons, each node in its own network namespace.
#
#   scripts/run-netns.sh [--insecure] [--web [PORT]] [--web-db FILE] [--set KEY=VALUE]... [FILE]
#                                      (default: configs/default.toml; as run-local.sh, a
#                                      fresh key per run unless FILE names one or --insecure,
#                                      `--set` overrides and the progress line)
#   scripts/run-netns.sh --check       exit 0 if namespaces can be made here, 69 (why) if not
#   scripts/run-netns.sh --cleanup     remove leftovers of earlier runs (namespaces named
#                                      ncsnet-*, and every process inside them)
#
# Why: on loopback a packet never leaves one network stack; here every packet between two
# nodes crosses two veth interfaces and a bridge, as between hosts, so socket buffers, the
# kernel's receive timestamps and the routing of each node's own address are exercised. The
# clocks are still one CLOCK_MONOTONIC (namespaces do not separate time).
#
# Topology (private addresses, only inside namespaces this script creates; the host's own
# interfaces, routes and namespaces are never touched):
#
#   ncsnet-<pid>-router: bridge br0, one veth per node namespace (v-<role>)
#   ncsnet-<pid>-plant       10.77.0.10   plant-sim (the DAQ)
#   ncsnet-<pid>-sensor      10.77.0.11   sensor-node              port 7003
#   ncsnet-<pid>-controller  10.77.0.12   controller-node          port 7001
#   ncsnet-<pid>-actuator    10.77.0.13   actuator-node            port 7002
#   ncsnet-<pid>-supervisor  10.77.0.14   supervisor-node          port 7004
#                                         (with `[controller.servo] supervision = "remote"`)
#   ncsnet-<pid>-relay       10.77.0.20   netem-relay hops         ports 7010-7013, 7020-7027
#   `clocksync serve` runs in the reference node's namespace (port 7000), and so does
#   `ncs start` (its CLOCK_MONOTONIC is reference time).
#
# `--web [PORT]` also starts the web service, `ncs-web serve`, in the reference node's namespace
# (like `ncs start`: its run control is stamped with the reference clock) on that node's
# address, port PORT (default 8080): commands go to the controller and the actuator, and the
# controller's and the actuator's telemetry come to the service on port 7100 of the same
# address. The host's namespace has no route to 10.77.0.0/24 (this script never touches it), so the page is opened
# from inside the namespace, e.g.
#   nsenter --net=/run/netns/ncsnet-<pid>-<reference> curl http://10.77.0.12:8080/
# or a browser started the same way; the script prints the exact command. The user database
# is `--web-db FILE`, else NCS_WEB_DB, else the run root's `web.sqlite`, as for run-local.sh.
#
# Wiring as in scripts/run-local.sh: sensor->controller and actuator->controller through the
# uplink relay, controller->actuator through the downlink relay (two juggling hops when that
# direction has `juggle > 0`; nodes wired directly if the netem-relay binary is missing), and
# with remote supervision the servo's state to the supervisor node and its commands to the
# controller through two relays applying `[network.supervisor]`.
# Everything is stopped and every namespace removed on exit, also on failure and Ctrl-C.
#
# A process that dies during the run fails it, as in run-local.sh: the others are stopped
# (TERM, KILL after 5 s), and the report, still made, says FAILED and which process died. Every
# process ends with this script, even one killed with SIGKILL (NCS_EXIT_WITH_PARENT, see
# scripts/lib/launch.sh; `nsenter` execs the daemon, so its parent is this script).
#
# Exit codes (docs/exit-codes.md): 0 run and report done; 1 a process failed or the run did
# not end in time; 64 bad usage; 69 no namespaces here (not root, no `ip`) or a binary is
# missing; 78 FILE missing or invalid; 130/143 interrupted.
#
# Environment (all optional): NCS_BIN_DIR, NCS_RUN_ROOT, NCS_START_LEAD, NCS_ANNOUNCE_TIMEOUT,
# NCS_RUN_MARGIN, NCS_RUN_NO_REPORT, as for run-local.sh.
set -uo pipefail

ROOT=$(cd "$(dirname "$0")/.." && pwd)
LAUNCH_TAG=run-netns
# shellcheck source=lib/launch.sh
. "$ROOT/scripts/lib/launch.sh"

PREFIX=ncsnet-
NS_BASE=$PREFIX$$
SUBNET=10.77.0

# remove_namespace NS: kill what runs in it, then delete it.
remove_namespace() {
    local ns=$1 pids
    pids=$(ip netns pids "$ns" 2>/dev/null)
    # shellcheck disable=SC2086
    [ -n "$pids" ] && kill -KILL $pids 2>/dev/null
    ip netns del "$ns" 2>/dev/null
}

# remove_namespaces PATTERN: every namespace whose name starts with PATTERN.
remove_namespaces() {
    local ns
    for ns in $(ip netns list 2>/dev/null | awk '{print $1}'); do
        case $ns in "$1"*) remove_namespace "$ns" ;; esac
    done
}

# can_make_namespaces: succeed, or print why not and return 69.
can_make_namespaces() {
    if [ "$(id -u)" != 0 ]; then
        echo "$LAUNCH_TAG: network namespaces need root (uid $(id -u) here)" >&2
        return 69
    fi
    if ! command -v ip >/dev/null 2>&1; then
        echo "$LAUNCH_TAG: no \`ip\` command (install iproute2)" >&2
        return 69
    fi
    if ! command -v nsenter >/dev/null 2>&1; then
        echo "$LAUNCH_TAG: no \`nsenter\` command (install util-linux)" >&2
        return 69
    fi
    local probe=${PREFIX}probe-$$ err
    if ! err=$(ip netns add "$probe" 2>&1); then
        echo "$LAUNCH_TAG: cannot create a network namespace: $err" >&2
        return 69
    fi
    if ! err=$(ip -n "$probe" link add v-a type veth peer name v-b 2>&1); then
        remove_namespace "$probe"
        echo "$LAUNCH_TAG: cannot create a veth pair in a namespace: $err" >&2
        return 69
    fi
    remove_namespace "$probe"
    return 0
}

launch_take_sets "$@"
set -- "${LAUNCH_ARGS[@]+"${LAUNCH_ARGS[@]}"}"
INSECURE=0
WEB=0
WEB_PORT=8080
WEB_DB=${NCS_WEB_DB:-}
USAGE="usage: $0 [--insecure] [--web [PORT]] [--web-db FILE] [--set KEY=VALUE]... [FILE] | --check | --cleanup"
while [ $# -gt 0 ]; do
    case $1 in
    --insecure) INSECURE=1 ;;
    --web)
        WEB=1
        if [ $# -gt 1 ] && [[ $2 =~ ^[0-9]+$ ]]; then
            WEB_PORT=$2
            shift
        fi
        ;;
    --web=*) WEB=1 WEB_PORT=${1#--web=} ;;
    --web-db)
        [ $# -gt 1 ] || die 64 "--web-db needs a file"
        WEB_DB=$2
        shift
        ;;
    --web-db=*) WEB_DB=${1#--web-db=} ;;
    *) break ;;
    esac
    shift
done
[[ $WEB_PORT =~ ^[0-9]+$ ]] && [ "$WEB_PORT" -ge 1 ] && [ "$WEB_PORT" -le 65535 ] ||
    die 64 "--web PORT: expected a port number 1 to 65535, not $WEB_PORT"
case ${1:-} in
--check)
    can_make_namespaces
    exit $?
    ;;
--cleanup)
    can_make_namespaces || exit 69
    remove_namespaces "$PREFIX"
    echo "$LAUNCH_TAG: removed every namespace named $PREFIX*" >&2
    exit 0
    ;;
-*) die 64 "unknown option $1; $USAGE" ;;
esac
[ $# -le 1 ] || die 64 "$USAGE"
FILE=${1:-$ROOT/configs/default.toml}
[ -f "$FILE" ] || die 78 "no such experiment file: $FILE"
FILE=$(cd "$(dirname "$FILE")" && pwd)/$(basename "$FILE")
command -v python3 >/dev/null 2>&1 || die 69 "python3 is needed (reading the file)"

START_LEAD=${NCS_START_LEAD:-2s}
MARGIN=${NCS_RUN_MARGIN:-20}
RUN_ROOT=${NCS_RUN_ROOT:-$ROOT/runs}
if [ $WEB = 1 ]; then
    [ -n "$WEB_DB" ] || WEB_DB=$RUN_ROOT/web.sqlite
    [ -f "$WEB_DB" ] || die 78 "no such user database: $WEB_DB (--web-db FILE, NCS_WEB_DB, else the run root's web.sqlite; make one with: ncs-web user add NAME --level 2 --password-file PASSWORD_FILE --db $WEB_DB; there is no default user)"
    WEB_DB=$(cd "$(dirname "$WEB_DB")" && pwd)/$(basename "$WEB_DB")
fi
can_make_namespaces || exit 69

if [ -n "${NCS_BIN_DIR:-}" ]; then
    BIN=$NCS_BIN_DIR
else
    BIN=${CARGO_TARGET_DIR:-$ROOT/target}/release
    echo "$LAUNCH_TAG: building (release) ..." >&2
    (cd "$ROOT" && cargo build --release --quiet -p ncs -p clocksync) ||
        die 1 "cargo build --release -p ncs -p clocksync failed"
    if [ $WEB = 1 ]; then
        (cd "$ROOT" && cargo build --release --quiet -p ncs-web) ||
            die 1 "cargo build --release -p ncs-web failed"
    fi
fi
for b in clocksync plant-sim sensor-node controller-node actuator-node ncs; do
    [ -x "$BIN/$b" ] || die 69 "missing binary $BIN/$b"
done
if [ $WEB = 1 ]; then
    [ -x "$BIN/ncs-web" ] || die 69 "missing binary $BIN/ncs-web"
    WEB_USERS=$("$BIN/ncs-web" user list --db "$WEB_DB") ||
        die 78 "cannot read the user database $WEB_DB"
    [ -n "$WEB_USERS" ] || die 78 "the user database $WEB_DB has no users: add one with
    ncs-web user add NAME --level 2 --password-file PASSWORD_FILE --db $WEB_DB"
fi
# Namespaces do not separate time: one CLOCK_MONOTONIC, the reference node's, for everyone.
LAUNCH_BIN=$BIN
LAUNCH_SAME_CLOCK=1
HAVE_RELAY=0
[ -x "$BIN/netem-relay" ] && HAVE_RELAY=1

launch_apply_sets "$BIN"
launch_read_experiment "$BIN" "$FILE"
LEAD_MS=$(launch_lead_ms "$START_LEAD")
[ -n "$LEAD_MS" ] || die 64 "NCS_START_LEAD must look like 2s or 1500ms, not $START_LEAD"
case $REFERENCE in plant | sensor | controller | actuator) ;; *) die 78 "unknown [clock] reference $REFERENCE" ;; esac

launch_make_run_dir "$RUN_ROOT" "$RUN_NAME" "$FILE" "$BIN"
launch_run_key "$BIN" "$INSECURE"

# ------------------------------------------------------------------------------ namespaces
remove_own_namespaces() { remove_namespaces "$NS_BASE-"; }
LAUNCH_EXTRA_CLEANUP=remove_own_namespaces
trap launch_cleanup EXIT
trap 'echo "$LAUNCH_TAG: interrupted; stopping everything" >&2; exit 130' INT
trap 'echo "$LAUNCH_TAG: terminated; stopping everything" >&2; exit 143' TERM

declare -A HOST_OF=([plant]=10 [sensor]=11 [controller]=12 [actuator]=13 [supervisor]=14 [relay]=20)
ROLES=(plant sensor controller actuator)
[ "$REMOTE_SUPERVISION" = 1 ] && ROLES+=(supervisor)
[ $HAVE_RELAY = 1 ] && ROLES+=(relay)
ROUTER=$NS_BASE-router

# ns_run COMMAND...: an `ip` command that must succeed, logged to logs/netns.txt.
ns_run() {
    echo "$*" >>"$LOGS/netns.txt"
    "$@" 2>>"$LOGS/netns.txt" || die 1 "namespace setup failed: $* (see $LOGS/netns.txt)"
}

ns_run ip netns add "$ROUTER"
ns_run ip -n "$ROUTER" link set lo up
ns_run ip -n "$ROUTER" link add br0 type bridge
ns_run ip -n "$ROUTER" link set br0 up
for role in "${ROLES[@]}"; do
    ns=$NS_BASE-$role
    ns_run ip netns add "$ns"
    ns_run ip -n "$ns" link set lo up
    # Made inside the router namespace, one end moved straight into the node's: no interface
    # ever exists in the host's namespace.
    ns_run ip -n "$ROUTER" link add "v-$role" type veth peer name eth0 netns "$ns"
    ns_run ip -n "$ROUTER" link set "v-$role" master br0 up
    ns_run ip -n "$ns" addr add "$SUBNET.${HOST_OF[$role]}/24" dev eth0
    ns_run ip -n "$ns" link set eth0 up
done
echo "$LAUNCH_TAG: namespaces $NS_BASE-{router,${ROLES[*]// /,}} on $SUBNET.0/24" >&2

# netns_of ROLE: the namespace file of ROLE, for `nsenter --net=`. nsenter execs its command in
# place, so the pid `start` records is the daemon's own and a TERM reaches it (`ip netns exec`
# forks here, and a shell function would add a subshell: either would leave the daemon behind
# when signalled).
netns_of() { echo "/run/netns/$NS_BASE-$1"; }
in_ns() {
    local role=$1
    shift
    nsenter --net="$(netns_of "$role")" "$@"
}

# Every node must reach every other before anything starts (the bridge forwards at once
# without STP, but the interfaces take a moment to come up).
command -v ping >/dev/null 2>&1 && for role in "${ROLES[@]}"; do
    [ "$role" = plant ] && continue
    ok=0
    for _ in $(seq 1 50); do
        if in_ns plant ping -c 1 -W 1 "$SUBNET.${HOST_OF[$role]}" >/dev/null 2>&1; then
            ok=1
            break
        fi
        sleep 0.1
    done
    [ $ok = 1 ] || echo "$LAUNCH_TAG: warning: plant cannot ping $role (no ping, or no link yet)" >&2
done

# ------------------------------------------------------------------------------- processes
addr() { echo "$SUBNET.${HOST_OF[$1]}"; }
CLOCK=$(addr "$REFERENCE"):7000
CTRL=$(addr controller):7001
ACT=$(addr actuator):7002
# Fixed, so the actuator can be told where its reports go ([actuator] report-to = "sensor").
SENS=$(addr sensor):7003
SUP=$(addr supervisor):7004
RELAY_IP=$(addr relay)

echo "$LAUNCH_TAG: $(basename "$FILE") -> $RUN" >&2
key_args=()
[ -n "$KEY_FILE" ] && key_args=(--key-file "$KEY_FILE")
start clocksync nsenter --net="$(netns_of "$REFERENCE")" env RUST_LOG=info "$BIN/clocksync" serve --listen "$CLOCK" "${key_args[@]}"
wait_stderr clocksync Listening

clock_args=(--clock-server "$CLOCK")
start plant nsenter --net="$(netns_of plant)" "$BIN/plant-sim" --config "$FILE" --out "$RUN" --daq "$(addr plant):0" "${clock_args[@]}"

# relay FLOW LISTEN_PORT FORWARD JUGGLE JUGGLE_PORT_A JUGGLE_PORT_B
relay() {
    local flow=$1 port=$2 forward=$3 juggle=$4 ja=$5 jb=$6
    local common=(--config "$FILE" --flow "$flow" --forward "$forward")
    if [ "$juggle" -gt 0 ]; then
        start "relay-$flow-a" nsenter --net="$(netns_of relay)" "$BIN/netem-relay" "${common[@]}" --listen "$RELAY_IP:$port" \
            --hop a --juggle-bind "$RELAY_IP:$ja" --peer "$RELAY_IP:$jb" --out "$RUN/relays/$flow-a"
        start "relay-$flow-b" nsenter --net="$(netns_of relay)" "$BIN/netem-relay" "${common[@]}" --listen "$RELAY_IP:0" \
            --hop b --juggle-bind "$RELAY_IP:$jb" --peer "$RELAY_IP:$ja" --out "$RUN/relays/$flow-b"
    else
        start "relay-$flow" nsenter --net="$(netns_of relay)" "$BIN/netem-relay" "${common[@]}" --listen "$RELAY_IP:$port" \
            --out "$RUN/relays/$flow"
    fi
}
if [ $HAVE_RELAY = 1 ]; then
    relay uplink 7010 "$CTRL" "$JUGGLE_UP" 7020 7021
    relay downlink 7011 "$ACT" "$JUGGLE_DOWN" 7022 7023
    TO_CONTROLLER=$RELAY_IP:7010
    TO_ACTUATOR=$RELAY_IP:7011
    TO_SUPERVISOR=$SUP
    SUPERVISOR_TO_CONTROLLER=$CTRL
    if [ "$REMOTE_SUPERVISION" = 1 ]; then
        relay supervisor-state 7012 "$SUP" "$JUGGLE_SUP" 7024 7025
        relay supervisor-commands 7013 "$CTRL" "$JUGGLE_SUP" 7026 7027
        TO_SUPERVISOR=$RELAY_IP:7012
        SUPERVISOR_TO_CONTROLLER=$RELAY_IP:7013
    fi
else
    echo "$LAUNCH_TAG: no netem-relay binary: nodes talk directly, [network] is not applied" >&2
    TO_CONTROLLER=$CTRL
    TO_ACTUATOR=$ACT
    TO_SUPERVISOR=$SUP
    SUPERVISOR_TO_CONTROLLER=$CTRL
fi

telemetry_args=()
if [ $WEB = 1 ]; then
    # In the reference node's namespace, on its address: commands to the controller and the
    # actuator, telemetry from both.
    WEB_TEL=$(addr "$REFERENCE"):7100
    start web nsenter --net="$(netns_of "$REFERENCE")" env RUST_LOG=info "$BIN/ncs-web" serve \
        --db "$WEB_DB" --listen "$(addr "$REFERENCE"):$WEB_PORT" --experiment "$FILE" \
        --telemetry "$WEB_TEL" --to "controller=$CTRL" --to "actuator=$ACT"
    wait_stderr web Serving
    WEB_URL=$(grep -m1 '^http://' "$LOGS/web.out")
    echo "$LAUNCH_TAG: web: $WEB_URL in namespace $NS_BASE-$REFERENCE; from this host:" >&2
    echo "    nsenter --net=$(netns_of "$REFERENCE") curl $WEB_URL" >&2
    telemetry_args=(--telemetry "$WEB_TEL")
fi

announced plant
DAQ=$(listen_of "$ANNOUNCE")
start actuator nsenter --net="$(netns_of actuator)" "$BIN/actuator-node" --config "$FILE" --out "$RUN" --listen "$ACT" \
    --controller "$TO_CONTROLLER" --sensor "$SENS" --daq "$DAQ" "${telemetry_args[@]}" "${clock_args[@]}"
supervisor_args=()
if [ "$REMOTE_SUPERVISION" = 1 ]; then
    [ -x "$BIN/supervisor-node" ] || die 69 "missing binary $BIN/supervisor-node"
    start supervisor nsenter --net="$(netns_of supervisor)" env RUST_LOG=info "$BIN/supervisor-node" \
        --config "$FILE" --out "$RUN" --listen "$SUP" --controller "$SUPERVISOR_TO_CONTROLLER" "${clock_args[@]}"
    supervisor_args=(--supervisor "$TO_SUPERVISOR")
fi
start controller nsenter --net="$(netns_of controller)" "$BIN/controller-node" --config "$FILE" --out "$RUN" --listen "$CTRL" \
    --actuator "$TO_ACTUATOR" "${telemetry_args[@]}" "${supervisor_args[@]}" "${clock_args[@]}"
start sensor nsenter --net="$(netns_of sensor)" "$BIN/sensor-node" --config "$FILE" --out "$RUN" --listen "$SENS" \
    --controller "$TO_CONTROLLER" --daq "$DAQ" "${clock_args[@]}"

for name in "${NAMES[@]}"; do
    case $name in relay-*) announced "$name" ;; esac
done
announced actuator
[ "$REMOTE_SUPERVISION" = 1 ] && announced supervisor
announced controller
announced sensor
SENSOR=$(listen_of "$ANNOUNCE")
echo "$LAUNCH_TAG: every process is up (reference clock: $REFERENCE, served on $CLOCK)" >&2

# ------------------------------------------------------------------------------------ run
in_ns "$REFERENCE" "$BIN/ncs" start --config "$FILE" --to "plant=$DAQ" --to "sensor=$SENSOR" --to "controller=$CTRL" \
    --to "actuator=$ACT" --lead "$START_LEAD" >"$RUN/start.json" 2>"$LOGS/start.err" || {
    tail_stderr start
    exit 1
}
launch_run_started
LAUNCH_PROGRESS_TRACE=$RUN/controller-trace.csv
echo "$LAUNCH_TAG: started; the run lasts $((RUN_MS / 1000)).$(printf %03d $((RUN_MS % 1000))) s" >&2
wait_nodes_done $(((LEAD_MS + RUN_MS) / 100 + MARGIN * 10)) plant sensor controller actuator
check_all
# The relays write their stats when they stop.
stop_all
launch_cleanup
launch_report "$BIN"
