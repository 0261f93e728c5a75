#!/usr/bin/env bash
# Run an experiment with the real daemons on this host (loopback), end to end.
#
#   scripts/run-local.sh [--insecure] [--web [ADDR]] [--web-db FILE] [--set KEY=VALUE]... [FILE]
#                                                                    (default: configs/default.toml)
#
# `--web [ADDR]` also starts the web service, `ncs-web serve`, on ADDR (default
# 127.0.0.1:8080) with the run: its commands go to the controller and the actuator, and the
# controller and the actuator send their live telemetry to the service's receiver (a free
# loopback port), which serves it on `ws://ADDR/ws` (docs/web.md). The URL is printed once it
# is up. The service needs a user database with at least one user: `--web-db FILE`, else NCS_WEB_DB, else the
# run root's `web.sqlite` (NCS_RUN_ROOT, default runs/ in the repository), the store
# `ncs-web user add` makes when run from the repository without --db; without one the script
# stops before starting anything. Make one with
#   ncs-web user add NAME --level 2 --password-file PASSWORD_FILE [--db FILE]
#
# `--set KEY=VALUE` overrides one key of FILE for this run, as `ncs sim --set` does
# (repeatable, values read as TOML; the run directory's experiment.toml has the result).
# During the run a progress line on stderr shows the elapsed time and the live tracking
# error (the controller's newest measured output minus its reference, from its trace),
# redrawn on a terminal, plain lines every 2 s otherwise; NCS_PROGRESS=0 turns it off.
#
# Every packet of the run is authenticated: unless FILE names a key (`[nodes] key-file`), the
# script writes a fresh random key to run.key in the run directory (mode 0600, never printed)
# and gives it to every process. `--insecure` runs without a key, with a warning at the start
# and in the summary.
#
# What it does, in order:
#   1. builds the binaries in release mode if needed (`cargo build --release -p ncs -p
#      clocksync`; a no-op when they are up to date) and validates FILE (exit 78 if invalid);
#   2. picks free loopback ports, then starts `clocksync serve` (the reference clock, on this
#      host: the reference node runs here), plant-sim, the netem relays for uplink and downlink
#      (two juggling hops per direction when that direction has `juggle > 0`; none at all,
#      nodes wired directly, if the netem-relay binary is missing; each relay serves its HTTP
#      control socket on a free loopback port, changes allowed only with the random token the
#      script writes to relay-control.token in the run directory, mode 0600), and the actuator,
#      controller and sensor nodes, wired so that sensor->controller and actuator->controller
#      go through the uplink relay and controller->actuator through the downlink relay; every
#      node that is not `[clock] reference` synchronises to the clock server before it
#      listens;
#      with `[controller.servo] supervision = "remote"` also the supervisor node
#      (`supervisor-node`; supervisor-stats.json) and two more relays, both applying
#      `[network.supervisor]`: the servo's state from the controller to the supervisor, the
#      supervisor's commands to the controller (their acknowledgements on its reverse path);
#   3. waits for every process to announce its address, sends the Start (`ncs start`, epoch
#      now + 2 s), waits for the run's duration plus a margin while watching every process;
#   4. stops everything it started (also on Ctrl-C / SIGTERM, on any error, and when a
#      process dies, which it reports with the tail of that process's stderr), collects the
#      outputs in runs/<name>-<timestamp>/ (traces, stats, clock-sync snapshots, relay stats,
#      logs, experiment.toml, processes.json), runs `ncs report` on it and prints the summary.
#      A process that dies during the run fails the run: the others are stopped as at its end
#      (TERM, so every node writes its trace and stats; KILL after 5 s), and the report, made
#      all the same, says FAILED, which process died and when (exit 1).
#
# Every process it starts ends with it, even when this script is killed with SIGKILL: each is
# told this script's pid (NCS_EXIT_WITH_PARENT) and asks the kernel for SIGTERM when its
# parent ends (PR_SET_PDEATHSIG).
#
# Exit codes (docs/exit-codes.md): 0 run and report done; 1 a process failed or the run did
# not end in time (the report is still made once the run had started); 64 bad usage; 69 a
# binary is missing; 78 FILE missing or invalid; 130/143 interrupted.
#
# Environment (all optional):
#   NCS_BIN_DIR          use the binaries there and do not build (default: target/release)
#   NCS_RUN_ROOT         where run directories go (default: runs/ in the repository)
#   NCS_START_LEAD       time from the Start to the epoch (default 2s)
#   NCS_ANNOUNCE_TIMEOUT seconds each process may take to announce (default 60)
#   NCS_RUN_MARGIN       seconds allowed past the run's end for the nodes to finish (default 20)
#   NCS_RUN_NO_REPORT=1  skip `ncs report`
#   NCS_LAUNCH_LIB       the launcher library (default: lib/launch.sh beside this script)
#
# Process supervision (start, announce, watch, stop, report) is scripts/lib/launch.sh's, shared
# with run-netns.sh and run-hosts.sh; this script only says what to start on loopback.
set -uo pipefail

