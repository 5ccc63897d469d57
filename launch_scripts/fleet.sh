#!/usr/bin/env bash
# A fleet on one machine, as if across hosts: N robots (sim + arbiter each) in their own network
# namespaces, one "learner host" namespace (K experts, the allocator, the learner), all joined by
# veth links to a Linux bridge, inside a fresh network namespace that nothing leaves.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
SELF="$ROOT/launch_scripts/fleet.sh"

usage() {
    cat <<'EOF'
Usage: launch_scripts/fleet.sh --robots N --experts K --episodes E [options]

Runs a BAgger fleet: robot i (namespace /robot_<i>) is a MuJoCo sim and an arbiter (novice in
process, expert on demand) in network namespace robot_<i>; the learner host (namespace host)
runs the K experts (/fleet/expert_<j>), the allocator and the learner. Every namespace has one
veth link to a bridge (addresses 10.77.0.0/24, multicast on), so DDS discovery and traffic
between hosts cross a real interface. All of it lives inside a fresh network namespace and is
torn down on exit (also on Ctrl-C). Prints each robot's episodes ([robot_<i>] lines), one line
per robot and a final `fleet:` line; leaves DIR/fleet.csv, DIR/summary.txt and every log.

Options:
  --robots N              robots (default 4)
  --experts K             experts shared by the robots (default 1)
  --episodes E            episodes per robot (default 3)
  --engine dds|zenoh      middleware (default dds; zenoh is not built yet: exit 2)
  --priority ucb|cur|random  the allocator's priority (default ucb)
  --min-int-steps M       an expert stays with a robot at least M steps (default 10)
  --seed S                robot i's episode e is reset with seed S + 1000 i + e (default 0)
  --independent           the baseline: N single-robot BAgger runs (each arbiter trains locally,
                          one expert per robot on the learner host, no allocator, no learner)
  --task reacher          the task (default reacher)
  --out DIR               run directory (default runs/<timestamp>-fleet)
  --timeout S             stop everything after S seconds (default 0: none)
  --no-setup              skip launch_scripts/setup.sh
  -h, --help              show this help

Arguments after `--` are added to every arbiter's --ros-args (e.g. -- -p tau:=0.1).

Exit status: 0 every robot finished its episodes; 1 a robot did not finish (a node failed,
or --timeout stopped the run) or set-up is missing; 2 a bad option (or --engine zenoh);
130 interrupted (Ctrl-C or SIGTERM; the summary of the finished episodes is still printed).
EOF
}

ROBOTS=4
EXPERTS=1
EPISODES=3
ENGINE=dds
PRIORITY=ucb
MIN_INT=10
SEED=0
INDEPENDENT=0
TASK=reacher
OUT=""
TIMEOUT=0
SETUP=1
INSIDE=0
EXTRA=()
ORIG_ARGS=("$@")
while [[ $# -gt 0 ]]; do
    case "$1" in
        --robots) ROBOTS="${2:?--robots needs a value}"; shift ;;
        --experts) EXPERTS="${2:?--experts needs a value}"; shift ;;
        --episodes) EPISODES="${2:?--episodes needs a value}"; shift ;;
        --engine) ENGINE="${2:?--engine needs dds or zenoh}"; shift ;;
        --priority) PRIORITY="${2:?--priority needs ucb, cur or random}"; shift ;;
        --min-int-steps) MIN_INT="${2:?--min-int-steps needs a value}"; shift ;;
        --seed) SEED="${2:?--seed needs a value}"; shift ;;
        --independent) INDEPENDENT=1 ;;
        --task) TASK="${2:?--task needs a value}"; shift ;;
        --out) OUT="${2:?--out needs a directory}"; shift ;;
        --timeout) TIMEOUT="${2:?--timeout needs seconds}"; shift ;;
        --no-setup) SETUP=0 ;;
        --_inside) INSIDE=1; SETUP=0 ;;  # internal: re-executed inside the fresh namespace
        -h|--help) usage; exit 0 ;;
        --) shift; EXTRA=("$@"); break ;;
        *) echo "fleet.sh: unknown option '$1' (see --help)" >&2; exit 2 ;;
    esac
    shift
