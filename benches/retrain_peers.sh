#!/usr/bin/env bash
# One bagger retrain (novice 11-16-16-2 + psi 11-16-16-1, 20 epochs each, batch 64) beside the
# same retrain in JAX (jit, CPU), side by side in one run on the same samples, and the
# learner's memory against |D|. PyTorch: see requirements/bench.txt (does not import from
# PyPI's wheel here); the script runs it where `torch` imports in the bench venv.
#
# Usage: benches/retrain_peers.sh [SIZES]     (default 1000,5000,25000; JAX runs the sizes
#   up to 25k)
# Environment: OUT (default target/retrain-peers), REPS (bagger, default 3), JAX_ENABLE_X64=1
#   (JAX in float64 as bagger).
set -euo pipefail
cd "$(dirname "$0")/.."
SIZES=${1:-1000,5000,25000}
export RETRAIN_DIR=${OUT:-target/retrain-peers}
mkdir -p "$RETRAIN_DIR"
# shellcheck source=benches/bench_venv.sh
source benches/bench_venv.sh
echo "== load: $(uptime) ==" >&2
RETRAIN_SIZES=$SIZES cargo bench --bench retrain_peers 2>"$RETRAIN_DIR/rust.err" | tee "$RETRAIN_DIR/bagger.jsonl" >&2
JAX_SIZES=$(tr ',' '\n' <<<"$SIZES" | awk '$1 <= 25000' | tr '\n' ' ')
# shellcheck disable=SC2086
JAX_PLATFORMS=cpu "$BENCH_PY" benches/peers/retrain_jax.py "$RETRAIN_DIR" $JAX_SIZES | tee "$RETRAIN_DIR/jax.jsonl" >&2
echo "== load: $(uptime) ==" >&2
"$BENCH_PY" - "$RETRAIN_DIR" <<'PY'
import json, os, sys
d = sys.argv[1]
rows = [json.loads(l) for f in ("bagger.jsonl", "jax.jsonl") for l in open(os.path.join(d, f)) if l.strip()]
by = {}
for r in rows:
    by.setdefault(r["bench"], {})[r["impl"]] = r
print("| \\|D\\| | bagger | JAX (jit, steady) | JAX first call (compile) | JAX / bagger | D held (MiB) | retrain peak over D (MiB) |")
print("|---|---|---|---|---|---|---|")
for b in sorted(by, key=lambda k: int(k.split("/")[1])):
    r = by[b]["bagger"]
    j = by[b].get("jax") or {}
    js = j.get("seconds")
    ratio = f"{js / r['seconds']:.2f}x" if js else "-"
    jst = f"{js:.3f} s" if js else "-"
    jf = f"{j['first_with_compile_s']:.2f} s" if js else "-"
    print(f"| {b.split('/')[1]} | {r['seconds']:.3f} s | {jst} | {jf} | {ratio} | {r['dataset_mib']:.1f} | {r['retrain_peak_over_d_mib']:.1f} |")
PY
