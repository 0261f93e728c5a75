#!/usr/bin/env bash
# Run an experiment with the real daemons on this host (loopback), end to end.
#
#   scripts/run-local.sh [FILE]        (default: configs/default.toml)
#
# What it does, in order:
#   1. builds the binaries in release mode if needed (`cargo build --release -p ncs -p
#      clocksync`; a no-op when they are up to date) and validates FILE (exit 78 if invalid);
#   2. picks free loopback ports, then starts `clocksync serve` (the reference clock, on this
#      host: the reference node runs here), plant-sim, the netem relays for uplink and downlink
#      (two juggling hops per direction when that direction has `juggle > 0`; none at all,
#      nodes wired directly, if the netem-relay binary is missing), and the actuator,
#      controller and sensor nodes, wired so that sensor->controller and actuator->controller
#      go through the uplink relay and controller->actuator through the downlink relay; every
#      node that is not `[clock] reference` synchronises to the clock server before it
#      listens;
#   3. waits for every process to announce its address, sends the Start (`ncs start`, epoch
#      now + 2 s), waits for the run's duration plus a margin while watching every process;
#   4. stops everything it started (also on Ctrl-C / SIGTERM, on any error, and when a
#      process dies, which it reports with the tail of that process's stderr), collects the
#      outputs in runs/<name>-<timestamp>/ (traces, stats, clock-sync snapshots, relay stats,
#      logs, experiment.toml), runs `ncs report` on it and prints the summary.
#
# Exit codes: 0 run and report done; 1 a process failed or the run did not end in time; 64
# bad usage; 66 FILE missing; 69 a binary is missing; 78 FILE invalid; 130/143 interrupted.
#
# Environment (all optional):
#   NCS_BIN_DIR          use the binaries there and do not build (default: target/release)
#   NCS_RUN_ROOT         where run directories go (default: runs/ in the repository)
#   NCS_START_LEAD       time from the Start to the epoch (default 2s)
#   NCS_ANNOUNCE_TIMEOUT seconds each process may take to announce (default 60)
#   NCS_RUN_MARGIN       seconds allowed past the run's end for the nodes to finish (default 20)
#   NCS_RUN_NO_REPORT=1  skip `ncs report`
set -uo pipefail

die() {
    local code=$1
    shift
    echo "run-local: $*" >&2
    exit "$code"
}

