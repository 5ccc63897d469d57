#!/usr/bin/env bash
# Latency benchmark: benches/latency/run.sh [SECONDS=20] [RATE=500]
#
# Starts, inside an isolated network namespace (launch_scripts/isolated.sh), `bagger arbiter`
# (realtime mode, config/reacher.yaml, M = 32) and, beside it in the same run, a Rust relay that
# does no work (`latency_probe relay`: subscribes to observation and expert/command, publishes
# the expert's command on relay/command), then the Rust measuring node (`latency_probe probe`),
# which trains the arbiter's model with one short episode and then publishes an observation and
# the expert's command at RATE Hz for SECONDS, timing each step to each output.
#
# Environment:
#   LAYOUT=topic       (default) the novice is `bagger novice`, over DDS (observation -> novice
#                      node -> novice/command -> arbiter)
#   LAYOUT=in_process  the arbiter runs the novice policy itself (`-p novice:=in_process`)
#   PY_RELAY=1         also the plain rclpy relay (benches/latency/relay.py) as a third row
#   RELAY2=1           also a second, identical Rust relay (on relay2/command) as a control: the
#                      probe prints a `control:` line with the one-sided misses between the two
#                      relays (the floor of "missed by the arbiter only" on this machine, this run)
#   RT=1               every node of the bench (arbiter, novice, relays, probe) under SCHED_FIFO
#                      priority 20 (`chrt -f 20`), as a real-time deployment would run them: on a
#                      loaded machine it measures the nodes rather than the other processes
#   BAGGER_BIN, PROBE_BIN  the binaries (default: target/release/...; built when missing)
#   WAIT_FRACTION=0.9  the waits for the novice and the expert, and the step deadline, as a
#                      fraction of the period
#   TRACE=US           every node with BAGGER_DDS_LOOP_TRACE=US: RustDDS's event loop logs each
#                      section longer than US microseconds (vendor/README.md), and the arbiter
#                      with BAGGER_STEP_TRACE (src/ros/step_trace.rs: when each input was sent,
#                      received and taken, and each command handed to DDS); the run ends with
#                      benches/latency/trace_match.py's report (the misses against those lines)
#   BAGGER_DDS_LAZY_EVICTION=1  RustDDS's writers free acknowledged samples only on their 6 s
#                      timer, as upstream (vendor/README.md), for an A/B run with one build
#
# The waits for the novice and the expert, and the step deadline, are WAIT_FRACTION (default
# 0.9) of the period.
# Ends with one line:
# summary: rate_hz=R relay_p50_ms=.. relay_p99_ms=.. arbiter_p50_ms=.. arbiter_p99_ms=.. p99_diff_ms=.. relay_late=N arbiter_late=N
# (`*_late`: steps later than min(0.2 period, 5 ms), too late or lost).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
if [[ "${BAGGER_LATENCY_INNER:-}" != 1 ]]; then
    BIN="${BAGGER_BIN:-$ROOT/target/release/bagger}"
    PROBE="${PROBE_BIN:-$ROOT/target/release/examples/latency_probe}"
    if [[ ! -x "$BIN" || ! -x "$PROBE" ]]; then
        (cd "$ROOT" && cargo build --release --bin bagger --example latency_probe)
    fi
    export BAGGER_LATENCY_INNER=1
    exec "$ROOT/launch_scripts/isolated.sh" "$0" "$@"
fi
SECONDS_ARG="${1:-20}"
RATE="${2:-500}"
LAYOUT="${LAYOUT:-topic}"
BIN="${BAGGER_BIN:-$ROOT/target/release/bagger}"
PROBE="${PROBE_BIN:-$ROOT/target/release/examples/latency_probe}"
PY="$ROOT/.venv/bin/python"
export HOME="${HOME:-/tmp}" ROS_LOG_DIR="${ROS_LOG_DIR:-/tmp/bagger-bench-ros-log}"
LOGS="$(mktemp -d)"
WAIT_MS="$(python3 -c "print(round(1000.0 * ${WAIT_FRACTION:-0.9} / $RATE, 4))")"
case "$LAYOUT" in
    topic | in_process) ;;
    *) echo "run.sh: LAYOUT=$LAYOUT: topic | in_process" >&2; exit 2 ;;
