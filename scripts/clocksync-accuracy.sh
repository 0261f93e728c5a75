#!/usr/bin/env bash
# Accuracy of clocksync on loopback against ground truth (both ends read one CLOCK_MONOTONIC;
# the probe distorts its own readings with --sim-offset-ns/--sim-drift-ppm).
#
#   scripts/clocksync-accuracy.sh RUNS [probe args...]
#   e.g. scripts/clocksync-accuracy.sh 10 --sim-offset-ns 5000000 --sim-drift-ppm 100
#
# Starts one `clocksync serve` on a free loopback port, runs `clocksync probe --json` RUNS
# times, prints one line per run and the median and worst |offset error| and |rate error|.
# Uses the release binary (build it with `cargo build --release -p ncs --bin clocksync`).
# CLOCKSYNC_SERVE_ARGS adds flags to the server (e.g. --user-rx-timestamps).
set -euo pipefail
runs=${1:?usage: $0 RUNS [probe args...]}
shift
root=$(cd "$(dirname "$0")/.." && pwd)
bin=${CLOCKSYNC_BIN:-$root/target/release/clocksync}
[[ -x $bin ]] || { echo "no binary at $bin: cargo build --release -p ncs --bin clocksync" >&2; exit 69; }
port=$(python3 "$root/scripts/lib/free_ports.py" 1)
# shellcheck disable=SC2086 # word splitting of the extra flags is intended
"$bin" serve --listen "127.0.0.1:$port" ${CLOCKSYNC_SERVE_ARGS:-} &
server=$!
trap 'kill $server 2>/dev/null || true' EXIT
sleep 0.2
out=$(mktemp)
for ((i = 0; i < runs; i++)); do
    "$bin" probe --server "127.0.0.1:$port" --json "$@" >>"$out"
done
python3 - "$out" <<'PY'
import json, statistics, sys
rows = [json.loads(line) for line in open(sys.argv[1])]
def stat(key, scale=1.0):
    v = [abs(r[key]) * scale for r in rows]
    return statistics.median(v), max(v)
print("run  offset_err_ns  rate_err_ppm  bound_ns  stat_2sigma_ns  rtt_min_ns  rtt_med_ns  used  rejected  meets  rx")
for i, r in enumerate(rows):
    print(f"{i:3d}  {r['offset_error_ns']:13.0f}  {r['rate_error_vs_truth_ppm']:12.4f}  "
          f"{r['uncertainty_ns']:8.0f}  {r['statistical_uncertainty_ns']:14.0f}  "
          f"{r['rtt_min_ns']:10d}  {r['rtt_median_ns']:10d}  "
          f"{r['samples_used']:4d}  {r['samples_rejected']:8d}  {str(r['meets_required_uncertainty']):5s}  {r['rx_timestamps']}")
om, ow = stat("offset_error_ns")
rm, rw = stat("rate_error_vs_truth_ppm")
um, uw = stat("uncertainty_ns")
sm, sw = stat("statistical_uncertainty_ns")
inside = sum(abs(r["offset_error_ns"]) <= r["uncertainty_ns"] for r in rows)
print(f"|offset error| ns: median {om:.0f}, worst {ow:.0f}")
print(f"|rate error| ppm:  median {rm:.4f}, worst {rw:.4f}")
print(f"bound ns:          median {um:.0f}, worst {uw:.0f}; error within bound in {inside}/{len(rows)} runs")
print(f"statistical ns:    median {sm:.0f}, worst {sw:.0f}")
PY
rm -f "$out"
