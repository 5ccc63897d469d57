#!/usr/bin/env bash
# The fleet learner's scale table of docs/BENCHMARKS.md ("Fleet learner"): retrain time and
# FleetModel size against fleet |D| (benches/fleet_learner.rs), with the machine and its load.
# Usage: benches/fleet_learner.sh [SIZES]   (default 1000,10000,100000; e.g. 1000,10000,100000,1000000)
# The JSON lines go to target/fleet_learner.jsonl too.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
cd "$ROOT"
SIZES="${1:-1000,10000,100000}"
cargo bench --bench fleet_learner --no-run --quiet
echo "# $(date -u '+%F %H:%M UTC'); $(nproc) cores: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs); load $(cut -d' ' -f1-3 /proc/loadavg)"
FLEET_SIZES="$SIZES" ROBOTS="${ROBOTS:-8}" cargo bench --bench fleet_learner --quiet -- \
    | tee target/fleet_learner.jsonl | python3 -c '
import json, sys
print("| fleet |D| | robots | ingest (record + fsync + D) per query | retrain | model | FleetModel on the wire |")
print("|---|---|---|---|---|---|")
q = None
for line in sys.stdin:
    line = line.strip()
    if not line.startswith("{"):
        continue
    r = json.loads(line)
    n = int(r["bench"].split("/")[1])
    ingest, retrain = r["ingest_us_per_query"], r["retrain_s"]
    model, cdr = r["model_bytes"], r["fleet_model_cdr_bytes"]
    print(f"| {n:,} | {r['"'"'robots'"'"']} | {ingest:.1f} us | {retrain:.2f} s | {model:,} B | {cdr:,} B |", flush=True)
    q = r["fleet_query_cdr_bytes"]
print(f"FleetQuery (Reacher: 10-d observation, 2-d action) on the wire: {q} B CDR")
'
echo "# load after: $(cut -d' ' -f1-3 /proc/loadavg)"