done
posint() { [[ "$2" =~ ^[0-9]+$ && "$2" -gt 0 ]] || { echo "fleet.sh: $1 must be a positive integer" >&2; exit 2; }; }
posint --robots "$ROBOTS"; posint --experts "$EXPERTS"; posint --episodes "$EPISODES"
[[ "$MIN_INT" =~ ^[0-9]+$ ]] || { echo "fleet.sh: --min-int-steps must be an integer >= 0" >&2; exit 2; }
[[ "$SEED" =~ ^[0-9]+$ ]] || { echo "fleet.sh: --seed must be an integer >= 0" >&2; exit 2; }
[[ "$TIMEOUT" =~ ^[0-9]+$ ]] || { echo "fleet.sh: --timeout must be seconds" >&2; exit 2; }
[[ "$ROBOTS" -le 200 ]] || { echo "fleet.sh: at most 200 robots (one /24)" >&2; exit 2; }
case "$PRIORITY" in ucb|cur|random) ;; *) echo "fleet.sh: --priority must be ucb, cur or random" >&2; exit 2 ;; esac
case "$TASK" in reacher) ;; *) echo "fleet.sh: --task: only reacher is wired for the fleet" >&2; exit 2 ;; esac
case "$ENGINE" in
    dds) ;;
    zenoh) echo "fleet.sh: zenoh: not built yet" >&2; exit 2 ;;
    *) echo "fleet.sh: --engine must be dds or zenoh" >&2; exit 2 ;;
esac

# Set-up needs the package registries, so it runs before entering the namespace.
if [[ $SETUP -eq 1 ]]; then
    "$ROOT/launch_scripts/setup.sh" -q
fi

if [[ $INSIDE -eq 0 ]]; then
    command -v ip >/dev/null 2>&1 || { echo "fleet.sh: 'ip' not found (apt-get install iproute2)" >&2; exit 1; }
    command -v unshare >/dev/null 2>&1 || { echo "fleet.sh: 'unshare' not found (apt-get install util-linux)" >&2; exit 1; }
    # A fresh network namespace (the "switch") and a private mount namespace, so that the
    # namespaces below (ip netns: bind mounts under /run/netns) are seen by nobody else.
    UNSHARE=(unshare -n -m --propagation private)
    [[ $(id -u) -eq 0 ]] || UNSHARE=(unshare -r -n -m --propagation private)
    exec "${UNSHARE[@]}" "$SELF" --_inside "${ORIG_ARGS[@]}"
fi

PY="$ROOT/.venv/bin/python"
BAGGER="$ROOT/target/release/bagger"
[[ -x "$PY" ]] || { echo "fleet.sh: $PY missing: run launch_scripts/setup.sh" >&2; exit 1; }
[[ -x "$BAGGER" ]] || { echo "fleet.sh: $BAGGER missing: run launch_scripts/setup.sh" >&2; exit 1; }
export PYTHONPATH="$ROOT/sim_bridge${PYTHONPATH:+:$PYTHONPATH}"
"$PY" -c 'import bagger_msgs.msg, sim_bridge' 2>/dev/null \
    || { echo "fleet.sh: bagger_msgs / sim_bridge not importable: run launch_scripts/setup.sh" >&2; exit 1; }
if [[ $INDEPENDENT -eq 0 ]]; then
    for sub in learner allocator; do
        "$BAGGER" "$sub" --help >/dev/null 2>&1 || {
            echo "fleet.sh: this bagger has no '$sub' command (issue 15: fleet-learner / fleet-alloc); --independent runs without it" >&2
            exit 2; }
    done
fi
PARAMS="$ROOT/config/$TASK.yaml"

[[ -n "$OUT" ]] || OUT="$ROOT/runs/$(date +%Y%m%d-%H%M%S)-fleet"
mkdir -p "$OUT"
OUT="$(cd "$OUT" && pwd)"
: >"$OUT/pids"  # PID NAME of every process started here (they are all gone when fleet.sh exits)
export ROS_LOG_DIR="$OUT/ros-log"
export HOME="${HOME:-$OUT}"
export PYTHONUNBUFFERED=1
# Discovery across the bridge: multicast on the subnet, nothing restricted to this host.
unset ROS_LOCALHOST_ONLY ROS_STATIC_PEERS
export ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-0}"
# Fast DDS (rclpy) over UDP only: no shared memory between namespaces, so what goes from one
# host to another goes through its veth.
cat >"$OUT/fastdds_udp.xml" <<'XML'
<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor><transport_id>udp</transport_id><type>UDPv4</type></transport_descriptor>
  </transport_descriptors>
  <participant profile_name="fleet_udp" is_default_profile="true">
    <rtps><userTransports><transport_id>udp</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports></rtps>
  </participant>
