#!/usr/bin/env bash
# Bring your own novice, end to end (README, "Bring your own novice"):
#  1. launch_scripts/demo.sh records TEACH Reacher episodes (bagger novice, the arbiter's D);
#  2. `bagger export` writes D as D.npz, `bagger train` the arbiter's model (its psi) from it;
#  3. the loop again for RUN episodes with sim_bridge/examples/numpy_novice.py (trained from
#     D.npz) in place of `bagger novice`, gated by the arbiter started from that model.
# Prints the run's per-episode lines and who acted. Runs in a fresh network namespace.
# Usage: sim_bridge/examples/numpy_novice_demo.sh [OUT_DIR [TEACH [RUN]]]
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
OUT="${1:-$ROOT/runs/$(date +%Y%m%d-%H%M%S)-numpy-novice}"
TEACH="${2:-5}"
RUN="${3:-5}"
PY="$ROOT/.venv/bin/python"
BAGGER="$ROOT/target/release/bagger"
mkdir -p "$OUT"
OUT="$(cd "$OUT" && pwd)"

if [[ "${_NUMPY_NOVICE_INSIDE:-}" != 1 ]]; then
    "$ROOT/launch_scripts/demo.sh" --no-setup --episodes "$TEACH" --out "$OUT/teacher" >"$OUT/teacher.log" 2>&1 \
        || { tail -20 "$OUT/teacher.log"; exit 1; }
    grep "summary\|queries" "$OUT/teacher.log" | sed 's/^/[teacher] /'
    "$BAGGER" export "$OUT/teacher/record" --out "$OUT/D.npz"
    "$BAGGER" train "$OUT/teacher/record" --out "$OUT/model.safetensors" | head -1
    _NUMPY_NOVICE_INSIDE=1 exec "$ROOT/launch_scripts/isolated.sh" "${BASH_SOURCE[0]}" "$OUT" "$TEACH" "$RUN"
fi

export ROS_LOG_DIR="$OUT/ros-log" PYTHONUNBUFFERED=1
PARAMS="$ROOT/config/reacher.yaml"
PIDS=()
cleanup() { for p in "${PIDS[@]}"; do kill -TERM "$p" 2>/dev/null || true; done; wait 2>/dev/null || true; }
trap cleanup EXIT
mkdir -p "$OUT/run"
"$BAGGER" arbiter --model "$OUT/model.safetensors" --record-dir "$OUT/run/record" \
    --ros-args --params-file "$PARAMS" >"$OUT/run/arbiter.log" 2>&1 & PIDS+=("$!")
"$PY" "$ROOT/sim_bridge/examples/numpy_novice.py" --data "$OUT/D.npz" >"$OUT/run/novice.log" 2>&1 & PIDS+=("$!")
"$PY" -m sim_bridge expert --task reacher >"$OUT/run/expert.log" 2>&1 & PIDS+=("$!")
# The first episode after the teacher's, so that the seeds differ from those D came from.
"$PY" -m sim_bridge sim --task reacher --episodes "$RUN" --seed 0 --first-episode "$TEACH" \
    --csv "$OUT/run/metrics.csv" >"$OUT/run/sim.log" 2>&1 || { tail -20 "$OUT/run/sim.log"; exit 1; }
cleanup
trap - EXIT
head -1 "$OUT/run/novice.log"
"$PY" - "$OUT/run/metrics.csv" <<'EOF'
import csv, sys
rows = list(csv.DictReader(open(sys.argv[1])))
for r in rows:
    print(f"[run] episode {r['episode']}: return {float(r['episode_return']):.3f}, novice {r['novice_steps']}, "
          f"expert {r['expert_steps']}, fallbacks {r['fallbacks']}, queries {r['queries']}, "
          f"model v{r['model_version']}")
steps = sum(int(r["length"]) for r in rows)
nov = sum(int(r["novice_steps"]) for r in rows)
print(f"[run] {len(rows)} episodes, {steps} steps: the numpy novice acted on {nov} ({nov / steps:.0%}), "
      f"mean return {sum(float(r['episode_return']) for r in rows) / len(rows):.3f}")
EOF
grep "answered" "$OUT/run/novice.log" || true
