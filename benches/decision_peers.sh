#!/usr/bin/env bash
# One BAgger decision (psi 11-16-16-1, dropout 0.2, M = 32, mu + 2 sigma) in bagger, NumPy and
# onnxruntime (one thread), side by side in one run, on the same trained weights
# (benches/decision_peers.rs writes psi.json, benches/peers/decision_peers.py loads it).
#
# Usage: benches/decision_peers.sh [CALLS]     (default 20000 calls per side)
# Environment: OUT (default target/decision-peers), SCALING=1 (also decision p50 against psi
#   width 16/64/256 and M 8/32/128). The peers run in build/bench-venv (benches/bench_venv.sh
#   makes it from requirements/bench.txt on first use).
# Last line: `decision p50_us bagger=X numpy=Y onnxruntime=Z`.
set -euo pipefail
cd "$(dirname "$0")/.."
CALLS=${1:-20000}
export DECISION_DIR=${OUT:-target/decision-peers}
mkdir -p "$DECISION_DIR"
# shellcheck source=benches/bench_venv.sh
source benches/bench_venv.sh
echo "== load: $(uptime) ==" >&2
CALLS=$CALLS cargo bench --bench decision_peers 2>"$DECISION_DIR/rust.err" | tee "$DECISION_DIR/bagger.jsonl" >&2
"$BENCH_PY" benches/peers/decision_peers.py "$DECISION_DIR" "$CALLS" | tee "$DECISION_DIR/peers.jsonl" >&2
echo "== load: $(uptime) ==" >&2
"$BENCH_PY" - "$DECISION_DIR" <<'PY'
import json, os, sys
d = sys.argv[1]
rows = [json.loads(l) for f in ("bagger.jsonl", "peers.jsonl") for l in open(os.path.join(d, f)) if l.strip()]
t = {r["impl"]: r["seconds"] for r in rows if r.get("bench") == "decision"}
b = t["bagger"]
fmt = lambda v: "n/a" if v is None else f"{v * 1e6:.3f}"
for k in ("numpy", "onnxruntime"):
    if t.get(k):
        print(f"ratio {k}/bagger = {t[k] / b:.1f}x", file=sys.stderr)
print(f"decision p50_us bagger={fmt(b)} numpy={fmt(t.get('numpy'))} onnxruntime={fmt(t.get('onnxruntime'))}")
PY