esac
echo "latency bench: $SECONDS_ARG s at $RATE Hz, layout $LAYOUT, RT=${RT:-0}, waits and step deadline $WAIT_MS ms;" \
     "commit $(git -C "$ROOT" rev-parse --short HEAD 2>/dev/null || echo '?'); $(nproc) cores; load before:$(uptime | sed 's/.*load average://')"
RUN=()
if [[ "${RT:-0}" == 1 ]]; then RUN=(chrt -f 20); fi
if [[ -n "${TRACE:-}" ]]; then export BAGGER_DDS_LOOP_TRACE="$TRACE"; fi
ARB_ENV=()
if [[ -n "${TRACE:-}" ]]; then
    ARB_ENV=(env BAGGER_STEP_TRACE="$LOGS/arbiter-steps.csv")
    export BAGGER_PROBE_STEPS="$LOGS/probe-steps.csv"
fi
PIDS=()
"${RUN[@]}" "${ARB_ENV[@]}" "$BIN" arbiter --ros-args --params-file "$ROOT/config/reacher.yaml" -p mode:=realtime \
    -p mc_samples:=32 -p novice:="$LAYOUT" -p novice_timeout_ms:="$WAIT_MS" \
    -p expert_timeout_ms:="$WAIT_MS" -p step_deadline_ms:="$WAIT_MS" > "$LOGS/arbiter.log" 2>&1 &
PIDS+=($!)
if [[ "$LAYOUT" == topic ]]; then
    "${RUN[@]}" "$BIN" novice --ros-args --params-file "$ROOT/config/reacher.yaml" > "$LOGS/novice.log" 2>&1 &
    PIDS+=($!)
fi
"${RUN[@]}" "$PROBE" relay > "$LOGS/relay.log" 2>&1 &
PIDS+=($!)
PROBE_ARGS=(--layout="$LAYOUT")
if [[ "${RELAY2:-0}" == 1 ]]; then
    "${RUN[@]}" "$PROBE" relay relay2/command > "$LOGS/relay2.log" 2>&1 &
    PIDS+=($!)
    PROBE_ARGS+=(--relay2)
fi
if [[ "${PY_RELAY:-0}" == 1 ]]; then
    "${RUN[@]}" "$PY" "$ROOT/benches/latency/relay.py" relay_py/command > "$LOGS/relay_py.log" 2>&1 &
    PIDS+=($!)
    PROBE_ARGS+=(--py-relay)
fi
trap 'kill -INT "${PIDS[@]}" 2>/dev/null; wait "${PIDS[@]}" 2>/dev/null || true' EXIT
"${RUN[@]}" "$PROBE" probe "$SECONDS_ARG" "$RATE" "${PROBE_ARGS[@]}" > "$LOGS/probe.log" 2>&1 || {
    echo "run.sh: the probe failed; logs in $LOGS" >&2
    tail -n 20 "$LOGS/probe.log" >&2
    exit 1
}
echo "load after:$(uptime | sed 's/.*load average://'); logs: $LOGS"
# The probe's table, its summary line last.
grep -v '^\[\|^$\|dds-loop-trace' "$LOGS/probe.log" | grep -v '^summary:' || true
if [[ -n "${TRACE:-}" ]]; then
    # The arbiter writes its step trace when it stops.
    kill -INT "${PIDS[0]}" 2>/dev/null || true
    wait "${PIDS[0]}" 2>/dev/null || true
    python3 "$ROOT/benches/latency/trace_match.py" "$LOGS" || true
fi
grep '^summary:' "$LOGS/probe.log" | tail -n 1
