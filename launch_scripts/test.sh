#!/usr/bin/env bash
# The whole test suite: set-up, cargo test, the Python tests (sim_bridge/tests and tests/python,
# which include the end-to-end run of five Reacher episodes through the real nodes). Every part
# that starts DDS participants runs inside launch_scripts/isolated.sh. Ends with the runners'
# own summary lines.
set -uo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
LOGS="$ROOT/build/test-logs"

usage() {
    cat <<'EOF'
Usage: launch_scripts/test.sh [options] [-- PYTEST_ARGS...]

Runs, in order: launch_scripts/setup.sh (venv, wheels, bagger_msgs, release binary), the checks
(`cargo fmt --check`, `cargo clippy --all-targets -- -D warnings`, `ruff check`, `mypy` on
sim_bridge; the first that fails stops the run with one line saying which and how to fix it),
`cargo test` (built outside, run inside an isolated network namespace), and pytest over
sim_bridge/tests and tests/python (inside the namespace; includes tests/python/test_e2e_reacher.py,
five Reacher episodes in lockstep through sim, expert, novice and arbiter). Logs go to
build/test-logs/. The exit status is non-zero if any part failed.

Options:
  --no-cargo     skip cargo test
  --no-python    skip pytest
  --no-setup     skip setup.sh
  --no-checks    skip fmt, clippy, ruff and mypy
  -h, --help     show this help
Arguments after `--` go to pytest (e.g. -- -k e2e).
EOF
}

DO_CARGO=1
DO_PY=1
DO_SETUP=1
DO_CHECKS=1
PYTEST_EXTRA=()
while [[ $# -gt 0 ]]; do
    case "$1" in
        --no-cargo) DO_CARGO=0 ;;
        --no-python) DO_PY=0 ;;
        --no-setup) DO_SETUP=0 ;;
        --no-checks) DO_CHECKS=0 ;;
        -h|--help) usage; exit 0 ;;
        --) shift; PYTEST_EXTRA=("$@"); break ;;
        *) echo "test.sh: unknown option '$1' (see --help)" >&2; exit 2 ;;
    esac
    shift
done

mkdir -p "$LOGS"
ISO="$ROOT/launch_scripts/isolated.sh"
FAILED=()
SUMMARY=()
TOTAL_P=0
TOTAL_F=0
START=$(date +%s)

# Children run in the foreground; a Ctrl-C reaches them with us. Say what was cut short.
trap 'echo "[test] interrupted" >&2; exit 130' INT TERM

section() { echo; echo "[test] ===== $* ($(( $(date +%s) - START )) s)"; }

if [[ $DO_SETUP -eq 1 ]]; then
    section "setup"
    if ! "$ROOT/launch_scripts/setup.sh" -q; then
        echo "[test] setup failed: nothing else can run" >&2
        exit 1
    fi
fi

CARGO="${CARGO:-$(command -v cargo || echo "$HOME/.cargo/bin/cargo")}"
# The OpenSSL choice setup.sh made (empty, or --features=vendored-openssl): the same build.
read -r -a FEATURES < <(cat "$ROOT/build/cargo-features" 2>/dev/null || true) || true
if [[ $DO_CHECKS -eq 1 ]]; then
    section "checks: cargo fmt, clippy, ruff, mypy"
    check() {
        local what=$1 fix=$2
        shift 2
        if ! ( cd "$ROOT" && "$@" ) >"$LOGS/check.log" 2>&1; then
            tail -n 40 "$LOGS/check.log"
            echo "[test] check failed: $what (fix: $fix); nothing else runs" >&2
            echo "total: 0 passed, 1 failed"
            exit 1
        fi
        echo "[test] $what: ok"
    }
    check "cargo fmt --check" "cargo fmt" "$CARGO" fmt --check
    check "cargo clippy --all-targets -- -D warnings" "the warnings above" \
        "$CARGO" clippy --quiet --all-targets "${FEATURES[@]}" -- -D warnings
    check "ruff check" ".venv/bin/ruff check --fix, or by hand" "$ROOT/.venv/bin/ruff" check --quiet .
    check "mypy sim_bridge" "the errors above" bash -c 'cd sim_bridge && ../.venv/bin/mypy --no-error-summary'
