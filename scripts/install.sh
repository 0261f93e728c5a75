#!/usr/bin/env bash
# Install every binary of ncs: the loop's (ncs, plant-sim, sensor-node, controller-node,
# actuator-node, netem-relay, netprobe, clocksync) from the package `ncs`, and the web tier's
# ncs-web from the package `ncs-web`.
#
#   scripts/install.sh                 # into ~/.cargo/bin (cargo's default)
#   scripts/install.sh --root /usr/local
#
# Any argument is passed to both `cargo install` runs (e.g. `--root DIR`, `--features sdp` is
# for `ncs` only: run `cargo install --locked --path ncs --features sdp` for that).
# Exit codes: 0 installed; otherwise cargo's.
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
cargo install --locked --path "$ROOT/ncs" "$@"
cargo install --locked --path "$ROOT/web" "$@"
