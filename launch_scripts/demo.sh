#!/usr/bin/env bash
# The whole loop on one machine: MuJoCo sim + expert + novice + arbiter, in an isolated network
# namespace, with per-episode progress, a summary, and a run directory with the MCAP and the CSV.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
SELF="$ROOT/launch_scripts/demo.sh"

usage() {
    cat <<'EOF'
Usage: launch_scripts/demo.sh [options]

Runs the BAgger loop: the MuJoCo task (sim_bridge sim), its expert (sim_bridge expert), the novice
(bagger novice) and the arbiter (bagger arbiter), all ROS 2 nodes on DDS, inside a fresh network
namespace that has only loopback. Sets everything up first (launch_scripts/setup.sh: fast when
nothing changed). Prints one line per episode and a summary; leaves runs/<timestamp>/ with
metrics.csv (per episode), record/ (the arbiter's MCAP: queries), and every node's log.

Options:
  --task reacher|hopper|pusher   the task (default reacher)
  --episodes N            episodes to run (default 20)
  --realtime              real-time mode (fixed control rate) instead of lockstep
  --expert stream|on-demand  stream: the expert answers every observation (default);
                          on-demand: the arbiter asks it (expert/request) only where the gate
                          needs it (expert_mode:=on_demand)
  --expert-cost-ms MS     make each expert action cost MS of CPU time (a stand-in planner)
  --io bagger|standard    standard: the robot side as ros2_control speaks (/joint_states,
                          Float64MultiArray efforts, episodes by the arbiter's Trigger services;
                          params config/ros2_control_example.yaml, Reacher only)
  --seed S                episode e is reset with seed S + e (default 0)
  --params FILE           arbiter params file (default config/<task>.yaml)
  --out DIR               run directory (default runs/<timestamp>)
  --video EPISODES        render these episodes (comma-separated, e.g. 0,19) to DIR/video/
  --secure                every protection that works with the Python peers (README "Security"): a
                          keystore made under the run directory, publisher pinning of the
                          arbiter's inputs, tagged commands checked by the sim, no run-time
                          parameter changes (DDS Security for the bagger nodes: BAGGER_SECURE_DDS=1)
  --sim-subscribers N     observation subscribers the sim waits for before its first step
                          (default: the nodes; more when another listener must see every step)
  --no-isolate            run in the current network namespace (DDS then uses every interface)
  --no-setup              skip launch_scripts/setup.sh
  -h, --help              show this help

Any arguments after `--` are added to the arbiter's --ros-args (e.g. -- -p tau:=0.1).
EOF
}

TASK=reacher
EPISODES=20
MODE=lockstep
EXPERT=stream
EXPERT_COST=0
SEED=0
PARAMS=""
OUT=""
VIDEO=""
ISOLATE=1
SETUP=1
SECURE=0
SIM_SUBSCRIBERS=""
EXTRA=()
IO=bagger
ORIG_ARGS=("$@")
while [[ $# -gt 0 ]]; do
    case "$1" in
        --task) TASK="${2:?--task needs a value}"; shift ;;
        --episodes) EPISODES="${2:?--episodes needs a value}"; shift ;;
        --realtime) MODE=realtime ;;
        --expert) EXPERT="${2:?--expert needs stream or on-demand}"; shift ;;
        --expert-cost-ms) EXPERT_COST="${2:?--expert-cost-ms needs a value}"; shift ;;
        --io) IO="${2:?--io needs bagger or standard}"; shift ;;
        --seed) SEED="${2:?--seed needs a value}"; shift ;;
        --params) PARAMS="${2:?--params needs a file}"; shift ;;
        --out) OUT="${2:?--out needs a directory}"; shift ;;
        --video) VIDEO="${2:?--video needs episode numbers}"; shift ;;
        --no-isolate) ISOLATE=0 ;;
        --secure) SECURE=1 ;;
        --sim-subscribers) SIM_SUBSCRIBERS="${2:?--sim-subscribers needs a number}"; shift ;;
        --no-setup) SETUP=0 ;;
        --_inside) ISOLATE=0; SETUP=0 ;;  # internal: re-executed inside isolated.sh
        -h|--help) usage; exit 0 ;;
        --) shift; EXTRA=("$@"); break ;;
        *) echo "demo.sh: unknown option '$1' (see --help)" >&2; exit 2 ;;
    esac
    shift
