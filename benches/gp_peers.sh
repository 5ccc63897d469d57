#!/usr/bin/env bash
# The exact GP (RBF ARD + white noise, L-BFGS on the log marginal likelihood, 1 restart) in
# bagger on 1 and on 2 threads (GP_THREADS, the blocked Cholesky and inverse) beside
# scikit-learn's GaussianProcessRegressor (LAPACK / OpenBLAS, its default threads), side by
# side in one run on the same samples. Prints a table of fit times and ratios.
#
# Usage: benches/gp_peers.sh [python]    (default .venv/bin/python, which has scikit-learn)
# Environment: GP_SIZES (bagger, default "500 1000 2000"), SKLEARN_SIZES (default "500 1000"),
#   THREADS (bagger thread counts, default "1 2"), SKLEARN_THREADS (OpenBLAS threads of the
#   scikit-learn peer, default: OpenBLAS's own choice), OUT (default target/gp-peers).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${1:-.venv/bin/python}
export CORE_PEERS_DIR=${OUT:-target/gp-peers}
export GP_RESTARTS=1
mkdir -p "$CORE_PEERS_DIR"
D=$CORE_PEERS_DIR
SIZES=$(tr ' ' ',' <<<"${GP_SIZES:-500 1000 2000}")
echo "== load: $(uptime) ==" >&2
cargo bench --bench core_peers --no-run 2>/dev/null
for t in ${THREADS:-1 2}; do
    echo "== bagger, $t thread(s) ==" >&2
    GP_THREADS=$t GP_EXACT_SIZES=$SIZES GP_SPARSE_SIZES=" " cargo bench --bench core_peers 2>"$D/bagger_t$t.err" \
        | grep gp_exact | sed "s/\"impl\": \"bagger\"/\"impl\": \"bagger_t$t\"/" | tee "$D/bagger_t$t.jsonl" >&2
    echo "   load: $(uptime)" >&2
done
echo "== scikit-learn ==" >&2
if [[ -n "${SKLEARN_THREADS:-}" ]]; then
    export OPENBLAS_NUM_THREADS=$SKLEARN_THREADS OMP_NUM_THREADS=$SKLEARN_THREADS
fi
# shellcheck disable=SC2086
"$PY" -u benches/peers/sklearn_gp_peer.py ${SKLEARN_SIZES:-500 1000} | tee "$D/sklearn.jsonl" >&2
echo "== load: $(uptime) ==" >&2
"$PY" - "$D" <<'PY'
import glob, json, os, sys
d = sys.argv[1]
rows = [json.loads(l) for f in sorted(glob.glob(os.path.join(d, "*.jsonl"))) for l in open(f) if l.strip()]
fits = {}
for r in rows:
    if r["bench"].startswith("gp_exact/"):
        fits.setdefault(int(r["bench"].split("/")[1]), {})[r["impl"]] = r
impls = sorted({i for v in fits.values() for i in v if i.startswith("bagger")})
print("| n | " + " | ".join(f"{i} fit" for i in impls) + " | sklearn fit | " + " | ".join(f"sklearn / {i}" for i in impls) + " | coverage (" + ", ".join(impls) + ", sklearn) | RMSE |")
print("|---" * (2 + 2 * len(impls)) + "|---|---|")
for n in sorted(fits):
    f = fits[n]
    sk = f.get("sklearn")
    cells = [f"{f[i]['fit_s']:.2f} s" if i in f else "-" for i in impls]
    ratios = [f"{sk['fit_s'] / f[i]['fit_s']:.2f}x" if sk and i in f else "-" for i in impls]
    cov = ", ".join(f"{f[i]['coverage']:.3f}" for i in impls + ["sklearn"] if i in f)
    rmse = ", ".join(f"{f[i]['rmse']:.4f}" for i in impls + ["sklearn"] if i in f)
    skc = f"{sk['fit_s']:.2f} s" if sk else "-"
    print(f"| {n} | " + " | ".join(cells) + f" | {skc} | " + " | ".join(ratios) + f" | {cov} | {rmse} |")
PY