ROOT=$(cd "$(dirname "$0")/.." && pwd)
LAUNCH_TAG=run-local
# The library beside this script; a copy of this script run from elsewhere (scripts/soak.sh
# runs a snapshot) uses NCS_LAUNCH_LIB, or the library of the checkout whose binaries it runs.
LAUNCH_LIB=${NCS_LAUNCH_LIB:-$ROOT/scripts/lib/launch.sh}
if [ ! -f "$LAUNCH_LIB" ] && [ -z "${NCS_LAUNCH_LIB:-}" ] && [ -n "${NCS_BIN_DIR:-}" ]; then
    LAUNCH_LIB=$NCS_BIN_DIR/../../scripts/lib/launch.sh
fi
[ -f "$LAUNCH_LIB" ] || {
    echo "run-local: the launcher library is missing ($LAUNCH_LIB; set NCS_LAUNCH_LIB)" >&2
    exit 69
}
# shellcheck source=lib/launch.sh
. "$LAUNCH_LIB"

launch_take_sets "$@"
set -- "${LAUNCH_ARGS[@]+"${LAUNCH_ARGS[@]}"}"
INSECURE=0
WEB=0
WEB_ADDR=127.0.0.1:8080
WEB_DB=${NCS_WEB_DB:-}
FILES=()
while [ $# -gt 0 ]; do
    case $1 in
    --insecure) INSECURE=1 ;;
    --web)
        WEB=1
        # An optional ADDR: the next argument when it is an address, not a flag or a file.
        if [ $# -gt 1 ] && [[ $2 =~ ^[^-][^/]*:[0-9]+$ ]] && [ ! -f "$2" ]; then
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
    -*) die 64 "unknown option $1; usage: $0 [--insecure] [--web [ADDR]] [--web-db FILE] [--set KEY=VALUE]... [FILE]" ;;
    *) FILES+=("$1") ;;
    esac
    shift
