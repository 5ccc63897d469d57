#!/usr/bin/env bash
# Runs a command in a fresh network namespace with only loopback (multicast on), so that DDS
# discovery never leaves this machine. Usage: tests/python/run_isolated.sh CMD ARGS...
set -euo pipefail
exec unshare -n bash -c 'ip link set lo up; ip link set lo multicast on; ip route add 224.0.0.0/4 dev lo; exec "$@"' _ "$@"