[ $# -le 1 ] || die 64 "usage: $0 [FILE]"
ROOT=$(cd "$(dirname "$0")/.." && pwd)
FILE=${1:-$ROOT/configs/default.toml}
[ -f "$FILE" ] || die 66 "no such experiment file: $FILE"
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
    echo "run-local: build done in $(($(date +%s) - build_started)) s" >&2
fi
for b in clocksync plant-sim sensor-node controller-node actuator-node ncs; do
    [ -x "$BIN/$b" ] || die 69 "missing binary $BIN/$b"
done
HAVE_RELAY=0
[ -x "$BIN/netem-relay" ] && HAVE_RELAY=1

validated=$("$BIN/ncs" validate "$FILE" 2>&1) || {
    echo "$validated" >&2
    exit 78
}

# What the script needs from the file (defaults as in the schema); the daemons read the rest.
vars=$(python3 - "$FILE" <<'EOF'
import os, re, shlex, sys, tomllib
path = sys.argv[1]
with open(path, "rb") as f:
    doc = tomllib.load(f)
run = doc.get("run", {})
net = doc.get("network", {})
key = doc.get("nodes", {}).get("key-file")
if key and not os.path.isabs(key):
    key = os.path.join(os.path.dirname(path), key)
name = re.sub(r"[^A-Za-z0-9_.-]+", "-", str(run.get("name", "run"))) or "run"
print(f"RUN_NAME={shlex.quote(name)}")
print(f"REFERENCE={shlex.quote(doc.get('clock', {}).get('reference', 'actuator'))}")
print(f"JUGGLE_UP={int(net.get('uplink', {}).get('juggle', 0))}")
print(f"JUGGLE_DOWN={int(net.get('downlink', {}).get('juggle', 0))}")
print(f"KEY_FILE={shlex.quote(key or '')}")
EOF
) || die 78 "could not read $FILE"
eval "$vars"
# `ncs validate` prints "FILE: ok (N steps of P ms)": the run lasts N * P ms.
RUN_MS=$(echo "$validated" | sed -n 's/.*ok (\([0-9]*\) steps of \([0-9.]*\) ms).*/\1 \2/p' |
    awk '{printf "%d", $1 * $2}')
[ -n "$RUN_MS" ] || die 78 "could not read the run's length from: $validated"
LEAD_MS=$(python3 -c '
import re, sys
m = re.fullmatch(r"([0-9.]+)(ms|s)", sys.argv[1])
print(int(float(m[1]) * (1 if m[2] == "ms" else 1000)) if m else "")' "$START_LEAD")
[ -n "$LEAD_MS" ] || die 64 "NCS_START_LEAD must look like 2s or 1500ms, not $START_LEAD"

# ------------------------------------------------------------------------- run directory
STAMP=$(date +%Y%m%d-%H%M%S)
RUN=$RUN_ROOT/$RUN_NAME-$STAMP
[ -e "$RUN" ] && RUN=$RUN-$$
mkdir -p "$RUN/logs" || die 1 "cannot create $RUN"
LOGS=$RUN/logs
cp "$FILE" "$RUN/experiment.toml"
: >"$RUN/processes.txt"

# --------------------------------------------------------------------- process supervision
PIDS=()
NAMES=()
REAPED=()
CLEANED=0

# index_of NAME: the process's index in PIDS/NAMES/REAPED.
index_of() {
    local i
    for i in "${!NAMES[@]}"; do
        if [ "${NAMES[$i]}" = "$1" ]; then
            echo "$i"
            return 0
        fi
    done
    return 1
}

# running INDEX: whether that process is still running. A process is never signalled or
# probed after it was reaped (REAPED set): its pid may belong to someone else by then.
running() {
    [ -z "${REAPED[$1]}" ] && kill -0 "${PIDS[$1]}" 2>/dev/null
}

tail_stderr() {
    echo "---- $1: last lines of $LOGS/$1.err" >&2
    tail -n 15 "$LOGS/$1.err" >&2 2>/dev/null
    echo "----" >&2
}

# start NAME COMMAND...: in the background, stdout and stderr to logs/NAME.{out,err}.
start() {
    local name=$1
    shift
    "$@" >"$LOGS/$name.out" 2>"$LOGS/$name.err" </dev/null &
    PIDS+=($!)
    NAMES+=("$name")
    REAPED+=("")
    echo "$name $!" >>"$RUN/processes.txt"
}

# stop_all: TERM every process still running, KILL what is left after 5 s, reap them all.
stop_all() {
    local i waited=0 alive
    for i in "${!PIDS[@]}"; do
        running "$i" && kill -TERM "${PIDS[$i]}" 2>/dev/null
    done
    while :; do
        alive=0
        for i in "${!PIDS[@]}"; do
            running "$i" && alive=1
        done
        [ $alive = 0 ] && break
        if [ $waited -ge 50 ]; then
            for i in "${!PIDS[@]}"; do
                running "$i" && kill -KILL "${PIDS[$i]}" 2>/dev/null
            done
            break
        fi
        sleep 0.1
        waited=$((waited + 1))
    done
    for i in "${!PIDS[@]}"; do
        if [ -z "${REAPED[$i]}" ]; then
            wait "${PIDS[$i]}" 2>/dev/null
            REAPED[$i]=$?
        fi
    done
}

cleanup() {
    [ $CLEANED = 1 ] && return
    CLEANED=1
    [ ${#PIDS[@]} -gt 0 ] && stop_all
}
trap cleanup EXIT
trap 'echo "run-local: interrupted; stopping everything" >&2; exit 130' INT
trap 'echo "run-local: terminated; stopping everything" >&2; exit 143' TERM

# check_all: fail (and report) if any process ended with a non-zero code; records the exit
# code of those that ended.
check_all() {
    local i pid rc
    for i in "${!PIDS[@]}"; do
        pid=${PIDS[$i]}
        [ -n "${REAPED[$i]}" ] && continue
        running "$i" && continue
        wait "$pid"
        rc=$?
        REAPED[$i]=$rc
        if [ "$rc" != 0 ]; then
            echo "run-local: ${NAMES[$i]} (pid $pid) exited with code $rc" >&2
            tail_stderr "${NAMES[$i]}"
            echo "run-local: outputs so far in $RUN" >&2
            exit 1
        fi
    done
}

# announced NAME: wait (bounded) for the process's announce line, into ANNOUNCE. Not to be
# called in a subshell: it must see (and reap) the script's own children.
ANNOUNCE=
announced() {
    local name=$1 waited=0 line
    local limit=$((ANNOUNCE_TIMEOUT * 10))
    while :; do
        line=$(grep -m1 '"node":' "$LOGS/$name.out" 2>/dev/null)
        if [ -n "$line" ]; then
            ANNOUNCE=$line
            return 0
        fi
        check_all
        if ! running "$(index_of "$name")"; then
            echo "run-local: $name ended before announcing its address" >&2
            tail_stderr "$name"
            exit 1
        fi
        if [ $waited -ge $limit ]; then
            echo "run-local: $name did not announce its address within ${ANNOUNCE_TIMEOUT} s" >&2
            tail_stderr "$name"
            exit 1
        fi
        sleep 0.1
        waited=$((waited + 1))
    done
}

# listen_of LINE [FLOW]: the listen address in an announce line (a relay's: of its flow).
listen_of() {
    python3 -c '
import json, sys
d = json.loads(sys.argv[1])
if "flows" in d:
    print(next(f["listen"] for f in d["flows"] if f["name"] == sys.argv[2]))
else:
    print(d["listen"])' "$@"
}

# ---------------------------------------------------------------------------------- ports
read -r P_CLOCK P_CTRL P_ACT P_UP P_DOWN P_JUA P_JUB P_JDA P_JDB < <(python3 -c '
import socket
s = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(9)]
for x in s:
    x.bind(("127.0.0.1", 0))
print(" ".join(str(x.getsockname()[1]) for x in s))')
LO=127.0.0.1
CLOCK=$LO:$P_CLOCK
CTRL=$LO:$P_CTRL
ACT=$LO:$P_ACT

# ------------------------------------------------------------------------------- processes
echo "run-local: $(basename "$FILE") -> $RUN" >&2
key_args=()
[ -n "$KEY_FILE" ] && key_args=(--key-file "$KEY_FILE")
# `Listening` (info) on stderr says the server is ready.
start clocksync env RUST_LOG=info "$BIN/clocksync" serve --listen "$CLOCK" "${key_args[@]}"
for _ in $(seq 1 $((ANNOUNCE_TIMEOUT * 10))); do
    grep -q "Listening" "$LOGS/clocksync.err" 2>/dev/null && break
    check_all
    sleep 0.1
done
grep -q "Listening" "$LOGS/clocksync.err" || {
    echo "run-local: clocksync serve did not start listening on $CLOCK" >&2
    tail_stderr clocksync
    exit 1
}

clock_args=(--clock-server "$CLOCK")
start plant "$BIN/plant-sim" --config "$FILE" --out "$RUN" --daq "$LO:0" "${clock_args[@]}"

# relay FLOW LISTEN_PORT FORWARD JUGGLE JUGGLE_PORT_A JUGGLE_PORT_B: one hop, or two juggling
# hops (a: entry, b: its peer) for one direction.
relay() {
    local flow=$1 port=$2 forward=$3 juggle=$4 ja=$5 jb=$6
    local common=(--config "$FILE" --flow "$flow" --forward "$forward")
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
else
    echo "run-local: no netem-relay binary: nodes talk directly, [network] is not applied" >&2
    TO_CONTROLLER=$CTRL
    TO_ACTUATOR=$ACT
fi

announced plant
DAQ=$(listen_of "$ANNOUNCE")
start actuator "$BIN/actuator-node" --config "$FILE" --out "$RUN" --listen "$ACT" \
    --controller "$TO_CONTROLLER" --daq "$DAQ" "${clock_args[@]}"
start controller "$BIN/controller-node" --config "$FILE" --out "$RUN" --listen "$CTRL" \
    --actuator "$TO_ACTUATOR" "${clock_args[@]}"
start sensor "$BIN/sensor-node" --config "$FILE" --out "$RUN" --listen "$LO:0" \
    --controller "$TO_CONTROLLER" --daq "$DAQ" "${clock_args[@]}"

for name in "${NAMES[@]}"; do
    case $name in relay-*) announced "$name" ;; esac
done
announced actuator
announced controller
announced sensor
SENSOR=$(listen_of "$ANNOUNCE")
echo "run-local: every process is up (reference clock: $REFERENCE, served on $CLOCK)" >&2

# ------------------------------------------------------------------------------------ run
"$BIN/ncs" start --config "$FILE" --to "$DAQ" --to "$SENSOR" --to "$CTRL" --to "$ACT" \
    --lead "$START_LEAD" >"$RUN/start.json" 2>"$LOGS/start.err" || {
    tail_stderr start
    exit 1
}
echo "run-local: started; the run lasts $((RUN_MS / 1000)).$(printf %03d $((RUN_MS % 1000))) s" >&2

NODES=(plant sensor controller actuator)
limit=$(((LEAD_MS + RUN_MS) / 100 + MARGIN * 10))
waited=0
while :; do
    check_all
    still=()
    for name in "${NODES[@]}"; do
        running "$(index_of "$name")" && still+=("$name")
    done
    [ ${#still[@]} = 0 ] && break
    if [ $waited -ge $limit ]; then
        echo "run-local: still running ${MARGIN} s after the run's end: ${still[*]}" >&2
        for name in "${still[@]}"; do tail_stderr "$name"; done
        exit 1
    fi
    # Any infrastructure process that ends during the run is a failure.
    for name in "${NAMES[@]}"; do
        case $name in
        clocksync | relay-*)
            if ! running "$(index_of "$name")"; then
                check_all
                echo "run-local: $name ended during the run" >&2
                tail_stderr "$name"
                exit 1
            fi
            ;;
        esac
    done
    sleep 0.1
    waited=$((waited + 1))
done
check_all
# The relays write their stats when they stop.
stop_all
for d in "$RUN"/relays/*/; do
    [ -d "$d" ] && [ ! -f "$d/relay-stats.json" ] && echo "run-local: no relay stats in $d" >&2
done

# --------------------------------------------------------------------------------- report
echo "run directory: $RUN"
if [ "${NCS_RUN_NO_REPORT:-0}" = 1 ]; then
    exit 0
fi
"$BIN/ncs" report "$RUN" >"$RUN/report.txt" 2>"$LOGS/report.err"
rc=$?
if [ $rc = 0 ]; then
    cat "$RUN/report.txt"
elif [ $rc = 69 ]; then
    echo "run-local: ncs report is not available in this build; traces are in $RUN" >&2
else
    echo "run-local: ncs report failed (code $rc)" >&2
    tail_stderr report
    exit 1
fi
# The clock-sync snapshots of the nodes (the report shows the bound; these add the rest).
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
    print(f"  clock {role:<11} ±{(c.get('uncertainty-ns') or 0) / 1e3:.1f} us, rtt min "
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