done
case "$TASK" in reacher|hopper|pusher) ;; *) echo "demo.sh: --task must be reacher, hopper or pusher" >&2; exit 2 ;; esac
case "$EXPERT" in stream|on-demand) ;; *) echo "demo.sh: --expert must be stream or on-demand" >&2; exit 2 ;; esac
case "$IO" in bagger|standard) ;; *) echo "demo.sh: --io must be bagger or standard" >&2; exit 2 ;; esac
if [[ "$IO" == standard && "$EXPERT" != stream ]]; then
    echo "demo.sh: --io standard streams the expert (--expert on-demand is for --io bagger)" >&2; exit 2
fi
if [[ "$IO" == standard && "$TASK" != reacher && -z "$PARAMS" ]]; then
    echo "demo.sh: --io standard ships a params file for reacher only; give --params FILE" >&2; exit 2
fi
[[ "$EPISODES" =~ ^[0-9]+$ && "$EPISODES" -gt 0 ]] || { echo "demo.sh: --episodes must be a positive integer" >&2; exit 2; }

# Set-up needs the package registries, so it runs before entering the namespace.
if [[ $SETUP -eq 1 ]]; then
    "$ROOT/launch_scripts/setup.sh" -q
fi
if [[ $ISOLATE -eq 1 ]]; then
    exec "$ROOT/launch_scripts/isolated.sh" "$SELF" --_inside "${ORIG_ARGS[@]}"
fi

PY="$ROOT/.venv/bin/python"
BAGGER="$ROOT/target/release/bagger"
[[ -x "$PY" ]] || { echo "demo.sh: $PY missing: run launch_scripts/setup.sh" >&2; exit 1; }
[[ -x "$BAGGER" ]] || { echo "demo.sh: $BAGGER missing: run launch_scripts/setup.sh" >&2; exit 1; }
"$PY" -c 'import bagger_msgs.msg, sim_bridge' 2>/dev/null \
    || { echo "demo.sh: bagger_msgs / sim_bridge not importable: run launch_scripts/setup.sh" >&2; exit 1; }
if [[ "$IO" == standard ]]; then
    [[ -n "$PARAMS" ]] || PARAMS="$ROOT/config/ros2_control_example.yaml"
fi
[[ -n "$PARAMS" ]] || PARAMS="$ROOT/config/$TASK.yaml"
[[ -f "$PARAMS" ]] || { echo "demo.sh: params file $PARAMS not found" >&2; exit 1; }

[[ -n "$OUT" ]] || OUT="$ROOT/runs/$(date +%Y%m%d-%H%M%S)-$TASK"
mkdir -p "$OUT/record"
OUT="$(cd "$OUT" && pwd)"
export ROS_LOG_DIR="$OUT/ros-log"
export HOME="${HOME:-$OUT}"
export PYTHONUNBUFFERED=1
# This checkout's sim_bridge, also where the venv has another one installed (editable).
export PYTHONPATH="$ROOT/sim_bridge${PYTHONPATH:+:$PYTHONPATH}"

