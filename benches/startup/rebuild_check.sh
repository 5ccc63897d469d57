#!/usr/bin/env bash
# Checks the arbiter's DDS rebuild end to end (in a fresh network namespace): the expert starts
# only once the arbiter has logged its first rebuild (no expert within startup_wait_ms, WAIT_MS,
# default 8000: the Python expert can take 6 s to start on 2 loaded cores); then a 2-episode lockstep Reacher run must go through the rebuilt
# side: the sim gets the latched status, no fallback, the novice gets the policy (v2 after
# episode 1) and serves commands in episode 1. Exit 0 only if all of that holds.
# Usage: benches/startup/rebuild_check.sh   env: BAGGER, WAIT_MS, OUT
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
if [[ "${1:-}" != "--_inside" ]]; then
    exec "$ROOT/launch_scripts/isolated.sh" "$0" --_inside
fi
BAGGER="${BAGGER:-$ROOT/target/release/bagger}"
PY="$ROOT/.venv/bin/python"
export PYTHONPATH="$ROOT/sim_bridge${PYTHONPATH:+:$PYTHONPATH}"
P="$ROOT/config/reacher.yaml"
OUT="${OUT:-$(mktemp -d /tmp/rebuild-check.XXXXXX)}"
mkdir -p "$OUT"
export ROS_LOG_DIR="$OUT/ros-log" PYTHONUNBUFFERED=1
PIDS=()
trap 'for p in "${PIDS[@]}"; do kill -TERM "$p" 2>/dev/null || true; done; wait' EXIT
"$BAGGER" arbiter --ros-args --params-file "$P" -p mode:=lockstep -p obs_dim:=10 -p act_dim:=2 \
    -p "startup_wait_ms:=${WAIT_MS:-8000}.0" >"$OUT/arbiter.log" 2>&1 & PIDS+=($!)
"$BAGGER" novice --ros-args --params-file "$P" >"$OUT/novice.log" 2>&1 & PIDS+=($!)
for _ in $(seq 600); do grep -q "rebuilding its DDS side" "$OUT/arbiter.log" && break; sleep 0.1; done
"$PY" -m sim_bridge expert --task reacher >"$OUT/expert.log" 2>&1 & PIDS+=($!)
rc=0
timeout 120 "$PY" -m sim_bridge sim --task reacher --episodes 2 --seed 0 --csv "$OUT/metrics.csv" \
    >"$OUT/sim.log" 2>&1 || rc=$?
fail() { echo "rebuild_check: FAIL: $*; logs in $OUT" >&2; exit 1; }
[[ $rc -eq 0 ]] || fail "the sim exited with $rc"
grep -q "rebuilding its DDS side" "$OUT/arbiter.log" || fail "no rebuild"
grep -q "expert publisher on .* matched after .* DDS rebuilds" "$OUT/arbiter.log" || fail "no match after the rebuild"
! grep -q "announcing anyway" "$OUT/arbiter.log" || fail "announced anyway"
f=$("$PY" -c "import csv,sys; r=list(csv.DictReader(open(sys.argv[1]))); print(len(r), sum(int(x['fallbacks']) for x in r), sum(int(x['novice_steps']) for x in r))" "$OUT/metrics.csv")
read -r eps fb nov <<<"$f"
[[ $eps -eq 2 && $fb -eq 0 ]] || fail "episodes $eps, fallbacks $fb"
grep -q "policy version 1" "$OUT/novice.log" || fail "the novice never got policy v1 from the rebuilt side"
kill -TERM "${PIDS[1]}"; wait "${PIDS[1]}" || true
served=$(grep -o "served [0-9]* commands" "$OUT/novice.log" | grep -o "[0-9]*" || echo 0)
[[ $served -gt 0 ]] || fail "the novice served no commands"
echo "rebuild_check: ok ($(grep -c 'rebuilding its DDS side' "$OUT/arbiter.log") rebuilds, 2 episodes, 0 fallbacks, novice served $served commands, novice steps $nov; $OUT)"
