#!/usr/bin/env bash
# Runs bagger's core benchmarks (criterion) and the Python peers on this machine, one after the
# other, and prints a table of ratios (peer time / bagger time; > 1 means bagger is faster).
# Usage: benches/run_core_peers.sh [python]   (default: .venv/bin/python)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${1:-.venv/bin/python}
OUT=${OUT:-target/core-peers}
mkdir -p "$OUT"
cargo bench --bench core -- --warm-up-time 1 --measurement-time 3 2>&1 | tee "$OUT/criterion.txt" >/dev/null
"$PY" benches/peers/numpy_peer.py > "$OUT/numpy.jsonl"
"$PY" benches/peers/sklearn_gp_peer.py 1000 2000 > "$OUT/sklearn.jsonl"
"$PY" - "$OUT" <<'PYEOF'
import json, os, re, sys
out = sys.argv[1]
unit = {"ps": 1e-12, "ns": 1e-9, "µs": 1e-6, "us": 1e-6, "ms": 1e-3, "s": 1.0}
rust = {}
name = None
for line in open(os.path.join(out, "criterion.txt")):
    m = re.match(r"^(\S+)\s+time:\s+\[(\S+) (\S+) (\S+) (\S+) (\S+) (\S+)\]", line)
    if m is None:
        m2 = re.match(r"^(\S+)$", line.strip())
        if m2 and "/" in line:
            name = m2.group(1)
        m3 = re.match(r"^\s+time:\s+\[(\S+) (\S+) (\S+) (\S+) (\S+) (\S+)\]", line)
        if m3 and name:
            rust[name] = float(m3.group(3)) * unit[m3.group(4)]
        continue
    rust[m.group(1)] = float(m.group(4)) * unit[m.group(5)]
peers = [json.loads(l) for f in ("numpy.jsonl", "sklearn.jsonl") for l in open(os.path.join(out, f)) if l.strip()]
pairs = {"decision": "decision/bagger_reacher"}
for n in (1000, 5000, 25000):
    pairs[f"retrain/{n}"] = f"retrain/{n}"
print(f"{'benchmark':34} {'bagger':>12} {'peer':>10} {'peer time':>12} {'ratio':>8}")
for p in peers:
    if p.get("seconds") is None:
        print(f"{p['bench']:34} {'':>12} {p['impl']:>10} {'n/a':>12}   ({p.get('note','')})")
        continue
    b = p["bench"]
    if b.startswith("gp_exact_fit/"):
        n = b.split("/")[1]
        cands = [f"gp/exact_fit/{n}", "gp/sparse_fit/25000"]
    elif b.startswith("gp_exact_predict_200/"):
        n = b.split("/")[1]
        cands = [f"gp/exact_predict_200/{n}"]
    else:
        cands = [pairs.get(b, b)]
    for c in cands:
        if c in rust:
            print(f"{b + ' vs ' + c:34} {rust[c]:12.3e} {p['impl']:>10} {p['seconds']:12.3e} {p['seconds']/rust[c]:8.1f}")
extra = [k for k in rust]
print("\nall bagger timings (median, s):")
for k in sorted(rust):
    print(f"  {k:40} {rust[k]:.3e}")
for p in peers:
    if "coverage" in p:
        print(f"  sklearn held-out UCB coverage {p['bench']}: {p['coverage']:.3f}")
PYEOF
