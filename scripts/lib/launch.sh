# shellcheck shell=bash
# Shared pieces of the launchers (scripts/run-local.sh, scripts/run-netns.sh,
# scripts/run-hosts.sh): reading the experiment file, supervising background processes,
# waiting for announce lines, stopping everything, running the report. Sourced, not executed
# (bash reads a sourced file whole before running it, so editing this file cannot disturb a
# launcher that is already running; scripts/soak.sh snapshots only the launcher itself).
#
# Why a library: every launcher must do the same careful supervision (a process that dies is
# reported with its stderr, nothing is left running, a stuck process is killed after 5 s, and
# a process already reaped is never signalled again: its pid may belong to someone else by
# then); one copy of that logic is one place to get it right.
#
# A process that dies once the run has started (launch_run_started) does not end the launcher
# on the spot: the others are stopped as at the end of a run (TERM: each node finishes its
# tick, the actuator writes its safe input, traces and stats are written; KILL after 5 s), the
# outputs are collected (LAUNCH_COLLECT), `ncs report` runs, and the launcher exits 1. The
# report reads processes.json, this library's record of how every process ended, and marks
# the run as failed, naming the process and when it died (docs/reports.md).
#
# Every process started gets NCS_EXIT_WITH_PARENT set to the launcher's pid: the daemons then
# ask the kernel for SIGTERM when the launcher ends (PR_SET_PDEATHSIG), so even a launcher
# killed with SIGKILL, which can stop nothing, leaves nothing running.
#
# The caller sets, before using the functions:
#   LAUNCH_TAG   prefix of messages ("run-netns")
#   RUN, LOGS    the run directory and its logs/ directory (after launch_make_run_dir)
#   LAUNCH_BIN   the directory of the `ncs` that reports a failed run
#   ANNOUNCE_TIMEOUT (seconds, default 60)
#   LAUNCH_PRE_STOP (optional) a function a failed run calls before stopping the processes
#                (run-hosts.sh: TERM the remote daemons, whose ssh clients pass no signal)
#   LAUNCH_COLLECT (optional) a function that brings the outputs into RUN after everything
#                stopped (run-hosts.sh: from the other hosts)
#   LAUNCH_SAME_CLOCK 1 (default) if this host's CLOCK_MONOTONIC is the run's reference time
#                (every process on this host), 0 if not; processes.json says which
# and calls `trap launch_cleanup EXIT` (launch_cleanup runs LAUNCH_EXTRA_CLEANUP, a function
# name, after stopping the processes, if set).

LAUNCH_TAG=${LAUNCH_TAG:-launch}
ANNOUNCE_TIMEOUT=${ANNOUNCE_TIMEOUT:-60}
LAUNCH_EXTRA_CLEANUP=${LAUNCH_EXTRA_CLEANUP:-}
LAUNCH_PRE_STOP=${LAUNCH_PRE_STOP:-}
LAUNCH_COLLECT=${LAUNCH_COLLECT:-}
LAUNCH_SAME_CLOCK=${LAUNCH_SAME_CLOCK:-1}
LAUNCH_BIN=${LAUNCH_BIN:-}
PIDS=()
NAMES=()
REAPED=()
# How each process ended: exited (by itself, code 0), died (by itself, during the run, with a
# non-zero code, or an infrastructure process that ended), overran (still running past the
# run's end), stopped (TERM from the launcher), killed (KILL from the launcher); and when the
# launcher saw it end (EPOCHREALTIME, microseconds).
ENDED=()
ENDED_AT_US=()
LAUNCH_CLEANED=0
LAUNCH_RUNNING=0
LAUNCH_FAILURE=

LAUNCH_LIB_DIR=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
LAUNCH_SETS=()
LAUNCH_ARGS=()
LAUNCH_SETS_DIR=
LAUNCH_PROGRESS_PID=
# The controller trace the progress line reads the live tracking error from (empty: elapsed
# time only, e.g. when the controller writes on another host).
LAUNCH_PROGRESS_TRACE=${LAUNCH_PROGRESS_TRACE:-}

