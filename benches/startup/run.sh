#!/usr/bin/env bash
# Startup stress: starts the loop's nodes (bagger arbiter, bagger novice, sim_bridge expert, in
# demo.sh's order) N times, each start in its own fresh network namespace (isolated.sh), under
# CPU load, and counts how the arbiter's match with the expert's publisher went:
#   matched  - within startup_wait_ms (the arbiter logged "expert publisher on ... matched")
#   rebuilt  - matched only after the arbiter rebuilt its DDS side ("rebuilding its DDS side")
#   anyway   - announced "anyway" without the expert matched
#   late     - of those, matched later ("matched late"), within LATE_S more seconds
#   never    - no match at all (anyway and not late), or the arbiter never came up
# With SIM=1 each start also runs one lockstep Reacher episode and sums its fallbacks.
# Usage: benches/startup/run.sh [N]   env: LOAD (busy loops, default 4), LATE_S (default 10),
#   BAGGER (binary, default target/release/bagger), OUT (directory), SIM (0/1),
#   BASELINE (a second binary, e.g. a build before a change: then every other start uses it,
#   so that both see the same load; counted apart).
# Prints one line per start and a summary line per binary; keeps every start's logs under OUT.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
N="${1:-100}"
LOAD="${LOAD:-4}"
LATE_S="${LATE_S:-10}"
SIM="${SIM:-0}"
BAGGER="${BAGGER:-$ROOT/target/release/bagger}"
OUT="${OUT:-$ROOT/runs/startup-$(date +%Y%m%d-%H%M%S)}"
PY="$ROOT/.venv/bin/python"
# This worktree's sim_bridge, whether or not the venv has it installed.
export PYTHONPATH="$ROOT/sim_bridge${PYTHONPATH:+:$PYTHONPATH}"
PARAMS="$ROOT/config/reacher.yaml"
mkdir -p "$OUT"

if [[ "${1:-}" == "--_one" ]]; then
    # One start, inside a fresh namespace: $2 = its directory.
    D="$2"; BAGGER="$3"; mkdir -p "$D"
    ROS=(--ros-args --params-file "$PARAMS" -p mode:=lockstep -p obs_dim:=10 -p act_dim:=2)
    export ROS_LOG_DIR="$D/ros-log" PYTHONUNBUFFERED=1 RUST_LOG="${RUST_LOG:-info}"
    PIDS=()
    "$BAGGER" arbiter "${ROS[@]}" >"$D/arbiter.log" 2>&1 & PIDS+=($!)
    "$BAGGER" novice --ros-args --params-file "$PARAMS" >"$D/novice.log" 2>&1 & PIDS+=($!)
    "$PY" -m sim_bridge expert --task reacher >"$D/expert.log" 2>&1 & PIDS+=($!)
    t0=$SECONDS
    while ! grep -q " up: " "$D/arbiter.log" 2>/dev/null && ((SECONDS - t0 < 60)); do sleep 0.1; done
    if grep -q "announcing anyway" "$D/arbiter.log"; then
        t1=$SECONDS
        while ! grep -q "matched late" "$D/arbiter.log" && ((SECONDS - t1 < LATE_S)); do sleep 0.2; done
    fi
    if [[ "$SIM" == 1 ]] && grep -q " up: " "$D/arbiter.log"; then
        timeout 120 "$PY" -m sim_bridge sim --task reacher --episodes 1 --seed 0 --csv "$D/metrics.csv" \
            >"$D/sim.log" 2>&1 || true
    fi
    for p in "${PIDS[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
    for p in "${PIDS[@]}"; do wait "$p" 2>/dev/null || true; done
    exit 0
fi
[[ -x "$BAGGER" ]] || { echo "run.sh: $BAGGER missing (cargo build --release)" >&2; exit 1; }

BUSY=()
stop_load() { for p in "${BUSY[@]}"; do kill "$p" 2>/dev/null || true; done; }
trap stop_load EXIT
for _ in $(seq "$LOAD"); do
    # Bounded: each busy loop ends on its own after 2 hours at most.
    timeout 7200 bash -c 'while :; do :; done' & BUSY+=($!)
done

declare -A C
for k in matched rebuilt anyway late never fallbacks undiscovered unmatched; do C[fix_$k]=0; C[base_$k]=0; done
for i in $(seq "$N"); do
    D="$OUT/$i"
    who=fix bin="$BAGGER"
    if [[ -n "${BASELINE:-}" ]] && ((i % 2 == 0)); then who=base bin="$BASELINE"; fi
    "$ROOT/launch_scripts/isolated.sh" "$ROOT/benches/startup/run.sh" --_one "$D" "$bin"
    L="$D/arbiter.log"
    touch "$L"
    how=never
    if grep -q "rebuilding its DDS side" "$L" && grep -q "expert publisher on .* matched after" "$L"; then
        how=rebuilt
    elif grep -q "expert publisher on .* matched after" "$L"; then how=matched
    elif grep -q "announcing anyway" "$L"; then
        C[${who}_anyway]=$((C[${who}_anyway] + 1))
        if grep -q "matched late" "$L"; then how=late; fi
    fi
    C[${who}_$how]=$((C[${who}_$how] + 1))
    u=$(grep -c "(not discovered); rebuilding" "$L" || true)
    m=$(grep -c "(discovered but not matched); rebuilding" "$L" || true)
    C[${who}_undiscovered]=$((C[${who}_undiscovered] + u))
    C[${who}_unmatched]=$((C[${who}_unmatched] + m))
    fb=""
    if [[ -f "$D/metrics.csv" ]]; then
        f=$("$PY" -c "import csv,sys; print(sum(int(r['fallbacks']) for r in csv.DictReader(open(sys.argv[1]))))" "$D/metrics.csv")
        C[${who}_fallbacks]=$((C[${who}_fallbacks] + f)); fb=" fallbacks $f"
    elif [[ "$SIM" == 1 ]]; then fb=" no episode"
    fi
    echo "start $i ($who): $how$fb ($(grep -o 'matched after [0-9.]* s\|matched late, [0-9.]* s' "$L" | head -1); rebuilds: $u not discovered, $m discovered but not matched) load $(cut -d' ' -f1 /proc/loadavg)"
done
for who in fix base; do
    n=$((C[${who}_matched] + C[${who}_rebuilt] + C[${who}_late] + C[${who}_never]))
    ((n > 0)) || continue
    b="$BAGGER"; [[ $who == base ]] && b="$BASELINE"
    echo "summary ($who, $b): $n starts, $LOAD busy loops on $(nproc) cores: matched ${C[${who}_matched]}, rebuilt ${C[${who}_rebuilt]}, anyway ${C[${who}_anyway]} (late ${C[${who}_late]}), never ${C[${who}_never]}; rebuilds: ${C[${who}_undiscovered]} expert not discovered, ${C[${who}_unmatched]} discovered but not matched; fallbacks ${C[${who}_fallbacks]}"
done
echo "logs: $OUT"