done
set -- "${FILES[@]+"${FILES[@]}"}"
[ $# -le 1 ] || die 64 "usage: $0 [--insecure] [--web [ADDR]] [--web-db FILE] [--set KEY=VALUE]... [FILE]"
if [ $WEB = 1 ]; then
    [ -n "$WEB_DB" ] || WEB_DB=${NCS_RUN_ROOT:-$ROOT/runs}/web.sqlite
    [ -f "$WEB_DB" ] || die 78 "no such user database: $WEB_DB (--web-db FILE, NCS_WEB_DB, else the run root's web.sqlite; make one with: ncs-web user add NAME --level 2 --password-file PASSWORD_FILE --db $WEB_DB; there is no default user)"
    WEB_DB=$(cd "$(dirname "$WEB_DB")" && pwd)/$(basename "$WEB_DB")
fi
FILE=${1:-$ROOT/configs/default.toml}
[ -f "$FILE" ] || die 78 "no such experiment file: $FILE"
FILE=$(cd "$(dirname "$FILE")" && pwd)/$(basename "$FILE")
command -v python3 >/dev/null 2>&1 || die 69 "python3 is needed (free ports, reading the file)"

START_LEAD=${NCS_START_LEAD:-2s}
ANNOUNCE_TIMEOUT=${NCS_ANNOUNCE_TIMEOUT:-60}
MARGIN=${NCS_RUN_MARGIN:-20}
RUN_ROOT=${NCS_RUN_ROOT:-$ROOT/runs}

# ---------------------------------------------------------------------------------- build
if [ -n "${NCS_BIN_DIR:-}" ]; then
    BIN=$NCS_BIN_DIR
else
    BIN=${CARGO_TARGET_DIR:-$ROOT/target}/release
    echo "run-local: building (release) ..." >&2
    build_started=$(date +%s)
    (cd "$ROOT" && cargo build --release --quiet -p ncs -p clocksync) ||
        die 1 "cargo build --release -p ncs -p clocksync failed"
    if [ $WEB = 1 ]; then
        (cd "$ROOT" && cargo build --release --quiet -p ncs-web) ||
            die 1 "cargo build --release -p ncs-web failed"
    fi
    echo "run-local: build done in $(($(date +%s) - build_started)) s" >&2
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
# The `ncs` that reports a run that failed; every process runs on this host, on one
# CLOCK_MONOTONIC, the reference time.
LAUNCH_BIN=$BIN
LAUNCH_SAME_CLOCK=1
HAVE_RELAY=0
[ -x "$BIN/netem-relay" ] && HAVE_RELAY=1

# Validates FILE (exit 78 if invalid); sets RUN_NAME, REFERENCE, JUGGLE_UP, JUGGLE_DOWN,
# KEY_FILE and RUN_MS (the daemons read the rest).
launch_apply_sets "$BIN"
launch_read_experiment "$BIN" "$FILE"
LEAD_MS=$(launch_lead_ms "$START_LEAD")
[ -n "$LEAD_MS" ] || die 64 "NCS_START_LEAD must look like 2s or 1500ms, not $START_LEAD"

# ------------------------------------------------------------------------- run directory
launch_make_run_dir "$RUN_ROOT" "$RUN_NAME" "$FILE" "$BIN"
launch_run_key "$BIN" "$INSECURE"

# --------------------------------------------------------------------- process supervision
# launch_cleanup stops every process started (TERM, KILL after 5 s) on any exit: the normal
# end, a failure, Ctrl-C, TERM.
trap launch_cleanup EXIT
trap 'echo "run-local: interrupted; stopping everything" >&2; exit 130' INT
trap 'echo "run-local: terminated; stopping everything" >&2; exit 143' TERM

# ---------------------------------------------------------------------------------- ports
# Drawn from below the kernel's ephemeral range, so no other process's port-0 bind takes one
# between the pick and the daemon's bind (scripts/lib/free_ports.py).
read -r P_CLOCK P_CTRL P_ACT P_UP P_DOWN P_JUA P_JUB P_JDA P_JDB P_SENSOR P_TEL P_SUP \
    P_SS P_SC P_JSA P_JSB P_JCA P_JCB < <(python3 "$ROOT/scripts/lib/free_ports.py" 18)
LO=127.0.0.1
CLOCK=$LO:$P_CLOCK
CTRL=$LO:$P_CTRL
ACT=$LO:$P_ACT
# The sensor's port is fixed before the actuator starts: with `[actuator] report-to = "sensor"`
# the actuator sends its reports there (the co-located hop, not through a relay).
SENSOR_LISTEN=$LO:$P_SENSOR

# ------------------------------------------------------------------------------- processes
echo "run-local: $(basename "$FILE") -> $RUN" >&2
key_args=()
[ -n "$KEY_FILE" ] && key_args=(--key-file "$KEY_FILE")
# `Listening` (info) on stderr says the server is ready.
start clocksync env RUST_LOG=info "$BIN/clocksync" serve --listen "$CLOCK" "${key_args[@]}"
wait_stderr clocksync Listening

clock_args=(--clock-server "$CLOCK")
start plant "$BIN/plant-sim" --config "$FILE" --out "$RUN" --daq "$LO:0" "${clock_args[@]}"

# The relays' control token: 32 random bytes as hex, in a file only this user can read (the
# relays refuse any other). Never printed; `curl -H "Authorization: Bearer $(cat FILE)"` uses it.
RELAY_TOKEN=$RUN/relay-control.token
if [ $HAVE_RELAY = 1 ]; then
    (umask 077 && head -c 32 /dev/urandom | od -An -tx1 | tr -d ' \n' >"$RELAY_TOKEN") ||
        die 1 "cannot write the relay control token $RELAY_TOKEN"
fi

# relay FLOW LISTEN_PORT FORWARD JUGGLE JUGGLE_PORT_A JUGGLE_PORT_B: one hop, or two juggling
# hops (a: entry, b: its peer) for one direction.
relay() {
    local flow=$1 port=$2 forward=$3 juggle=$4 ja=$5 jb=$6
    local common=(--config "$FILE" --flow "$flow" --forward "$forward"
        --control "$LO:0" --control-token-file "$RELAY_TOKEN")
    if [ "$juggle" -gt 0 ]; then
        start "relay-$flow-a" "$BIN/netem-relay" "${common[@]}" --listen "$LO:$port" \
            --hop a --juggle-bind "$LO:$ja" --peer "$LO:$jb" --out "$RUN/relays/$flow-a"
        start "relay-$flow-b" "$BIN/netem-relay" "${common[@]}" --listen "$LO:0" \
            --hop b --juggle-bind "$LO:$jb" --peer "$LO:$ja" --out "$RUN/relays/$flow-b"
    else
        start "relay-$flow" "$BIN/netem-relay" "${common[@]}" --listen "$LO:$port" \
            --out "$RUN/relays/$flow"
    fi
}

if [ $HAVE_RELAY = 1 ]; then
    relay uplink "$P_UP" "$CTRL" "$JUGGLE_UP" "$P_JUA" "$P_JUB"
    relay downlink "$P_DOWN" "$ACT" "$JUGGLE_DOWN" "$P_JDA" "$P_JDB"
    TO_CONTROLLER=$LO:$P_UP
    TO_ACTUATOR=$LO:$P_DOWN
    TO_SUPERVISOR=$LO:$P_SUP
    SUPERVISOR_TO_CONTROLLER=$CTRL
    if [ "$REMOTE_SUPERVISION" = 1 ]; then
        relay supervisor-state "$P_SS" "$LO:$P_SUP" "$JUGGLE_SUP" "$P_JSA" "$P_JSB"
        relay supervisor-commands "$P_SC" "$CTRL" "$JUGGLE_SUP" "$P_JCA" "$P_JCB"
        TO_SUPERVISOR=$LO:$P_SS
        SUPERVISOR_TO_CONTROLLER=$LO:$P_SC
    fi
else
    echo "run-local: no netem-relay binary: nodes talk directly, [network] is not applied" >&2
    TO_CONTROLLER=$CTRL
    TO_ACTUATOR=$ACT
    TO_SUPERVISOR=$LO:$P_SUP
    SUPERVISOR_TO_CONTROLLER=$CTRL
fi

telemetry_args=()
if [ $WEB = 1 ]; then
    # Commands to the controller and the actuator; telemetry from both.
    start web env RUST_LOG=info "$BIN/ncs-web" serve --db "$WEB_DB" --listen "$WEB_ADDR" \
        --experiment "$FILE" --telemetry "$LO:$P_TEL" --to "controller=$CTRL" --to "actuator=$ACT"
    wait_stderr web Serving
    WEB_URL=$(grep -m1 '^http://' "$LOGS/web.out")
    echo "run-local: web: $WEB_URL (live telemetry on ${WEB_URL/http:/ws:}ws)" >&2
    telemetry_args=(--telemetry "$LO:$P_TEL")
fi

announced plant
DAQ=$(listen_of "$ANNOUNCE")
start actuator "$BIN/actuator-node" --config "$FILE" --out "$RUN" --listen "$ACT" \
    --controller "$TO_CONTROLLER" --sensor "$SENSOR_LISTEN" --daq "$DAQ" "${telemetry_args[@]}" \
    "${clock_args[@]}"
# With `[controller.servo] supervision = "remote"` the supervisor node (synchronised to the
# clock server like the other nodes) takes the servo's state from the controller and sends it
# commands, both over the supervisor's relays.
supervisor_args=()
if [ "$REMOTE_SUPERVISION" = 1 ]; then
    [ -x "$BIN/supervisor-node" ] || die 69 "missing binary $BIN/supervisor-node"
    start supervisor env RUST_LOG=info "$BIN/supervisor-node" --config "$FILE" --out "$RUN" \
        --listen "$LO:$P_SUP" --controller "$SUPERVISOR_TO_CONTROLLER" "${clock_args[@]}"
    supervisor_args=(--supervisor "$TO_SUPERVISOR")
fi
start controller "$BIN/controller-node" --config "$FILE" --out "$RUN" --listen "$CTRL" \
    --actuator "$TO_ACTUATOR" "${telemetry_args[@]}" "${supervisor_args[@]}" "${clock_args[@]}"
start sensor "$BIN/sensor-node" --config "$FILE" --out "$RUN" --listen "$SENSOR_LISTEN" \
    --controller "$TO_CONTROLLER" --daq "$DAQ" "${clock_args[@]}"

for name in "${NAMES[@]}"; do
    case $name in relay-*) announced "$name" ;; esac