read -r OBS_DIM ACT_DIM < <("$PY" -c "
from sim_bridge.tasks import make_task
t = make_task('$TASK'); print(t.obs_dim, t.act_dim)")

# --secure (issue 11): the keystore of this run, and the settings every node gets from it.
ARB_SEC=()
NOV_SEC=()
SEC_ENV=()
if [[ $SECURE -eq 1 ]]; then
    KS="$OUT/keystore"
    POLICY="$ROOT/config/security_policy_mixed.yaml"
    "$BAGGER" security create-keystore "$KS" --policy "$POLICY" >/dev/null
    for enclave in /bagger_arbiter /bagger_novice; do
        "$BAGGER" security create-enclave "$KS" "$enclave" --policy "$POLICY" >/dev/null
    done
    # DDS Security stays off here: the Python peers cannot do it, and rustdds 0.15 delivers no
    # data from an unauthenticated participant even on a topic the governance leaves open
    # (tests/security_dds.rs, mixed_graph), so a secure arbiter could not hear the sim. The
    # enclaves are made all the same; BAGGER_SECURE_DDS=1 turns it on for the bagger nodes
    # (for a graph whose every peer can join).
    export BAGGER_COMMAND_KEY="$KS/private/command_mac.key"
    if [[ "${BAGGER_SECURE_DDS:-0}" == 1 ]]; then
        export ROS_SECURITY_KEYSTORE="$KS" ROS_SECURITY_STRATEGY=Enforce
        SEC_ENV=(env ROS_SECURITY_ENABLE=true)
    fi
    ARB_SEC=(--enclave /bagger_arbiter -p allow_runtime_params:=false
             -p "pinned_publishers:=observation=/sim_bridge,episode=/sim_bridge,expert/command=/expert,novice/command=/bagger_novice")
    NOV_SEC=(--enclave /bagger_novice)
    echo "[demo] secure: keystore $KS (publisher pinning, tagged commands, no run-time parameters; DDS Security $([[ ${#SEC_ENV[@]} -gt 0 ]] && echo on || echo 'off: see README Security'))"
fi

PIDS=()
NAMES=()
cleanup() {
    local i pid
    trap - EXIT INT TERM
    for i in "${!PIDS[@]}"; do
        pid="${PIDS[$i]}"
        kill -TERM "$pid" 2>/dev/null || true
    done
    for i in "${!PIDS[@]}"; do
        pid="${PIDS[$i]}"
        for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
        if kill -0 "$pid" 2>/dev/null; then
            echo "[demo] ${NAMES[$i]} (pid $pid) did not stop on TERM: killing" >&2
            kill -KILL "$pid" 2>/dev/null || true
        fi
        wait "$pid" 2>/dev/null || true
    done
}
trap cleanup EXIT
trap 'echo "[demo] interrupted" >&2; exit 130' INT TERM  # until the sim runs (see below)

spawn() { # NAME CMD... : start CMD in the background, its output in $OUT/NAME.log
    local name="$1"; shift
    "$@" >"$OUT/$name.log" 2>&1 &
    PIDS+=("$!")
    NAMES+=("$name")
}

ROS=(--ros-args --params-file "$PARAMS" -p "mode:=$MODE" -p "seed:=$SEED"
     -p "obs_dim:=$OBS_DIM" -p "act_dim:=$ACT_DIM" -p "expert_mode:=${EXPERT//-/_}")
# io standard: the state is the joint state (obs_dim from the params file), not the task's observation.
[[ "$IO" == standard ]] && ROS=(--ros-args --params-file "$PARAMS" -p "mode:=$MODE" -p "seed:=$SEED"
     -p "act_dim:=$ACT_DIM" -p "expert_mode:=${EXPERT//-/_}")
echo "[demo] $TASK, $EPISODES episodes, $MODE, io $IO, expert $EXPERT; run directory $OUT"

start_nodes() {
    spawn arbiter "${SEC_ENV[@]}" "$BAGGER" arbiter --record-dir "$OUT/record" "${ROS[@]}" "${ARB_SEC[@]}" "${EXTRA[@]}"
    spawn novice "${SEC_ENV[@]}" "$BAGGER" novice --ros-args --params-file "$PARAMS" "${NOV_SEC[@]}"
    if [[ "$IO" == standard ]]; then
        spawn expert "$PY" -m sim_bridge expert --task "$TASK" --io standard
    else
        spawn expert "$PY" -m sim_bridge expert --task "$TASK" --mode "$EXPERT" --cost-ms "$EXPERT_COST"
    fi
}

# Waits until the arbiter is up (or has died: reported at the end); prints how its start went.
# No restarts: when the expert's publisher does not match within startup_wait_ms the arbiter
# rebuilds its own DDS side (a new participant) and waits again, at most twice
# (docs/BENCHMARKS.md, Startup). STARTUP_NOTE goes into the summary.
STARTUP_NOTE=""
wait_for_arbiter() {
    local log="$OUT/arbiter.log" rebuilds
    for _ in $(seq 1200); do
        grep -q " up: " "$log" 2>/dev/null && break
        kill -0 "${PIDS[0]}" 2>/dev/null || return 0
        sleep 0.05
    done
    rebuilds=$(grep -c "rebuilding its DDS side" "$log" 2>/dev/null || true)
    if grep -q "announcing anyway" "$log" 2>/dev/null; then
        STARTUP_NOTE="the arbiter announced without matching the expert's publisher (after $rebuilds DDS rebuilds)"
        echo "[demo] start: $STARTUP_NOTE" >&2
    elif [[ "${rebuilds:-0}" -gt 0 ]]; then
        STARTUP_NOTE="the arbiter rebuilt its DDS side $rebuilds time(s) before the expert matched"
        echo "[demo] start: $STARTUP_NOTE"
    fi
}

start_nodes
wait_for_arbiter
export STARTUP_NOTE

SIM=("$PY" -m sim_bridge sim --task "$TASK" --episodes "$EPISODES" --mode "$MODE" --seed "$SEED"
     --csv "$OUT/metrics.csv" --io "$IO")
# On demand the expert does not subscribe to observations (arbiter and novice do), and the
# arbiter -> expert request link must be up.
[[ "$EXPERT" == on-demand ]] && SIM+=(--subscribers 2
    --wait-topics expert/command,novice/command,expert/request)
[[ -n "$SIM_SUBSCRIBERS" ]] && SIM+=(--subscribers "$SIM_SUBSCRIBERS")
[[ -n "$VIDEO" ]] && SIM+=(--video-dir "$OUT/video" --video-episodes "$VIDEO")
# The sim runs in the background so that a Ctrl-C / TERM reaches this script at once: the trap
# stops the sim (which writes its last CSV row and summary), then the summary below still runs.
INTERRUPTED=0
"${SIM[@]}" > >(trap '' INT; tee "$OUT/sim.log" | grep --line-buffered -E 'episode [0-9]+:|ERROR|summary|rendered|stopped' \
    | sed -u -E 's/^[0-9:]+ sim_bridge INFO //') 2>&1 &
SIM_PID=$!
trap 'INTERRUPTED=1; kill -TERM "$SIM_PID" 2>/dev/null || true' INT TERM
SIM_RC=0
while true; do
    wait "$SIM_PID" && SIM_RC=0 || SIM_RC=$?
    kill -0 "$SIM_PID" 2>/dev/null || break
done
sleep 0.2  # let the progress filter print its last lines
if [[ $INTERRUPTED -eq 1 ]]; then
    echo "[demo] interrupted: stopping the nodes" >&2
    SIM_RC=130
fi

for i in "${!PIDS[@]}"; do
    # (A Ctrl-C in a terminal reaches every node at once: then they did not exit early.)
    if [[ $INTERRUPTED -eq 0 ]] && ! kill -0 "${PIDS[$i]}" 2>/dev/null; then
        echo "[demo] ${NAMES[$i]} exited early; the end of $OUT/${NAMES[$i]}.log:" >&2
        tail -n 15 "$OUT/${NAMES[$i]}.log" >&2
    fi
done

if [[ -f "$OUT/metrics.csv" ]]; then
    "$PY" - "$OUT" <<'EOF' | tee "$OUT/summary.txt"
import csv, os, pathlib, sys
out = pathlib.Path(sys.argv[1])
rows = list(csv.DictReader((out / "metrics.csv").open()))
if not rows:
    print("[demo] no episode finished"); sys.exit(0)
steps = sum(int(r["length"]) for r in rows)
queries = sum(int(r["queries"]) for r in rows)
expert = sum(int(r["expert_steps"]) for r in rows)
fallbacks = sum(int(r["fallbacks"]) for r in rows)
expert_calls = sum(int(r.get("expert_calls") or 0) for r in rows)
late = sum(int(r["late_commands"]) for r in rows)
rets = [float(r["episode_return"]) for r in rows]
mean = sum(rets) / len(rets)
half = rets[len(rets) // 2:]
bags = sorted(out.joinpath("record").rglob("*.mcap"))
print(f"[demo] summary: {len(rows)} episodes, {steps} steps")
print(f"[demo]   queries {queries}, expert share {expert / steps:.1%}, fallbacks {fallbacks}, late commands {late}")
print(f"[demo]   expert calls {expert_calls} ({expert_calls / steps:.1%} of the steps)")
print(f"[demo]   mean return {mean:.3f} (last half {sum(half) / len(half):.3f}), cumulative {sum(rets):.2f}")
print(f"[demo]   model version {rows[-1]['model_version_after']} after the last episode")
if os.environ.get("STARTUP_NOTE"):
    print(f"[demo]   startup: {os.environ['STARTUP_NOTE']}")
print(f"[demo]   metrics: {out / 'metrics.csv'}")
for b in bags:
    print(f"[demo]   recording: {b} ({b.stat().st_size} bytes)")
EOF
fi
exit "$SIM_RC"