fi
if [[ $DO_CARGO -eq 1 ]]; then
    section "cargo test"
    [[ -x "$CARGO" ]] || { echo "[test] cargo not found (install Rust >= 1.88)" >&2; exit 1; }
    # Building needs crates.io (outside the namespace); running may start DDS (inside it).
    if ( cd "$ROOT" && "$CARGO" test --no-run --quiet "${FEATURES[@]}" 2>&1 | tee "$LOGS/cargo-build.log" ); then
        ( cd "$ROOT" && "$ISO" "$CARGO" test --no-fail-fast "${FEATURES[@]}" 2>&1 | tee "$LOGS/cargo-test.log" )
        rc=${PIPESTATUS[0]}
        [[ $rc -eq 0 ]] || FAILED+=("cargo test (exit $rc)")
        # cargo prints one "test result:" line per test binary; keep them for the summary.
        while IFS= read -r line; do SUMMARY+=("$line"); done < <(grep -E '^test result:' "$LOGS/cargo-test.log")
        read -r p f < <(awk '/^test result:/ {p+=$4; f+=$6} END {print p+0, f+0}' "$LOGS/cargo-test.log")
        TOTAL_P=$((TOTAL_P + p)); TOTAL_F=$((TOTAL_F + f))
    else
        FAILED+=("cargo test (build)")
        SUMMARY+=("cargo test: build failed (see $LOGS/cargo-build.log)")
        TOTAL_F=$((TOTAL_F + 1))
    fi
fi

if [[ $DO_PY -eq 1 ]]; then
    section "pytest: sim_bridge/tests tests/python"
    PY="$ROOT/.venv/bin/python"
    [[ -x "$PY" ]] || { echo "[test] $PY missing: run launch_scripts/setup.sh" >&2; exit 1; }
    export ROS_LOG_DIR="${ROS_LOG_DIR:-$ROOT/build/ros-log}"
    export HOME="${HOME:-$ROOT/build}"
    # tests/python/test_ros_e2e.py is run by `cargo test` (tests/ros_e2e.rs), against the binary
    # cargo just built: not a second time here.
    ( cd "$ROOT" && "$ISO" "$PY" -m pytest -q -p no:cacheprovider --rootdir "$ROOT" --ignore=tests/python/test_ros_e2e.py \
        -W "ignore::DeprecationWarning" sim_bridge/tests tests/python "${PYTEST_EXTRA[@]}" \
        2>&1 | tee "$LOGS/pytest.log" )
    rc=${PIPESTATUS[0]}
    [[ $rc -eq 0 ]] || FAILED+=("pytest (exit $rc)")
    line="$(grep -E '(passed|failed|error|no tests ran).* in [0-9.]+s' "$LOGS/pytest.log" | tail -n 1)"
    SUMMARY+=("${line:-pytest: no summary line (see $LOGS/pytest.log)}")
    count() { grep -oE "[0-9]+ $1" <<<"$line" | grep -oE '^[0-9]+' || true; }
    p=$(count passed); f=$(count failed); e=$(count 'errors?')
    TOTAL_P=$((TOTAL_P + ${p:-0})); TOTAL_F=$((TOTAL_F + ${f:-0} + ${e:-0}))
    [[ $rc -eq 0 || -n "$f$e" ]] || TOTAL_F=$((TOTAL_F + 1))
fi

section "summary"
for line in "${SUMMARY[@]}"; do echo "$line"; done
if [[ ${#FAILED[@]} -gt 0 ]]; then
    echo "[test] FAILED: ${FAILED[*]} (logs in $LOGS), $(( $(date +%s) - START )) s"
    echo "total: $TOTAL_P passed, $TOTAL_F failed"
    exit 1
fi
echo "[test] all passed in $(( $(date +%s) - START )) s"
echo "total: $TOTAL_P passed, $TOTAL_F failed"
