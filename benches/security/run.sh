#!/usr/bin/env bash
# The cost of launch_scripts/demo.sh --secure, measured in one run (issue 11):
#   startup  - `bagger arbiter` alone (startup_wait_ms:=0): process start to its " up: " line,
#              without and with DDS Security (enclave /bagger_arbiter), alternating, REPS each;
#   per step - the lockstep Reacher loop (demo.sh, EPISODES episodes) without and with --secure:
#              observation -> arbiter command latency per step, seen by a monitor node.
# Usage: benches/security/run.sh [REPS=5] [EPISODES=3]   (inside a fresh network namespace)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
if [[ "${1:-}" != "--_inside" ]]; then
    exec "$ROOT/launch_scripts/isolated.sh" "$0" --_inside "$@"
fi
shift
export HOME="${HOME:-/tmp}" ROS_LOG_DIR="${ROS_LOG_DIR:-/tmp/bagger-bench-ros-log}" PYTHONUNBUFFERED=1
exec "$ROOT/.venv/bin/python" "$ROOT/benches/security/bench.py" "${1:-5}" "${2:-3}"
