#!/usr/bin/env bash
# Sets up everything bagger needs on a fresh machine, and nothing by hand:
#   1. a Python venv at ./.venv (CPython 3.11: the ROS 2 Jazzy wheels are cp311),
#   2. the pinned wheels of requirements/*.txt (rclpy from PyPI, mujoco, gymnasium, ...),
#   3. the ROS 2 interface package msg/ (bagger_msgs) built for rclpy and installed into the venv,
#   4. the Rust binary target/release/bagger (cargo build --release).
# Idempotent: each step keeps a stamp (a hash of its inputs) and is skipped when nothing changed.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
STAMPS="$VENV/.bagger-stamps"
BUILD="$ROOT/build"

usage() {
    cat <<EOF
Usage: launch_scripts/setup.sh [options]

Creates ./.venv with the pinned Python wheels (requirements/*.txt), builds msg/ (bagger_msgs)
for rclpy into it, and builds the Rust binary (target/release/bagger). Each step is skipped
when its inputs have not changed since the last successful run.

Options:
  --no-rust     skip the cargo build
  --no-python   skip the venv, the wheels and the message package
  --force       redo every step even if its stamp is current
  --relock      reinstall requirements/*.txt without the lock, then rewrite
                requirements/constraints.lock from the result (after adding a dependency)
  -q, --quiet   print only the step headers and errors
  -h, --help    show this help

Environment:
  PYTHON        the interpreter to build the venv from (default: python3.11, else python3;
                must be CPython 3.11)
  CARGO         cargo to use (default: cargo on PATH, else ~/.cargo/bin/cargo)
EOF
}

DO_RUST=1
DO_PY=1
FORCE=0
RELOCK=0
QUIET=0
while [[ $# -gt 0 ]]; do
    case "$1" in
        --no-rust) DO_RUST=0 ;;
        --no-python) DO_PY=0 ;;
        --force) FORCE=1 ;;
        --relock) RELOCK=1 ;;
        -q|--quiet) QUIET=1 ;;
        -h|--help) usage; exit 0 ;;
        *) echo "setup.sh: unknown option '$1' (see --help)" >&2; exit 2 ;;
    esac
    shift
done

say() { echo "[setup] $*"; }
die() { echo "[setup] ERROR: $*" >&2; exit 1; }
# Runs a command, showing its output only on failure (or always, unless --quiet).
run_logged() {
    local log="$1"; shift
    if [[ $QUIET -eq 1 ]]; then
        if ! "$@" >"$log" 2>&1; then
            tail -n 40 "$log" >&2
            die "failed: $* (full log: $log)"
        fi
    else
        if ! "$@" 2>&1 | tee "$log"; then
            die "failed: $* (full log: $log)"
        fi
    fi
}
hash_files() { # prints one hash over the names and contents of the given files
    local f
    for f in "$@"; do
        printf '%s\n' "${f#"$ROOT"/}"
        cat "$f"
    done | sha256sum | cut -d' ' -f1
}
stamp_ok() { [[ $FORCE -eq 0 && -f "$STAMPS/$1" && "$(cat "$STAMPS/$1")" == "$2" ]]; }
stamp_set() { mkdir -p "$STAMPS"; printf '%s' "$2" >"$STAMPS/$1"; }

# Child processes (pip, cmake, cargo) are in our process group; on Ctrl-C they get the signal too.
trap 'echo "[setup] interrupted" >&2; exit 130' INT TERM

mkdir -p "$BUILD"

# ---------------------------------------------------------------- Python
if [[ $DO_PY -eq 1 ]]; then
    # Prerequisites: CPython 3.11 with venv, a C/C++ toolchain for the rosidl-generated code.
    if [[ -z "${PYTHON:-}" ]]; then
        if command -v python3.11 >/dev/null 2>&1; then PYTHON=python3.11
        elif command -v python3 >/dev/null 2>&1; then PYTHON=python3
        else die "no python3 found; install CPython 3.11 (e.g. apt-get install python3.11 python3.11-venv)"; fi
    fi
    PYVER="$("$PYTHON" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null)" \
        || die "cannot run '$PYTHON'"
    [[ "$PYVER" == "3.11" ]] || die "$PYTHON is Python $PYVER; the ROS 2 Jazzy wheels need CPython 3.11 (set PYTHON=/path/to/python3.11)"
    for tool in cc c++ make; do
        command -v "$tool" >/dev/null 2>&1 \
            || die "'$tool' not found: building msg/ needs a C/C++ toolchain (apt-get install build-essential)"
    done

    if [[ ! -x "$VENV/bin/python" ]] || ! "$VENV/bin/python" -c 'import sys; assert sys.version_info[:2] == (3, 11)' 2>/dev/null; then
        say "creating venv at $VENV with $PYTHON"
        rm -rf "$VENV"
        "$PYTHON" -m venv "$VENV" || die "'$PYTHON -m venv' failed (apt-get install python3.11-venv?)"
        FORCE_PIP=1
    else
        FORCE_PIP=0
    fi

    shopt -s nullglob
    REQS=()
    for f in "$ROOT"/requirements/*.txt; do
        # bench.txt: the benchmarks' peers (jax, onnxruntime), in their own venv under build/
        [[ "$(basename "$f")" == bench.txt ]] || REQS+=("$f")
    done
    shopt -u nullglob
    [[ ${#REQS[@]} -gt 0 ]] || die "no requirements/*.txt found"
    LOCK="$ROOT/requirements/constraints.lock"
    PIP_INPUTS=("${REQS[@]}")
    [[ -f "$LOCK" ]] && PIP_INPUTS+=("$LOCK")
    PIP_HASH="$(hash_files "${PIP_INPUTS[@]}")"
    if [[ $RELOCK -eq 1 ]] || [[ $FORCE_PIP -eq 1 ]] || ! stamp_ok pip "$PIP_HASH"; then
        say "installing Python wheels: ${REQS[*]#"$ROOT"/}"
        PIP=("$VENV/bin/python" -m pip install --disable-pip-version-check)
        [[ $QUIET -eq 1 ]] && PIP+=(-q)
        REQ_ARGS=()
        for r in "${REQS[@]}"; do REQ_ARGS+=(-r "$r"); done
        if [[ $RELOCK -eq 0 && -f "$LOCK" ]]; then REQ_ARGS+=(-c "$LOCK"); fi
        run_logged "$BUILD/pip.log" "${PIP[@]}" "${REQ_ARGS[@]}"
        if [[ $RELOCK -eq 1 ]]; then
            {
                echo "# Every package of the tested venv, pinned (pip freeze, less the editable sim_bridge). Written by setup.sh --relock;"
                echo "# used as a pip constraints file, so it pins versions without installing anything."
                "$VENV/bin/python" -m pip freeze --disable-pip-version-check | grep -v -e '^bagger' -e '^-e ' | LC_ALL=C sort -f
            } >"$LOCK"
            say "wrote ${LOCK#"$ROOT"/}"
            PIP_HASH="$(hash_files "${REQS[@]}" "$LOCK")"
        fi
        stamp_set pip "$PIP_HASH"
        rm -f "$STAMPS/msg"   # new wheels: rebuild the messages against them
    else
        say "Python wheels up to date"
    fi

    # bagger_msgs for rclpy, installed into the venv (nothing to source afterwards).
    mapfile -t MSG_FILES < <(find "$ROOT/msg" -type f | LC_ALL=C sort)
    MSG_HASH="$(hash_files "${MSG_FILES[@]}")-$(cat "$STAMPS/pip")"
    if ! stamp_ok msg "$MSG_HASH" || ! "$VENV/bin/python" -c 'import bagger_msgs.msg' >/dev/null 2>&1; then
        say "building msg/ (bagger_msgs) for rclpy"
        rm -rf "$BUILD/msg"
        mkdir -p "$BUILD/msg"
        (
            cd "$BUILD/msg"
            export PATH="$VENV/bin:$PATH" CMAKE_PREFIX_PATH="$VENV" AMENT_PREFIX_PATH="$VENV"
            run_logged "$BUILD/msg-cmake.log" "$VENV/bin/cmake" "$ROOT/msg" \
                -DPython3_EXECUTABLE="$VENV/bin/python3" -DCMAKE_INSTALL_PREFIX="$VENV" \
                -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release
            run_logged "$BUILD/msg-make.log" make -j"$(nproc)"
            run_logged "$BUILD/msg-install.log" make install
        )
        HOME="${HOME:-$ROOT}" "$VENV/bin/python" -c 'from bagger_msgs.msg import Observation, Command, Decision, EpisodeEvent, ArbiterStatus, PolicyUpdate, QueriedSample, ExpertRequest, Handover' \
            || die "bagger_msgs was built but cannot be imported (see $BUILD/msg-*.log)"
        stamp_set msg "$MSG_HASH"
    else
        say "bagger_msgs up to date"
    fi

    # sim_bridge itself, as an editable install (`python -m sim_bridge` from anywhere, edits
    # live). --no-deps: its dependencies are the pinned wheels above; --no-build-isolation: the
    # venv's own setuptools (>= 64, PEP 660) builds it, nothing is fetched for the build.
    SB_HASH="$(hash_files "$ROOT/sim_bridge/pyproject.toml")-$(cat "$STAMPS/pip")"
    if ! stamp_ok sim_bridge "$SB_HASH" || ! "$VENV/bin/python" -I -c 'import sim_bridge.tasks' >/dev/null 2>&1; then
        say "installing sim_bridge (pip install -e)"
        SITE="$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
        rm -f "$SITE/bagger_sim_bridge.pth"   # the path file of earlier set-ups
        run_logged "$BUILD/sim_bridge-install.log" "$VENV/bin/python" -m pip install \
            --disable-pip-version-check -q --no-deps --no-build-isolation -e "$ROOT/sim_bridge"
        stamp_set sim_bridge "$SB_HASH"
    else
        say "sim_bridge up to date"
    fi
fi

# ---------------------------------------------------------------- Rust
if [[ $DO_RUST -eq 1 ]]; then
    CARGO="${CARGO:-}"
    if [[ -z "$CARGO" ]]; then
        if command -v cargo >/dev/null 2>&1; then CARGO=cargo
        elif [[ -x "$HOME/.cargo/bin/cargo" ]]; then CARGO="$HOME/.cargo/bin/cargo"
        else die "cargo not found: install Rust (rustup) >= 1.88, or run with --no-rust"; fi
    fi
    # cargo is its own stamp: a no-op build takes well under a second.
    # DDS Security (rustdds's `security` feature, `bagger security`, the command tags) links
    # OpenSSL, in every build: the system's (Debian: libssl-dev + pkg-config; installed here
    # with apt-get when missing and this runs as root), else built from source by the
    # `vendored-openssl` feature (needs perl and make; minutes more). The choice goes to
    # build/cargo-features, which launch_scripts/test.sh passes to clippy and cargo test.
    have_ssl() { [[ -n "${OPENSSL_DIR:-}" ]] || { command -v pkg-config >/dev/null 2>&1 && pkg-config --exists openssl; }; }
    if ! have_ssl && [[ $(id -u) -eq 0 ]] && command -v apt-get >/dev/null 2>&1; then
        say "no system OpenSSL: apt-get install libssl-dev pkg-config"
        mkdir -p "$BUILD"
        { apt-get install -y -q --no-install-recommends libssl-dev pkg-config \
            || { apt-get update -q && apt-get install -y -q --no-install-recommends libssl-dev pkg-config; }; } \
            >"$BUILD/apt-openssl.log" 2>&1 || say "apt-get failed (log: $BUILD/apt-openssl.log)"
    fi
    CARGO_ARGS=(build --release)
    FEATURES=""
    if have_ssl; then
        :
    elif command -v perl >/dev/null 2>&1 && command -v make >/dev/null 2>&1 \
        && perl -MFindBin -MIPC::Cmd -MFile::Compare -e1 >/dev/null 2>&1; then
        say "no system OpenSSL (libssl-dev, pkg-config): building OpenSSL from source (feature vendored-openssl)"
        FEATURES="--features=vendored-openssl"
        CARGO_ARGS+=("$FEATURES")
    else
        die "bagger links OpenSSL for DDS Security and found neither a system OpenSSL (pkg-config openssl) nor perl + make to build one. Install one of: 'apt-get install libssl-dev pkg-config' (Debian/Ubuntu), or 'apt-get install perl make' (then setup.sh builds OpenSSL itself)"
    fi
    mkdir -p "$BUILD"
    echo "$FEATURES" >"$BUILD/cargo-features"
    say "building the Rust binary (cargo ${CARGO_ARGS[*]})"
    [[ $QUIET -eq 1 ]] && CARGO_ARGS+=(-q)
    ( cd "$ROOT" && "$CARGO" "${CARGO_ARGS[@]}" ) \
        || die "cargo build --release failed"
    [[ -x "$ROOT/target/release/bagger" ]] || die "target/release/bagger missing after the build"
fi

say "done"
