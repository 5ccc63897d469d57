#!/usr/bin/env bash
# Runs bagger's core benchmarks and the Python peers one after the other on this machine, on
# the same data (benches/core_peers.rs writes train.csv / test.csv, the peers read them), and
# prints one table of ratios (peer time / bagger time; > 1 means bagger is faster).
#
# Usage: benches/run_core_peers.sh [python]     (default: .venv/bin/python)
# Environment: OUT (default target/core-peers), GP_RESTARTS (default 1, both sides),
#   GP_EXACT_SIZES (Rust exact GP, default 1000,2000), GP_SPARSE_SIZES (default
#   1000,5000,25000), SKLEARN_SIZES (default "1000 2000"), RETRAIN_SIZES (default
#   "1000 5000 25000"), QUICK=1 (criterion: shorter measurement).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${1:-.venv/bin/python}
export CORE_PEERS_DIR=${OUT:-target/core-peers}
export GP_RESTARTS=${GP_RESTARTS:-1}
mkdir -p "$CORE_PEERS_DIR"
D=$CORE_PEERS_DIR
MT=3
[[ "${QUICK:-0}" == 1 ]] && MT=1
echo "== Rust: decision p50, GP fits (writes the shared data) ==" >&2
cargo bench --bench core_peers 2>"$D/core_peers.err" | tee "$D/bagger.jsonl" >&2
echo "== Rust: criterion (decision, novice, retrain) ==" >&2
cargo bench --bench core -- --warm-up-time 1 --measurement-time "$MT" 2>&1 | tee "$D/criterion.txt" | grep -E "time:|^[a-z_]+/" >&2 || true
echo "== NumPy peer ==" >&2
# shellcheck disable=SC2086
"$PY" benches/peers/numpy_peer.py ${RETRAIN_SIZES:-1000 5000 25000} | tee "$D/numpy.jsonl" >&2
echo "== scikit-learn peer ==" >&2
# shellcheck disable=SC2086
"$PY" benches/peers/sklearn_gp_peer.py ${SKLEARN_SIZES:-1000 2000} | tee "$D/sklearn.jsonl" >&2
"$PY" benches/peers/core_table.py "$D"
