#!/usr/bin/env bash
# Runs a command with DIR on a small private tmpfs: the full or read-only disk of the fault
# tests. Usage: in_tmpfs.sh SIZE ro|rw DIR OUT -- CMD [ARGS...]
#   SIZE  tmpfs size (e.g. 64k); ro mounts it read-only.
#   OUT   after CMD exits, DIR's files are copied here (the tmpfs goes with the namespace).
# The mount lives in a private mount namespace (unshare -m): nothing on the machine changes.
# SIGINT/SIGTERM are passed on to CMD, so it can close its files before the copy.
set -euo pipefail
if [[ $# -lt 6 || "$5" != "--" ]]; then
    echo "usage: in_tmpfs.sh SIZE ro|rw DIR OUT -- CMD [ARGS...]" >&2
    exit 2
fi
SIZE=$1 MODE=$2 DIR=$3 OUT=$4
shift 5
mkdir -p "$DIR" "$OUT"
exec unshare -m --propagation private bash -c '
    set -euo pipefail
    size=$1 mode=$2 dir=$3 out=$4
    shift 4
    mount -t tmpfs -o "size=$size,mode=0755" tmpfs "$dir"
    if [[ $mode == ro ]]; then mount -o remount,ro "$dir"; fi
    "$@" &
    child=$!
    trap "kill -TERM $child 2>/dev/null || true" TERM INT
    set +e
    wait $child; rc=$?
    # A signal interrupts the first wait: wait for the child to finish closing.
    while kill -0 $child 2>/dev/null; do wait $child; rc=$?; done
    cp -a "$dir"/. "$out"/ 2>/dev/null
    exit $rc
' in_tmpfs "$SIZE" "$MODE" "$DIR" "$OUT" "$@"
