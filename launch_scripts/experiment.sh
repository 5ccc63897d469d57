#!/usr/bin/env bash
# The paper's experiment through the real ROS 2 loop: for every gate and seed, a full run of
# sim + expert + novice + arbiter (launch_scripts/demo.sh), each in its own isolated network
# namespace so that runs can go in parallel; then the report (Table I, Figures 1-2).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

usage() {
    cat <<'EOF2'
Usage: launch_scripts/experiment.sh [options] [-- ARBITER_ROS_ARGS...]

For each gate G and seed s, runs launch_scripts/demo.sh (lockstep, isolated namespace) into
OUT/G/seed-s/ and marks it done; finished runs are not redone, so an interrupted experiment
resumes where it stopped. Each run directory holds metrics.csv, the MCAP, arbiter_args.txt and
commit.txt; OUT/experiment.json describes the latest invocation, OUT/invocations.jsonl all of
them. Then writes OUT/report/ (Table I as Markdown, figures as PNG) with
`python -m sim_bridge.report OUT`.

Options:
  --task reacher|hopper|pusher   the task (default reacher)
  --gates LIST            comma-separated gates (default dagger,safe_dagger,bagger); every run
                          also gets an expert-only reference (gate expert_only) per seed
  --seeds N               seeds 0..N-1 (default 3)
  --episodes E            episodes per run (default 100)
  --jobs J                runs in parallel (default 1; each run uses about one core)
  --out DIR               experiment directory (default runs/experiment-<task>)
  --variant NAME=ARGS     an extra configuration: gate bagger with the ros-args ARGS, reported
                          as NAME; repeatable, e.g. --variant 'bagger-gp=-p predictor:=gp'
  --no-report             skip the report step
  --no-setup              skip launch_scripts/setup.sh
  -h, --help              show this help

Arguments after `--` go to every arbiter's --ros-args (e.g. -- -p tau:=0.15).
EOF2
}

TASK=reacher
GATES=dagger,safe_dagger,bagger
SEEDS=3
EPISODES=100
JOBS=1
OUT=""
REPORT=1
SETUP=1
VARIANTS=()
EXTRA=()
while [[ $# -gt 0 ]]; do
    case "$1" in
        --task) TASK="${2:?--task needs a value}"; shift ;;
        --gates) GATES="${2:?--gates needs a list}"; shift ;;
        --seeds) SEEDS="${2:?--seeds needs a number}"; shift ;;
        --episodes) EPISODES="${2:?--episodes needs a number}"; shift ;;
        --jobs) JOBS="${2:?--jobs needs a number}"; shift ;;
        --out) OUT="${2:?--out needs a directory}"; shift ;;
        --variant) VARIANTS+=("${2:?--variant needs NAME=ARGS}"); shift ;;
        --no-report) REPORT=0 ;;
        --no-setup) SETUP=0 ;;
        -h|--help) usage; exit 0 ;;
        --) shift; EXTRA=("$@"); break ;;
        *) echo "experiment.sh: unknown option '$1' (see --help)" >&2; exit 2 ;;
    esac
    shift
done
case "$TASK" in reacher|hopper|pusher) ;; *) echo "experiment.sh: --task must be reacher, hopper or pusher" >&2; exit 2 ;; esac
for n in "$SEEDS" "$EPISODES" "$JOBS"; do
    [[ "$n" =~ ^[0-9]+$ && "$n" -gt 0 ]] || { echo "experiment.sh: --seeds, --episodes and --jobs take positive integers" >&2; exit 2; }
done
[[ -n "$OUT" ]] || OUT="$ROOT/runs/experiment-$TASK"
mkdir -p "$OUT"
OUT="$(cd "$OUT" && pwd)"

if [[ $SETUP -eq 1 ]]; then
    "$ROOT/launch_scripts/setup.sh" -q
fi

# One line per run: NAME<TAB>SEED<TAB>ARBITER ARGS (space-separated, no spaces inside an arg).
PLAN="$OUT/plan.tsv"
: >"$PLAN"
for s in $(seq 0 $((SEEDS - 1))); do
    printf 'expert_only\t%s\t-p gate:=expert_only\n' "$s" >>"$PLAN"
    for g in ${GATES//,/ }; do
        printf '%s\t%s\t-p gate:=%s\n' "$g" "$s" "$g" >>"$PLAN"
    done
    for v in "${VARIANTS[@]+"${VARIANTS[@]}"}"; do
        printf '%s\t%s\t-p gate:=bagger %s\n' "${v%%=*}" "$s" "${v#*=}" >>"$PLAN"
    done
done

cat >"$OUT/experiment.json" <<EOF2
{"task": "$TASK", "gates": "$GATES", "seeds": $SEEDS, "episodes": $EPISODES,
 "extra_ros_args": "${EXTRA[*]+"${EXTRA[*]}"}", "machine": "$(nproc) cores, $(uname -srm)",
 "commit": "$(git -C "$ROOT" rev-parse --short HEAD 2>/dev/null || echo unknown)",
 "started": "$(date -u +%Y-%m-%dT%H:%M:%SZ)"}
EOF2
# experiment.json describes the latest invocation; every invocation (a resumed or extended
# experiment has several) is kept, one line each, in invocations.jsonl.
tr -d '\n' <"$OUT/experiment.json" >>"$OUT/invocations.jsonl"
echo >>"$OUT/invocations.jsonl"

run_one() { # NAME SEED ARGS...
    local name="$1" seed="$2"; shift 2
    local dir="$OUT/$name/seed-$seed"
    if [[ -f "$dir/done" ]]; then
        echo "[experiment] $name seed $seed: done before, skipped"
        return 0
    fi
    rm -rf "$dir"
    mkdir -p "$dir"
    printf '%s\n' "$*" >"$dir/arbiter_args.txt"
    { git -C "$ROOT" rev-parse --short HEAD 2>/dev/null || echo unknown; } >"$dir/commit.txt"
    local t0; t0=$(date +%s)
    # Episode e of seed s is reset with seed 100000 s + e: every gate sees the same targets.
    if "$ROOT/launch_scripts/demo.sh" --no-setup --task "$TASK" --episodes "$EPISODES" \
            --seed $((100000 * seed)) --out "$dir" -- "$@" ${EXTRA[@]+"${EXTRA[@]}"} \
            >"$dir/demo.log" 2>&1; then
        echo "$(( $(date +%s) - t0 ))" >"$dir/done"
        echo "[experiment] $name seed $seed ($(cat "$dir/done") s): $(grep -h '\[sim\] summary' "$dir/demo.log" | sed 's/.*summary: //')"
    else
        echo "[experiment] $name seed $seed FAILED (see $dir/demo.log)" >&2
        return 1
    fi
}
export -f run_one
export OUT TASK EPISODES ROOT
export EXTRA_STR="${EXTRA[*]+"${EXTRA[*]}"}"

T0=$(date +%s)
FAIL=0
# shellcheck disable=SC2016
tr '\t' ' ' <"$PLAN" | xargs -P "$JOBS" -L 1 bash -c 'EXTRA=($EXTRA_STR); run_one "$@"' _ || FAIL=1
if [[ $FAIL -eq 1 ]]; then
    echo "[experiment] runs finished in $(( $(date +%s) - T0 )) s; some failed (see */seed-*/demo.log)" >&2
else
    echo "[experiment] runs finished in $(( $(date +%s) - T0 )) s"
fi

if [[ $REPORT -eq 1 ]]; then
    "$ROOT/.venv/bin/python" -m sim_bridge.report "$OUT"
fi
exit "$FAIL"
