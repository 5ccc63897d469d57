#!/usr/bin/env bash
# Latency benchmark: benches/latency/run.sh [SECONDS=60] [RATE=1000]
# Starts, inside an isolated network namespace, `bagger arbiter` (realtime mode, M = 32),
# `bagger novice`, a plain rclpy relay, and the measuring publisher/subscriber (bench.py).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
if [[ "${BAGGER_BENCH_INNER:-}" != 1 ]]; then
    export BAGGER_BENCH_INNER=1
    exec unshare -n bash -c 'ip link set lo up; ip link set lo multicast on; ip route add 224.0.0.0/4 dev lo; exec "$@"' _ "$0" "$@"
fi
SECONDS_ARG="${1:-60}"
RATE="${2:-1000}"
BIN="${BAGGER_BIN:-$ROOT/target/release/bagger}"
PY="$ROOT/.venv/bin/python"
export HOME="${HOME:-/tmp}" ROS_LOG_DIR="${ROS_LOG_DIR:-/tmp/bagger-bench-ros-log}"
LOGS="$(mktemp -d)"
PARAMS=(--params-file "$ROOT/config/reacher.yaml" -p mode:=realtime -p mc_samples:=32
        -p novice_timeout_ms:=0.9 -p expert_timeout_ms:=0.9)
"$BIN" arbiter --ros-args "${PARAMS[@]}" > "$LOGS/arbiter.log" 2>&1 & A=$!
"$BIN" novice --ros-args --params-file "$ROOT/config/reacher.yaml" > "$LOGS/novice.log" 2>&1 & N=$!
"$PY" "$ROOT/benches/latency/relay.py" > "$LOGS/relay.log" 2>&1 & R=$!
trap 'kill -INT $A $N $R 2>/dev/null; wait $A $N $R 2>/dev/null || true' EXIT
"$PY" "$ROOT/benches/latency/bench.py" "$SECONDS_ARG" "$RATE"
echo "logs: $LOGS"
