#!/usr/bin/env bash
# Bytes per robot per second of the fleet topics in a Reacher run (docs/BENCHMARKS.md, "Fleet
# learner"): ROBOTS robots (MuJoCo Reacher sim + streamed expert + `bagger arbiter`
# learner:=fleet, novice in process), one `bagger learner`, EPISODES lockstep episodes, all in
# one isolated network namespace (launch_scripts/isolated.sh). /fleet/queries is counted from
# the learner's bag (every durable FleetQuery's CDR bytes, per robot, over the episodes' time
# span in the bag: first query to last round); /fleet/model from the learner's log (each model's bytes reach every robot once).
# Usage: benches/fleet_traffic.sh [ROBOTS] [EPISODES]   (default 2 robots, 3 episodes)
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
if [[ "${FLEET_TRAFFIC_INSIDE:-}" != 1 ]]; then
    export FLEET_TRAFFIC_INSIDE=1
    exec "$ROOT/launch_scripts/isolated.sh" "$0" "$@"
fi
ROBOTS="${1:-2}"
EPISODES="${2:-3}"
PY="$ROOT/.venv/bin/python"
BAGGER="${BAGGER:-$ROOT/target/release/bagger}"
PARAMS="$ROOT/config/reacher.yaml"
export PYTHONPATH="$ROOT/sim_bridge${PYTHONPATH:+:$PYTHONPATH}"
export RUST_LOG="${RUST_LOG:-info}" ROS_LOG_DIR="${ROS_LOG_DIR:-/tmp/bagger-ros-log}"
OUT="$(mktemp -d /tmp/fleet-traffic.XXXXXX)"
PIDS=()
cleanup() { for p in "${PIDS[@]}"; do kill -INT "$p" 2>/dev/null || true; done; wait 2>/dev/null || true; }
trap cleanup EXIT
echo "# $(date -u '+%F %H:%M UTC'); $(nproc) cores; load $(cut -d' ' -f1-3 /proc/loadavg); $ROBOTS robots, $EPISODES episodes; run directory $OUT"
"$BAGGER" learner --ros-args --params-file "$PARAMS" -r __ns:=/fleet -p "robots:=$ROBOTS" \
    -p "record_dir:=$OUT/fleet_bag" >"$OUT/learner.log" 2>&1 &
PIDS+=("$!")
for i in $(seq 0 $((ROBOTS - 1))); do
    ns="/robot_$i"
    "$BAGGER" arbiter --ros-args --params-file "$PARAMS" -r "__ns:=$ns" -p novice:=in_process \
        -p learner:=fleet -p "record_dir:=$OUT/robot_${i}_bag" >"$OUT/arbiter_$i.log" 2>&1 &
    PIDS+=("$!")
    "$PY" -m sim_bridge expert --task reacher --ros-args -r "__ns:=$ns" >"$OUT/expert_$i.log" 2>&1 &
    PIDS+=("$!")
done
SIMS=()
for i in $(seq 0 $((ROBOTS - 1))); do
    "$PY" -m sim_bridge sim --task reacher --episodes "$EPISODES" --mode lockstep --seed $((100 + i)) \
        --subscribers 2 --wait-topics expert/command --ros-args -r "__ns:=/robot_$i" \
        >"$OUT/sim_$i.log" 2>&1 &
    SIMS+=("$!")
done
T0=$(date +%s.%N)
for p in "${SIMS[@]}"; do wait "$p" || echo "a sim exited with $?" >&2; done
T1=$(date +%s.%N)
cleanup
PIDS=()
"$PY" - "$OUT" "$ROBOTS" "$T0" "$T1" "$EPISODES" <<'PYEOF'
import pathlib, re, sys
from collections import defaultdict
from mcap.reader import make_reader
out, robots, t0, t1 = pathlib.Path(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
episodes = int(sys.argv[5])
sizes, counts = defaultdict(int), defaultdict(int)
stamps = []
for f in sorted((out / "fleet_bag").glob("*.mcap")):
    with open(f, "rb") as fh:
        for _schema, channel, message in make_reader(fh).iter_messages():
            stamps.append(message.log_time / 1e9)
            if channel.topic != "/fleet/queries":
                continue
            # The robot's name is the CDR string after the header: find it by its prefix.
            m = re.search(rb"robot_\d+", message.data)
            r = m.group(0).decode() if m else "?"
            sizes[r] += len(message.data)
            counts[r] += 1
log = (out / "learner.log").read_text()
models = [int(b) for b in re.findall(r"\((\d+) bytes\)", log)]
# The episodes' time: the learner's first to last recorded message (first query to last
# round), not the start-up before it.
wall = max(stamps) - min(stamps)
print(f"run: {t1 - t0:.1f} s wall for the sims, {wall:.1f} s of episodes (the learner's bag, first "
      f"query to last round); {len(models)} models, {sum(models)} bytes in all")
# Lockstep runs as fast as the CPUs allow; at the Reacher's real rate (50 steps at 50 Hz: 1 s
# an episode) a robot sends an episode's bytes each second.
print("| robot | queries | /fleet/queries B/episode | /fleet/model B/episode | B/s in this run | B/s at 50 Hz (1 s episodes) |")
print("|---|---|---|---|---|---|")
for r in sorted(sizes):
    qe, me = sizes[r] / episodes, sum(models) / episodes
    print(f"| {r} | {counts[r]} | {qe:.0f} | {me:.0f} | {(sizes[r] + sum(models)) / wall:.0f} | {qe + me:.0f} |")
PYEOF
tail -n 3 "$OUT"/sim_0.log | sed 's/^/# sim_0: /'