</profiles>
XML
export FASTRTPS_DEFAULT_PROFILES_FILE="$OUT/fastdds_udp.xml"
export FASTDDS_DEFAULT_PROFILES_FILE="$OUT/fastdds_udp.xml"

# ---- the topology ------------------------------------------------------------------------------
SUBNET=10.77.0
NETNS_DIR=/run/netns
NSES=()
net_up() {
    mkdir -p "$NETNS_DIR"
    mount -t tmpfs fleet-netns "$NETNS_DIR"  # private to this mount namespace
    ip link set lo up
    ip link add br0 type bridge mcast_snooping 0
    ip link set br0 up
}
# add_host NAME ADDR: a namespace NAME joined to br0 by a veth (eth0 inside), address ADDR/24.
add_host() {
    local name="$1" addr="$2" idx="${#NSES[@]}"
    ip netns add "$name"
    NSES+=("$name")
    ip link add "v$idx" type veth peer name eth0 netns "$name"
    ip link set "v$idx" master br0
    ip link set "v$idx" up
    ip -n "$name" link set lo up
    ip -n "$name" addr add "$addr/24" dev eth0
    ip -n "$name" link set eth0 multicast on
    ip -n "$name" link set eth0 up
    ip -n "$name" route add 224.0.0.0/4 dev eth0
}
net_down() {
    local n pids
    # Anything still running in a namespace made here was started here: TERM, then KILL.
    for sig in TERM KILL; do
        pids=()
        for n in "${NSES[@]}"; do mapfile -t -O "${#pids[@]}" pids < <(ip netns pids "$n" 2>/dev/null); done
        [[ ${#pids[@]} -eq 0 ]] && break
        echo "[fleet] ${#pids[@]} process(es) left in the namespaces: $sig" >&2
        kill "-$sig" "${pids[@]}" 2>/dev/null || true
        sleep 2
    done
    for n in "${NSES[@]}"; do ip netns del "$n" 2>/dev/null || true; done
    ip link del br0 2>/dev/null || true
    umount "$NETNS_DIR" 2>/dev/null || true
}
# net_stats SECONDS: what each namespace sent and received through its veth (the bridge-side
# counters, swapped), as CSV, with the seconds the sims ran.
net_stats() {
    local idx
    echo "namespace,sent_bytes,sent_packets,received_bytes,received_packets,seconds"
    for idx in "${!NSES[@]}"; do
        sed 's/:/ /' /proc/net/dev | awk -v dev="v$idx" -v ns="${NSES[$idx]}" -v s="$1" \
            '$1 == dev { print ns "," $2 "," $3 "," $10 "," $11 "," s }'
    done
}

# ---- processes ---------------------------------------------------------------------------------
PIDS=()
NAMES=()
stop_all() {
    local i pid
    for i in "${!PIDS[@]}"; do kill -TERM "${PIDS[$i]}" 2>/dev/null || true; done
    for i in "${!PIDS[@]}"; do
        pid="${PIDS[$i]}"
        for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
        if kill -0 "$pid" 2>/dev/null; then
            echo "[fleet] ${NAMES[$i]} (pid $pid) did not stop on TERM: killing" >&2
            kill -KILL "$pid" 2>/dev/null || true
        fi
        wait "$pid" 2>/dev/null || true
    done
    PIDS=()
    NAMES=()
}
cleanup() {
    trap - EXIT INT TERM
    stop_all
    net_down
}
trap cleanup EXIT
trap 'echo "[fleet] interrupted" >&2; exit 130' INT TERM

# spawn NS NAME LOG CMD...: CMD in namespace NS, in the background, output to LOG.
spawn() {
    local ns="$1" name="$2" log="$3"; shift 3
    # exec: $! is the node itself (ip netns exec execs it too), so that TERM reaches it.
    ( exec ip netns exec "$ns" "$@" ) >"$log" 2>&1 &
    PIDS+=("$!")
    NAMES+=("$name")
    echo "$! $name" >>"$OUT/pids"
}

net_up
add_host host "$SUBNET.1"
for ((i = 0; i < ROBOTS; i++)); do add_host "robot_$i" "$SUBNET.$((10 + i))"; done

MODE_LINE="fleet: $EXPERTS expert(s), priority $PRIORITY, learner"
[[ $INDEPENDENT -eq 1 ]] && MODE_LINE="independent: one expert per robot, local training"
echo "[fleet] $TASK, $ROBOTS robots x $EPISODES episodes, $MODE_LINE; bridge $SUBNET.0/24; run directory $OUT"

read -r OBS_DIM ACT_DIM < <("$PY" -c "
from sim_bridge.tasks import make_task
t = make_task('$TASK'); print(t.obs_dim, t.act_dim)")

ROBOT_NAMES=()
for ((i = 0; i < ROBOTS; i++)); do ROBOT_NAMES+=("robot_$i"); done
mkdir -p "$OUT/host"

# The learner host: the experts, the allocator and the learner (fleet), or one expert per robot.
EXPERT_LOGS=()
if [[ $INDEPENDENT -eq 1 ]]; then
    for r in "${ROBOT_NAMES[@]}"; do
        EXPERT_LOGS+=("$OUT/host/expert_$r.log")
        spawn host "expert($r)" "$OUT/host/expert_$r.log" \
            "$PY" -m sim_bridge expert --task "$TASK" --mode on-demand --ros-args -r "__ns:=/$r"
    done
else
    for ((j = 0; j < EXPERTS; j++)); do
        EXPERT_LOGS+=("$OUT/host/expert_$j.log")
        spawn host "expert_$j" "$OUT/host/expert_$j.log" \
            "$PY" -m sim_bridge expert --task "$TASK" --mode on-demand --ros-args -r "__ns:=/fleet/expert_$j"
    done
    list="$(printf "'%s'," "${ROBOT_NAMES[@]}")"
    spawn host allocator "$OUT/host/allocator.log" "$BAGGER" allocator --ros-args -r __ns:=/fleet \
        -p "robots:=[${list%,}]" -p "experts:=$EXPERTS" -p "priority:=$PRIORITY" \
        -p "min_int_steps:=$MIN_INT" -p "seed:=$SEED"
    mkdir -p "$OUT/host/learner_record"
    spawn host learner "$OUT/host/learner.log" "$BAGGER" learner --record-dir "$OUT/host/learner_record" \
        --ros-args --params-file "$PARAMS" -r __ns:=/fleet -p "robots:=$ROBOTS" \
        -p mode:=lockstep -p "seed:=$SEED" -p "obs_dim:=$OBS_DIM" -p "act_dim:=$ACT_DIM"
fi

# wait_up LOG PATTERN: until LOG has PATTERN (the node is up), at most 120 s.
wait_up() {
    local _
    for _ in $(seq 2400); do grep -q "$2" "$1" 2>/dev/null && return 0; sleep 0.05; done
    echo "[fleet] no '$2' in $1 after 120 s" >&2
}
# The experts first (a Python start under load takes seconds): an arbiter that does not see its
# expert's publisher within startup_wait_ms rebuilds its DDS side.
for f in "${EXPERT_LOGS[@]}"; do wait_up "$f" "expert .* up"; done
# expert_sees LOG: whether the expert (its LOG) has matched the arbiter both ways: its
# expert/request reader a publisher, its expert/command writer a subscription (before the sim
# starts, the arbiter's are the only ones in the robot's namespace).
last_count() { grep -o "$2: [0-9]* $3(s) matched" "$1" 2>/dev/null | tail -n 1 | grep -o '[0-9]*' | head -n 1; }
expert_sees() {
    [[ "$(last_count "$1" expert/request publisher)" -ge 1 && "$(last_count "$1" expert/command subscription)" -ge 1 ]] 2>/dev/null
}
if [[ $INDEPENDENT -eq 0 ]]; then
    # Each expert's one peer is the allocator (it forwards requests, relays answers).
    for f in "${EXPERT_LOGS[@]}"; do
        for _ in $(seq 600); do expert_sees "$f" && break; sleep 0.05; done
        expert_sees "$f" || echo "[fleet] $(basename "$f" .log) has not matched the allocator both ways within 30 s" >&2
    done
fi

# The robots: an arbiter each (novice in process, expert on demand, through the allocator).
LEARNER=()
[[ $INDEPENDENT -eq 0 ]] && LEARNER=(-p learner:=fleet)
ARBITER_PID=()
REPLACED=()  # arbiters stopped and started again
start_arbiter() { # I: robot i's arbiter
    local i="$1" r="robot_$1"
    spawn "$r" "arbiter($r)" "$OUT/$r/arbiter.log" "$BAGGER" arbiter --record-dir "$OUT/$r/record" \
        --ros-args --params-file "$PARAMS" -r "__ns:=/$r" -p "robot_name:=$r" -p "frame_id:=$r" \
        -p mode:=lockstep -p "seed:=$((SEED + i))" -p "obs_dim:=$OBS_DIM" -p "act_dim:=$ACT_DIM" \
        -p novice:=in_process -p expert_mode:=on_demand "${LEARNER[@]}" "${EXTRA[@]}"
    ARBITER_PID[$i]=$!
}
for ((i = 0; i < ROBOTS; i++)); do
    mkdir -p "$OUT/robot_$i/record"
    start_arbiter "$i"
done

# Then the sims, each once its arbiter is up; their episode lines go to the terminal, prefixed.
SIM_PIDS=()
for ((i = 0; i < ROBOTS; i++)); do
    r="robot_$i"
    for start in 1 2 3; do
        wait_up "$OUT/$r/arbiter.log" " up: "
        n=$(grep -c "rebuilding its DDS side" "$OUT/$r/arbiter.log" 2>/dev/null || true)
        [[ "${n:-0}" -gt 0 ]] && echo "[fleet] $r: its arbiter rebuilt its DDS side $n time(s) before it matched the expert side"
        grep -q "announcing anyway" "$OUT/$r/arbiter.log" 2>/dev/null \
            && echo "[fleet] $r: its arbiter announced without matching the expert side" >&2
        [[ $INDEPENDENT -eq 1 ]] || break
        # DDS matches each side on its own: the arbiter (RustDDS) saw its expert's endpoints, but
        # the expert (Fast DDS) may not know the arbiter's. Seen 3 times in 24 robots under load
        # (8 robots x 3 runs): one expert got none of 400 requests, two got every request but
        # their answers never reached the arbiter (its sim saw them). Wait for the expert's side
        # both ways; else start the arbiter again (a new participant).
        for _ in $(seq 200); do expert_sees "$OUT/host/expert_$r.log" && break; sleep 0.05; done
        expert_sees "$OUT/host/expert_$r.log" && break
        if [[ $start -eq 3 ]]; then
            echo "[fleet] $r: its expert has not matched the arbiter's requests after 3 starts; going on" >&2
            break
        fi
        echo "[fleet] $r: its expert has not matched the arbiter both ways within 10 s: starting the arbiter again" >&2
        REPLACED+=("${ARBITER_PID[$i]}")
        kill -TERM "${ARBITER_PID[$i]}" 2>/dev/null || true
        wait "${ARBITER_PID[$i]}" 2>/dev/null || true
        mv "$OUT/$r/arbiter.log" "$OUT/$r/arbiter.start$start.log"
        mv "$OUT/$r/record" "$OUT/$r/record.start$start"  # (no episode was recorded there)
        mkdir -p "$OUT/$r/record"
        start_arbiter "$i"
    done
    ( exec ip netns exec "$r" "$PY" -m sim_bridge sim --task "$TASK" --episodes "$EPISODES" --mode lockstep \
        --seed "$((SEED + 1000 * i))" --csv "$OUT/$r/metrics.csv" --subscribers 1 \
        --wait-topics expert/command,expert/request --startup-timeout 120 \
        --ros-args -r "__ns:=/$r" ) \
        > >(trap '' INT; tee "$OUT/$r/sim.log" | grep --line-buffered -E 'episode [0-9]+:|ERROR|summary|stopped' \
            | sed -u -E "s/^[0-9:]+ sim_bridge INFO //; s/^/[$r] /") 2>&1 &
    SIM_PIDS+=("$!")
    echo "$! sim($r)" >>"$OUT/pids"
done

T_START=$(date +%s.%N)
INTERRUPTED=0
trap 'INTERRUPTED=1; for p in "${SIM_PIDS[@]}"; do kill -TERM "$p" 2>/dev/null || true; done' INT TERM
if [[ "$TIMEOUT" -gt 0 ]]; then
    ( sleep "$TIMEOUT"; echo "[fleet] --timeout $TIMEOUT s: stopping the sims" >&2
      for p in "${SIM_PIDS[@]}"; do kill -TERM "$p" 2>/dev/null || true; done ) &
    WATCHDOG=$!
fi
RC=0
# Until every sim has exited. A sim that printed its summary but has not exited 15 s later is
# killed: seen once in 42 runs, rclpy's shutdown spinning in Fast DDS's destroy_participant
# (DomainParticipant::set_listener) at 100% CPU, deaf to TERM; its CSV is complete by then.
declare -A SUMMARY_AT=()
left=${#SIM_PIDS[@]}
while [[ $left -gt 0 ]]; do
    left=0
    for i in "${!SIM_PIDS[@]}"; do
        p="${SIM_PIDS[$i]}"
        [[ -n "$p" ]] || continue
        if ! kill -0 "$p" 2>/dev/null; then
            rc=0; wait "$p" 2>/dev/null || rc=$?
            [[ $rc -eq 0 || -n "${SUMMARY_AT[$i]:-}" ]] || RC=$rc
            SIM_PIDS[$i]=""
            continue
        fi
        left=$((left + 1))
        if [[ -z "${SUMMARY_AT[$i]:-}" ]] && grep -q '\[sim\] summary' "$OUT/robot_$i/sim.log" 2>/dev/null; then
            SUMMARY_AT[$i]=$SECONDS
        elif [[ -n "${SUMMARY_AT[$i]:-}" && $((SECONDS - SUMMARY_AT[$i])) -ge 15 ]]; then
            echo "[fleet] robot_$i: its sim printed its summary 15 s ago and has not exited: killing it" >&2
            kill -KILL "$p" 2>/dev/null || true
        fi
    done
    # (The wait builtin, so that a Ctrl-C's trap runs at once; set -e must not end the loop.)
    if [[ $left -gt 0 ]]; then sleep 0.5 & wait $! || true; fi
done
[[ -n "${WATCHDOG:-}" ]] && kill "$WATCHDOG" 2>/dev/null || true
sleep 0.3  # the progress filters' last lines
net_stats "$(awk -v a="$T_START" -v b="$(date +%s.%N)" 'BEGIN { printf "%.2f", b - a }')" >"$OUT/net.csv"
# A Ctrl-C reaches the sims too (one process group): one that says so was interrupted, even where
# bash did not run the trap above (seen 1 in 3 runs of test_fleet's Ctrl-C test: bash skips a
# SIGINT trap when the foreground child it was waiting for exits normally, "wait and cooperative
# exit"; which child it was is not pinned down).
if [[ $INTERRUPTED -eq 0 ]] && grep -qs '\[sim\] stopped by SIGINT' "$OUT"/robot_*/sim.log; then
    INTERRUPTED=1
fi
[[ $INTERRUPTED -eq 1 ]] && { echo "[fleet] interrupted: stopping the nodes" >&2; RC=130; }
for i in "${!PIDS[@]}"; do
    [[ " ${REPLACED[*]} " == *" ${PIDS[$i]} "* ]] && continue
    if [[ $INTERRUPTED -eq 0 ]] && ! kill -0 "${PIDS[$i]}" 2>/dev/null; then
        echo "[fleet] ${NAMES[$i]} exited early; see its log under $OUT" >&2
    fi
done
# Stop the nodes before the report, so that their logs are complete.
stop_all

INDEP_ARG=()
[[ $INDEPENDENT -eq 1 ]] && INDEP_ARG=(--independent)
"$PY" -m sim_bridge.fleet_report "$OUT" --robots "$ROBOTS" --experts "$EXPERTS" --episodes "$EPISODES" \
    "${INDEP_ARG[@]}" | tee "$OUT/summary.txt" || { [[ $RC -ne 0 ]] || RC=1; }  # a robot that did not finish
exit "$RC"
