#!/usr/bin/env bash
# The fleet experiment (issue 15): Reacher, N robots, K = 1 and 2 experts, the three priorities,
# against N independent single-robot BAgger runs; one launch_scripts/fleet.sh run per
# configuration and seed, then the table and the figure (sim_bridge.fleet_plot).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

usage() {
    cat <<'EOF'
Usage: launch_scripts/fleet_experiment.sh [options]

Runs launch_scripts/fleet.sh once per configuration and seed (configurations: independent,
and K experts x priority for each K and priority given), skipping runs whose fleet.csv is
already there (so an interrupted experiment resumes), then writes DIR/table.md, DIR/runs.csv
and DIR/fleet.png (python -m sim_bridge.fleet_plot DIR).

Options:
  --robots N          robots per run (default 8)
  --episodes E        episodes per robot (default 5)
  --experts "1 2"     expert counts (default "1 2")
  --priorities "ucb cur random"  (default all three)
  --seeds "0 1 2"     seeds (default "0 1 2")
  --no-independent    skip the independent baseline
  --only-independent  run the baseline only
  --out DIR           results (default runs/fleet-experiment)
  --docs DIR          also copy table.md, runs.csv, fleet.png and each run's fleet.csv, net.csv
                      and args.txt to DIR (e.g. docs/results/fleet)
  --no-setup          skip launch_scripts/setup.sh
  -h, --help          show this help

Arguments after `--` go to every arbiter (fleet.sh -- ...).
EOF
}

ROBOTS=8
EPISODES=5
EXPERTS="1 2"
PRIORITIES="ucb cur random"
SEEDS="0 1 2"
INDEP=1
FLEET=1
OUT="$ROOT/runs/fleet-experiment"
SETUP=1
DOCS=""
EXTRA=()
while [[ $# -gt 0 ]]; do
    case "$1" in
        --robots) ROBOTS="$2"; shift ;;
        --episodes) EPISODES="$2"; shift ;;
        --experts) EXPERTS="$2"; shift ;;
        --priorities) PRIORITIES="$2"; shift ;;
        --seeds) SEEDS="$2"; shift ;;
        --no-independent) INDEP=0 ;;
        --only-independent) FLEET=0 ;;
        --out) OUT="$2"; shift ;;
        --docs) DOCS="$2"; shift ;;
        --no-setup) SETUP=0 ;;
        -h|--help) usage; exit 0 ;;
        --) shift; EXTRA=("$@"); break ;;
        *) echo "fleet_experiment.sh: unknown option '$1' (see --help)" >&2; exit 2 ;;
    esac
    shift
done
[[ $SETUP -eq 1 ]] && "$ROOT/launch_scripts/setup.sh" -q
mkdir -p "$OUT"
OUT="$(cd "$OUT" && pwd)"

CONFIGS=()
[[ $INDEP -eq 1 ]] && CONFIGS+=("independent")
if [[ $FLEET -eq 1 ]]; then
    for k in $EXPERTS; do for p in $PRIORITIES; do CONFIGS+=("k${k}_$p"); done; done
fi

FAILED=()
T0=$(date +%s)
for seed in $SEEDS; do
    for c in "${CONFIGS[@]}"; do
        dir="$OUT/${c}_s$seed"
        if [[ -f "$dir/fleet.csv" && -f "$dir/done" ]]; then echo "[experiment] $c seed $seed: done before"; continue; fi
        rm -rf "$dir"
        args=(--robots "$ROBOTS" --episodes "$EPISODES" --seed "$seed" --out "$dir" --no-setup)
        if [[ "$c" == independent ]]; then
            args+=(--independent)
        else
            k="${c#k}"; k="${k%%_*}"; p="${c#*_}"
            args+=(--experts "$k" --priority "$p")
        fi
        t=$(date +%s)
        rc=0
        "$ROOT/launch_scripts/fleet.sh" "${args[@]}" -- "${EXTRA[@]}" >"$OUT/${c}_s$seed.log" 2>&1 || rc=$?
        mkdir -p "$dir"
        printf '%s\n' "${args[*]} -- ${EXTRA[*]}" >"$dir/args.txt"
        if [[ $rc -eq 0 ]]; then
            echo "$(( $(date +%s) - t ))" >"$dir/done"
            echo "[experiment] $c seed $seed: $(( $(date +%s) - t )) s: $(grep '^fleet: ' "$OUT/${c}_s$seed.log" | tail -n 1)"
        else
            FAILED+=("${c}_s$seed (exit $rc)")
            echo "[experiment] $c seed $seed FAILED (exit $rc): $OUT/${c}_s$seed.log" >&2
        fi
    done
done
echo "[experiment] ${#CONFIGS[@]} configurations x $(wc -w <<<"$SEEDS") seeds in $(( $(date +%s) - T0 )) s"
PYTHONPATH="$ROOT/sim_bridge" "$ROOT/.venv/bin/python" -m sim_bridge.fleet_plot "$OUT"
if [[ -n "$DOCS" ]]; then
    mkdir -p "$DOCS"
    cp "$OUT/table.md" "$OUT/runs.csv" "$OUT/fleet.png" "$DOCS/"
    for d in "$OUT"/*_s*/; do
        [[ -f "$d/done" ]] || continue
        mkdir -p "$DOCS/$(basename "$d")"
        cp "$d/fleet.csv" "$d/net.csv" "$d/args.txt" "$d/summary.txt" "$DOCS/$(basename "$d")/" 2>/dev/null || true
    done
    echo "[experiment] copied to $DOCS"
fi
if [[ ${#FAILED[@]} -gt 0 ]]; then
    echo "[experiment] failed: ${FAILED[*]}" >&2
    exit 1
fi