# launch_take_sets ARGS...: takes every `--set KEY=VALUE` (or `--set=KEY=VALUE`) out of ARGS
# into LAUNCH_SETS (as `ncs sim --set` reads them: repeatable, values read as TOML) and
# leaves the other arguments, in order, in LAUNCH_ARGS. A launcher calls it first:
#   launch_take_sets "$@"; set -- "${LAUNCH_ARGS[@]+"${LAUNCH_ARGS[@]}"}"
launch_take_sets() {
    LAUNCH_SETS=()
    LAUNCH_ARGS=()
    while [ $# -gt 0 ]; do
        case $1 in
        --set)
            [ $# -ge 2 ] || die 64 "--set needs KEY=VALUE"
            LAUNCH_SETS+=(--set "$2")
            shift 2
            ;;
        --set=*)
            LAUNCH_SETS+=(--set "${1#--set=}")
            shift
            ;;
        *)
            LAUNCH_ARGS+=("$1")
            shift
            ;;
        esac
    done
}

# launch_apply_sets BIN: with --set overrides, resolves FILE with them (`ncs resolve`, exit 78
# if a key or value is refused) into a private temporary file and points FILE at it, so that
# every later step (validation, the run's experiment.toml, the daemons) reads the overridden
# experiment. Removed by launch_cleanup.
launch_apply_sets() {
    [ ${#LAUNCH_SETS[@]} -gt 0 ] || return 0
    LAUNCH_SETS_DIR=$(mktemp -d "${TMPDIR:-/tmp}/ncs-launch-XXXXXX") ||
        die 1 "cannot create a temporary directory for the --set overrides"
    # Until the launcher's own trap (launch_cleanup) replaces this one.
    trap 'rm -rf "$LAUNCH_SETS_DIR"' EXIT
    local resolved
    resolved=$LAUNCH_SETS_DIR/$(basename "$FILE")
    "$1/ncs" resolve "$FILE" "${LAUNCH_SETS[@]}" >"$resolved" ||
        die 78 "cannot apply ${LAUNCH_SETS[*]} to $FILE"
    FILE=$resolved
}

# launch_progress_start TOTAL_MS: the progress line (scripts/lib/progress.py, on stderr:
# elapsed time and the live tracking error from LAUNCH_PROGRESS_TRACE), until
# launch_progress_stop. Nothing when python3 or the script is missing, or NCS_PROGRESS=0.
launch_progress_start() {
    [ "${NCS_PROGRESS:-1}" = 0 ] && return 0
    [ -f "$LAUNCH_LIB_DIR/progress.py" ] || return 0
    command -v python3 >/dev/null 2>&1 || return 0
    local trace=()
    [ -n "$LAUNCH_PROGRESS_TRACE" ] && trace=("$LAUNCH_PROGRESS_TRACE")
    python3 "$LAUNCH_LIB_DIR/progress.py" "$LAUNCH_TAG" "$1" "${trace[@]+"${trace[@]}"}" </dev/null &
    LAUNCH_PROGRESS_PID=$!
}

# launch_progress_stop: ends the progress line (and waits for it, so that it is cleared
# before anything else is printed).
launch_progress_stop() {
    [ -n "$LAUNCH_PROGRESS_PID" ] || return 0
    kill -TERM "$LAUNCH_PROGRESS_PID" 2>/dev/null
    wait "$LAUNCH_PROGRESS_PID" 2>/dev/null
    LAUNCH_PROGRESS_PID=
}

# die CODE MESSAGE...
die() {
    local code=$1
    shift
    echo "$LAUNCH_TAG: $*" >&2
    exit "$code"
}

# launch_read_experiment BIN FILE: validates FILE with `ncs validate` (exit 78 if invalid) and
# sets RUN_NAME, REFERENCE, JUGGLE_UP, JUGGLE_DOWN, JUGGLE_SUP, KEY_FILE (absolute or empty),
# REMOTE_SUPERVISION, RUN_MS and
# the node table NODE_HOST_<role>, NODE_ADDR_<role> (from [nodes.<role>], the supervisor's too).
launch_read_experiment() {
    local bin=$1 file=$2 validated vars
    validated=$("$bin/ncs" validate "$file" 2>&1) || {
        echo "$validated" >&2
        exit 78
    }
    vars=$(python3 - "$file" <<'EOF'
import os, re, shlex, sys, tomllib
path = sys.argv[1]
with open(path, "rb") as f:
    doc = tomllib.load(f)
run = doc.get("run", {})
net = doc.get("network", {})
nodes = doc.get("nodes", {})
key = nodes.get("key-file")
if key and not os.path.isabs(key):
    key = os.path.join(os.path.dirname(os.path.abspath(path)), key)
name = re.sub(r"[^A-Za-z0-9_.-]+", "-", str(run.get("name", "run"))) or "run"
print(f"RUN_NAME={shlex.quote(name)}")
print(f"REFERENCE={shlex.quote(doc.get('clock', {}).get('reference', 'actuator'))}")
print(f"JUGGLE_UP={int(net.get('uplink', {}).get('juggle', 0))}")
print(f"JUGGLE_DOWN={int(net.get('downlink', {}).get('juggle', 0))}")
print(f"JUGGLE_SUP={int(net.get('supervisor', {}).get('juggle', 0))}")
print(f"KEY_FILE={shlex.quote(key or '')}")
ctrl = doc.get("controller", {})
remote = ctrl.get("strategy") == "servo" and ctrl.get("servo", {}).get("supervision") == "remote"
print(f"REMOTE_SUPERVISION={int(remote)}")
for role in ("plant", "sensor", "controller", "actuator", "supervisor"):
    node = nodes.get(role, {})
    print(f"NODE_HOST_{role}={shlex.quote(str(node.get('host', '')))}")
    print(f"NODE_ADDR_{role}={shlex.quote(str(node.get('address', '127.0.0.1:0')))}")
EOF
    ) || die 78 "could not read $file"
    eval "$vars"
    # `ncs validate` prints "FILE: ok (N steps of P ms)": the run lasts N * P ms.
    RUN_MS=$(echo "$validated" | sed -n 's/.*ok (\([0-9]*\) steps of \([0-9.]*\) ms).*/\1 \2/p' |
        awk '{printf "%d", $1 * $2}')
    [ -n "$RUN_MS" ] || die 78 "could not read the run's length from: $validated"
}

# launch_lead_ms LEAD: "2s" / "1500ms" in milliseconds (empty if malformed).
launch_lead_ms() {
    python3 -c '
import re, sys
m = re.fullmatch(r"([0-9.]+)(ms|s)", sys.argv[1])
print(int(float(m[1]) * (1 if m[2] == "ms" else 1000)) if m else "")' "$1"
}

# launch_make_run_dir ROOT_DIR NAME FILE BIN: creates RUN (ROOT_DIR/NAME-<stamp>) and LOGS, and
# writes the resolved FILE (`ncs resolve`: defaults filled in, hinf gains inline, key file and
# explicit tree by absolute paths) as RUN/experiment.toml, so that `ncs report` can read it
# from the run directory and the run can be repeated from it.
launch_make_run_dir() {
    RUN=$1/$2-$(date +%Y%m%d-%H%M%S)
    [ -e "$RUN" ] && RUN=$RUN-$$
    mkdir -p "$RUN/logs" || die 1 "cannot create $RUN"
    LOGS=$RUN/logs
    "$4/ncs" resolve "$3" >"$RUN/experiment.toml" || die 78 "cannot resolve $3"
    : >"$RUN/processes.txt"
}

# launch_run_key BIN INSECURE: every run is authenticated. Unless FILE names a key
# (KEY_FILE set) or INSECURE is 1, writes a fresh random key to RUN/run.key (mode 0600, never
# printed), resolves FILE with `[nodes] key-file` pointing at it into RUN/experiment.toml, and
# points FILE and KEY_FILE at those two: the daemons, the clock server and the Start then all
# use the run's key. With INSECURE=1 and no key it warns that anyone can command the plant.
launch_run_key() {
    local bin=$1 insecure=$2
    [ -n "$KEY_FILE" ] && return 0
    if [ "$insecure" = 1 ]; then
        echo "$LAUNCH_TAG: WARNING: --insecure: no key, packets are not authenticated; any process that can reach a node's socket can command the plant" >&2
        return 0
    fi
    (umask 077 && head -c 32 /dev/urandom | od -An -tx1 | tr -d ' \n' >"$RUN/run.key") ||
        die 1 "cannot write the run's key $RUN/run.key"
    "$bin/ncs" resolve "$FILE" --set "nodes.key-file=\"$RUN/run.key\"" >"$RUN/experiment.toml" ||
        die 78 "cannot resolve $FILE with the run's key"
    FILE=$RUN/experiment.toml
    KEY_FILE=$RUN/run.key
}

# pid_of NAME
pid_of() {
    local i
    i=$(launch_index_of "$1") || return 1
    echo "${PIDS[$i]}"
}

# launch_index_of NAME: the process's index in PIDS/NAMES/REAPED.
launch_index_of() {
    local i
    for i in "${!NAMES[@]}"; do
        if [ "${NAMES[$i]}" = "$1" ]; then
            echo "$i"
            return 0
        fi
    done
    return 1
}

# launch_running INDEX: whether that process is still running. A process is never signalled
# or probed after it was reaped (REAPED set).
launch_running() {
    [ -n "$1" ] && [ -z "${REAPED[$1]}" ] && kill -0 "${PIDS[$1]}" 2>/dev/null
}

# running NAME: whether the process started as NAME is still running.
running() {
    launch_running "$(launch_index_of "$1")"
}

tail_stderr() {
    echo "---- $1: last lines of $LOGS/$1.err" >&2
    tail -n 15 "$LOGS/$1.err" >&2 2>/dev/null
    echo "----" >&2
}

# start NAME COMMAND...: in the background, stdout and stderr to logs/NAME.{out,err}. The
# process is told this shell's pid (NCS_EXIT_WITH_PARENT: it ends when this shell does).
start() {
    local name=$1 parent=$BASHPID
    shift
    NCS_EXIT_WITH_PARENT=$parent "$@" >"$LOGS/$name.out" 2>"$LOGS/$name.err" </dev/null &
    PIDS+=($!)
    NAMES+=("$name")
    REAPED+=("")
    ENDED+=("")
    ENDED_AT_US+=("")
    echo "$name $!" >>"$RUN/processes.txt"
}

# launch_now_us: this host's realtime clock in microseconds.
launch_now_us() {
    local now=$EPOCHREALTIME
    echo "${now//[!0-9]/}"
}

# launch_note_end INDEX HOW: records how and when (now) that process ended, unless recorded.
launch_note_end() {
    [ -n "${ENDED[$1]}" ] && return 0
    ENDED[$1]=$2
    ENDED_AT_US[$1]=$(launch_now_us)
}

# launch_run_started: from now on a process that dies fails the run (launch_run_failed)
# instead of ending the launcher at once: call it once the Start has been sent.
launch_run_started() {
    LAUNCH_RUNNING=1
}

# stop_all: TERM every process still running, KILL what is left after 5 s, reap them all.
stop_all() {
    local i waited=0 alive
    for i in "${!PIDS[@]}"; do
        if launch_running "$i"; then
            kill -TERM "${PIDS[$i]}" 2>/dev/null
            [ -z "${ENDED[$i]}" ] && ENDED[i]=stopped
        fi
    done
    while :; do
        alive=0
        for i in "${!PIDS[@]}"; do
            launch_running "$i" && alive=1
        done
        [ $alive = 0 ] && break
        if [ $waited -ge 50 ]; then
            for i in "${!PIDS[@]}"; do
                if launch_running "$i"; then
                    kill -KILL "${PIDS[$i]}" 2>/dev/null
                    ENDED[i]=killed
                fi
            done
            break
        fi
        sleep 0.1
        waited=$((waited + 1))
    done
    for i in "${!PIDS[@]}"; do
        if [ -z "${REAPED[$i]}" ]; then
            wait "${PIDS[$i]}" 2>/dev/null
            REAPED[i]=$?
            [ -z "${ENDED_AT_US[$i]}" ] && ENDED_AT_US[i]=$(launch_now_us)
        fi
    done
}

launch_cleanup() {
    [ $LAUNCH_CLEANED = 1 ] && return
    LAUNCH_CLEANED=1
    launch_progress_stop
    [ -n "$LAUNCH_SETS_DIR" ] && rm -rf "$LAUNCH_SETS_DIR"
    [ ${#PIDS[@]} -gt 0 ] && stop_all
    [ -n "$LAUNCH_EXTRA_CLEANUP" ] && "$LAUNCH_EXTRA_CLEANUP"
    return 0
}

# check_all: reaps every process that ended; if one ended with a non-zero code, reports it
# and exits 1, or once the run has started fails the run (launch_run_failed).
check_all() {
    local i pid rc
    for i in "${!PIDS[@]}"; do
        pid=${PIDS[$i]}
        [ -n "${REAPED[$i]}" ] && continue
        launch_running "$i" && continue
        wait "$pid"
        rc=$?
        REAPED[i]=$rc
        if [ "$rc" != 0 ]; then
            launch_progress_stop
            launch_note_end "$i" died
            echo "$LAUNCH_TAG: ${NAMES[$i]} (pid $pid) exited with code $rc$(launch_signal_of "$rc")" >&2
            tail_stderr "${NAMES[$i]}"
            [ $LAUNCH_RUNNING = 1 ] && launch_run_failed "${NAMES[$i]} exited with code $rc"
            echo "$LAUNCH_TAG: outputs so far in $RUN" >&2
            exit 1
        fi
        launch_note_end "$i" exited
    done
}

# launch_mark_stopped: every process still running is being stopped by the launcher (for a
# launcher that stops them otherwise than by stop_all's TERM).
launch_mark_stopped() {
    local i
    for i in "${!PIDS[@]}"; do
        launch_running "$i" && [ -z "${ENDED[$i]}" ] && ENDED[i]=stopped
    done
    return 0
}

# launch_wait_ended LIMIT_DS: wait (at most LIMIT_DS tenths of a second) until every process
# has ended by itself, reaping them; succeeds if they all did.
launch_wait_ended() {
    local limit=$1 waited=0 i alive
    while :; do
        alive=0
        for i in "${!PIDS[@]}"; do
            if launch_running "$i"; then
                alive=1
            elif [ -z "${REAPED[$i]}" ]; then
                wait "${PIDS[$i]}" 2>/dev/null
                REAPED[i]=$?
                launch_note_end "$i" exited
            fi
        done
        [ $alive = 0 ] && return 0
        [ $waited -ge "$limit" ] && return 1
        sleep 0.1
        waited=$((waited + 1))
    done
}

# launch_signal_of CODE: " (SIGNAME)" when CODE is 128 + a signal's number.
launch_signal_of() {
    local name
    [ "$1" -gt 128 ] 2>/dev/null || return 0
    name=$(kill -l "$(($1 - 128))" 2>/dev/null) || return 0
    echo " (SIG$name)"
}

# launch_run_failed REASON: one process died or overran during the run. Stops the others as
# at the end of a run (TERM, KILL after 5 s), collects the outputs, writes processes.json,
# runs `ncs report` (which marks the run as failed) and exits 1.
launch_run_failed() {
    LAUNCH_RUNNING=0
    LAUNCH_FAILURE=$1
    echo "$LAUNCH_TAG: the run failed: $1; stopping the other processes (TERM, KILL after 5 s) and collecting what they wrote" >&2
    [ -n "$LAUNCH_PRE_STOP" ] && "$LAUNCH_PRE_STOP"
    stop_all
    if [ -n "$LAUNCH_COLLECT" ]; then
        "$LAUNCH_COLLECT" || echo "$LAUNCH_TAG: collecting the outputs failed" >&2
    fi
    launch_report "$LAUNCH_BIN"
    echo "$LAUNCH_TAG: the run FAILED ($1); outputs in $RUN" >&2
    exit 1
}

# launch_write_record: processes.json, how every process started ended (read by `ncs
# report`: a run with a process that died or overran is a failed run).
launch_write_record() {
    local i lines=()
    for i in "${!PIDS[@]}"; do
        lines+=("${NAMES[$i]}	${PIDS[$i]}	${ENDED[$i]:-running}	${REAPED[$i]}	${ENDED_AT_US[$i]}")
    done
    python3 - "$RUN/processes.json" "$LAUNCH_TAG" "$LAUNCH_SAME_CLOCK" "$LAUNCH_FAILURE" "${lines[@]}" <<'EOF' || echo "$LAUNCH_TAG: could not write $RUN/processes.json" >&2
import json, signal, sys, time
path, launcher, same_clock, failure, *lines = sys.argv[1:]
# The launcher stamps ends on the realtime clock; the report wants CLOCK_MONOTONIC (reference
# time when every process runs on this host).
offset_ns = time.time_ns() - time.monotonic_ns()
processes = []
for line in lines:
    name, pid, ended, code, at_us = line.split("\t")
    entry = {"name": name, "pid": int(pid), "ended": ended}
    if code:
        entry["exit-code"] = int(code)
        if int(code) > 128:
            try:
                entry["signal"] = signal.Signals(int(code) - 128).name
            except ValueError:
                pass
    if at_us:
        entry["ended-at-monotonic-ns"] = int(at_us) * 1000 - offset_ns
    processes.append(entry)
record = {
    "version": 1,
    "launcher": launcher,
    "monotonic-is-reference-time": same_clock == "1",
    "failed": any(p["ended"] in ("died", "overran") for p in processes),
    "failure": failure or None,
    "processes": processes,
}
with open(path, "w") as f:
    json.dump(record, f, indent=2)
    f.write("\n")
EOF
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
        if ! running "$name"; then
            echo "$LAUNCH_TAG: $name ended before announcing its address" >&2
            tail_stderr "$name"
            exit 1
        fi
        if [ $waited -ge $limit ]; then
            echo "$LAUNCH_TAG: $name did not announce its address within ${ANNOUNCE_TIMEOUT} s" >&2
            tail_stderr "$name"
            exit 1
        fi
        sleep 0.1
        waited=$((waited + 1))
    done
}

# wait_stderr NAME PATTERN: wait (bounded) until logs/NAME.err contains PATTERN.
wait_stderr() {
    local name=$1 pattern=$2 i
    for i in $(seq 1 $((ANNOUNCE_TIMEOUT * 10))); do
        grep -q "$pattern" "$LOGS/$name.err" 2>/dev/null && return 0
        check_all
        sleep 0.1
    done
    echo "$LAUNCH_TAG: $name never printed \"$pattern\"" >&2
    tail_stderr "$name"
    exit 1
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

# wait_nodes_done LIMIT_DS NODE...: wait until every NODE (a name given to `start`) has ended,
# failing the run if one fails, if any other process (infrastructure: clock server, relays)
# ends first, or after LIMIT_DS tenths of a second.
wait_nodes_done() {
    local limit=$1 waited=0 name still i
    shift
    launch_progress_start $((${LEAD_MS:-0} + ${RUN_MS:-0}))
    while :; do
        check_all
        still=()
        for name in "$@"; do
            running "$name" && still+=("$name")
        done
        if [ ${#still[@]} = 0 ]; then
            launch_progress_stop
            return 0
        fi
        if [ $waited -ge "$limit" ]; then
            launch_progress_stop
            echo "$LAUNCH_TAG: still running past the run's end and margin: ${still[*]}" >&2
            for name in "${still[@]}"; do
                tail_stderr "$name"
                launch_note_end "$(launch_index_of "$name")" overran
            done
            [ $LAUNCH_RUNNING = 1 ] && launch_run_failed "still running past the run's end: ${still[*]}"
            exit 1
        fi
        for name in "${NAMES[@]}"; do
            case " $* " in *" $name "*) continue ;; esac
            if ! running "$name"; then
                check_all
                i=$(launch_index_of "$name")
                # It ended with code 0 (check_all noted it as exited): it should not end at all.
                launch_progress_stop
                ENDED[i]=died
                echo "$LAUNCH_TAG: $name ended during the run" >&2
                tail_stderr "$name"
                [ $LAUNCH_RUNNING = 1 ] && launch_run_failed "$name ended during the run"
                exit 1
            fi
        done
        sleep 0.1
        waited=$((waited + 1))
    done
}

# launch_report BIN: writes processes.json, then `ncs report RUN` into RUN/report.txt,
# printed (unless NCS_RUN_NO_REPORT=1).
launch_report() {
    local bin=$1 rc
    launch_write_record
    echo "run directory: $RUN"
    [ "${NCS_RUN_NO_REPORT:-0}" = 1 ] && return 0
    "$bin/ncs" report "$RUN" >"$RUN/report.txt" 2>"$LOGS/report.err"
    rc=$?
    if [ $rc = 0 ]; then
        cat "$RUN/report.txt"
    elif [ $rc = 69 ]; then
        echo "$LAUNCH_TAG: ncs report is not available in this build; traces are in $RUN" >&2
    else
        echo "$LAUNCH_TAG: ncs report failed (code $rc)" >&2
        tail_stderr report
        exit 1
    fi
}
