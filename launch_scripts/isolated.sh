#!/usr/bin/env bash
# Runs CMD in a fresh network namespace that has only loopback, with multicast on, so that DDS
# discovery (Fast DDS, RustDDS) finds peers on this machine and nothing leaves it.
set -euo pipefail

usage() {
    cat <<'USAGE'
Usage: launch_scripts/isolated.sh CMD [ARGS...]

Runs CMD in a new network namespace (unshare -n) with only the loopback interface, up and with
multicast enabled and a 224.0.0.0/4 route on it. DDS participants started inside discover each
other over loopback only. Needs root (or user namespaces) and iproute2 (`ip`).
The exit status is CMD's. Already inside such a namespace (no interface but lo), CMD runs as is.
USAGE
}

if [[ $# -eq 0 ]]; then usage >&2; exit 2; fi
if [[ "$1" == "-h" || "$1" == "--help" ]]; then usage; exit 0; fi

command -v ip >/dev/null 2>&1 || { echo "isolated.sh: 'ip' not found (apt-get install iproute2)" >&2; exit 1; }
# Nested call: this namespace already has loopback only (and multicast on it): run CMD here.
if ! ip -o link show | grep -qv ': lo:' && ip -o link show lo | grep -q MULTICAST; then
    exec "$@"
fi

command -v unshare >/dev/null 2>&1 || { echo "isolated.sh: 'unshare' not found (apt-get install util-linux)" >&2; exit 1; }
UNSHARE=(unshare -n)
if [[ $(id -u) -ne 0 ]]; then UNSHARE=(unshare -r -n); fi

# exec keeps one process tree: a signal to this script reaches CMD (unshare execs bash, bash execs CMD).
exec "${UNSHARE[@]}" bash -c '
    set -e
    ip link set lo up
    ip link set lo multicast on
    ip route add 224.0.0.0/4 dev lo
    exec "$@"' isolated.sh "$@"
