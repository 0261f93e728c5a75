#!/bin/sh
# Apply or clear the kernel-netem equivalent of an experiment's [network] section on a real
# host's network device.
#
#   scripts/netem.sh [--dry-run] apply DEV FILE [uplink|downlink]   (default: uplink)
#   scripts/netem.sh [--dry-run] clear DEV
#
# The commands come from `netem-relay tc --config FILE --dev DEV --flow FLOW`; what netem
# cannot express (preserve-order, the FIFO step channel, ...) is printed as
# "# not expressible" lines and left out, so read them before trusting a run. netem shapes
# the EGRESS of DEV: apply each direction on the host that sends it. With the nodes' ports
# in the file's [nodes], only the loop's UDP packets are shaped (clock sync and ssh are not).
#
# Refuses (exit 69, EX_UNAVAILABLE) when the kernel has no sch_netem, before touching
# anything. --dry-run prints the commands and runs nothing.
#
# Environment: NETEM_RELAY (the netem-relay binary; default: on PATH, else target/release),
# NETEM_SH_TC (tc; default `tc`), NETEM_SH_MODPROBE (modprobe; default `modprobe`).
set -eu

usage() {
    echo "usage: $0 [--dry-run] apply DEV FILE [uplink|downlink] | [--dry-run] clear DEV" >&2
    exit 64
}

dry_run=0
if [ "${1:-}" = "--dry-run" ]; then
    dry_run=1
    shift
fi
[ $# -ge 2 ] || usage
action=$1
dev=$2
tc_cmd=${NETEM_SH_TC:-tc}
modprobe_cmd=${NETEM_SH_MODPROBE:-modprobe}

relay_bin() {
    if [ -n "${NETEM_RELAY:-}" ]; then
        echo "$NETEM_RELAY"
    elif command -v netem-relay >/dev/null 2>&1; then
        command -v netem-relay
    else
        echo "$(dirname "$0")/../target/release/netem-relay"
    fi
}

# Is sch_netem there? Built in or loaded (/sys/module), or loadable (modprobe -n).
have_netem() {
    [ -d /sys/module/sch_netem ] && return 0
    command -v "$modprobe_cmd" >/dev/null 2>&1 || return 1
    "$modprobe_cmd" -n sch_netem >/dev/null 2>&1
}

refuse_without_netem() {
    if ! have_netem; then
        echo "netem.sh: this kernel has no sch_netem (not built in, not loaded, and \`$modprobe_cmd -n sch_netem\` fails): kernel netem is unavailable here; use netem-relay instead" >&2
        exit 69
    fi
}

run() {
    if [ "$dry_run" = 1 ]; then
        echo "$*"
    else
        echo "+ $*" >&2
        "$@"
    fi
}

case "$action" in
    apply)
        [ $# -ge 3 ] || usage
        file=$3
        flow=${4:-uplink}
        case "$flow" in uplink|downlink) ;; *) usage ;; esac
        commands=$("$(relay_bin)" tc --config "$file" --dev "$dev" --flow "$flow") || {
            echo "netem.sh: could not translate $file" >&2
            exit 78
        }
        # The notes first, so they are read before anything changes.
        printf '%s\n' "$commands" | grep '^#' >&2 || true
        [ "$dry_run" = 1 ] || refuse_without_netem
        printf '%s\n' "$commands" | grep '^tc ' | while IFS= read -r line; do
            # shellcheck disable=SC2086 # the words of a generated command line
            set -- $line
            shift
            if [ "$dry_run" = 1 ]; then
                echo "$line"
            else
                echo "+ $line" >&2
                "$tc_cmd" "$@" || {
                    echo "netem.sh: \`$line\` failed (is sch_netem usable here, and are you root?)" >&2
                    exit 69
                }
            fi
        done
        ;;
    clear)
        [ "$dry_run" = 1 ] || refuse_without_netem
        if [ "$dry_run" = 1 ]; then
            echo "tc qdisc del dev $dev root"
        else
            run "$tc_cmd" qdisc del dev "$dev" root
        fi
        ;;
    *)
        usage
        ;;
esac