done
announced actuator
[ "$REMOTE_SUPERVISION" = 1 ] && announced supervisor
announced controller
announced sensor
SENSOR=$(listen_of "$ANNOUNCE")
echo "run-local: every process is up (reference clock: $REFERENCE, served on $CLOCK)" >&2

# ------------------------------------------------------------------------------------ run
"$BIN/ncs" start --config "$FILE" --to "plant=$DAQ" --to "sensor=$SENSOR" --to "controller=$CTRL" --to "actuator=$ACT" \
    --lead "$START_LEAD" >"$RUN/start.json" 2>"$LOGS/start.err" || {
    tail_stderr start
    exit 1
}
# From here on a process that dies fails the run, which is still reported.
launch_run_started
LAUNCH_PROGRESS_TRACE=$RUN/controller-trace.csv
echo "run-local: started; the run lasts $((RUN_MS / 1000)).$(printf %03d $((RUN_MS % 1000))) s" >&2

# Every node must end by itself; any other process (clock server, relays) that ends during
# the run is a failure.
wait_nodes_done $(((LEAD_MS + RUN_MS) / 100 + MARGIN * 10)) plant sensor controller actuator
check_all
# The relays write their stats when they stop.
stop_all
for d in "$RUN"/relays/*/; do
    [ -d "$d" ] && [ ! -f "$d/relay-stats.json" ] && echo "run-local: no relay stats in $d" >&2
done


# --------------------------------------------------------------------------------- report
launch_report "$BIN"
[ "${NCS_RUN_NO_REPORT:-0}" = 1 ] && exit 0
# The clock-sync snapshots of the nodes (the report shows the bounds; these add the rest).
python3 - "$RUN" <<'EOF'
import json, pathlib, sys
run = pathlib.Path(sys.argv[1])
for role in ("plant", "sensor", "controller", "actuator"):
    f = run / f"{role}-clock.json"
    if not f.exists():
        continue
    c = json.loads(f.read_text())
    if c.get("source") != "clocksync":
        print(f"  clock {role:<11} {c.get('source')}")
        continue
    flag = "" if c.get("meets-required-uncertainty") else "  (does NOT meet its required uncertainty)"
    # Every process here reads the same CLOCK_MONOTONIC, so the published offset (reference
    # minus local time) at the end of the run is the time base's true error.
    offset = c.get("offset-ns")
    truth = f", true error at the end {offset / 1e3:+.1f} us" if offset is not None else ""
    # The bound now (the latest estimate at the end of the run) and at the start (the first
    # estimate, `initial`, where the node records it).
    initial = (c.get("initial") or {}).get("uncertainty-ns")
    start = f", initial ±{initial / 1e3:.1f} us" if initial is not None else ""
    # The bound now has grown from the estimate's anchor by its rate bound (clocksync).
    now = c.get("uncertainty-now-ns", c.get("uncertainty-ns")) or 0
    print(f"  clock {role:<11} now ±{now / 1e3:.1f} us{start}, rtt min "
          f"{(c.get('rtt-min-ns') or 0) / 1e3:.1f} us, {c.get('samples-used')} samples, "
          f"{c.get('estimates')} estimate(s), rx stamps {c.get('rx-timestamps')}{truth}{flag}")
# What the actuator applied, tick by tick: a run that went to the safe state says so here.
summary = run / "summary.json"
if summary.exists():
    sources = json.loads(summary.read_text()).get("faults", {}).get("actuator-sources") or {}
    if sources:
        total = sum(sources.values()) or 1
        parts = ", ".join(f"{k} {v} ({100 * v / total:.1f} %)" for k, v in sorted(sources.items()))
        print(f"  actuator ticks: {parts}")
        if sources.get("safe", 0) > 0:
            print("  WARNING: the actuator was in its safe state for part of the run "
                  "(see actuator-events.csv)")
print(f"  run directory: {run}")
EOF
