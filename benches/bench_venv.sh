#!/usr/bin/env bash
# Sourced by the peer benchmarks: makes build/bench-venv (its own venv, not the shared .venv)
# with requirements/bench.txt, once per change of that file, and sets BENCH_PY to its python.
_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
_venv="$_root/build/bench-venv"
_req="$_root/requirements/bench.txt"
_base=${BASE_PY:-python3.11}
command -v "$_base" >/dev/null || _base=python3
_stamp="$_venv/.bench-req.sha256"
_want="$(sha256sum "$_req" | cut -d' ' -f1)"
if [[ ! -x "$_venv/bin/python" ]] || [[ "$(cat "$_stamp" 2>/dev/null)" != "$_want" ]]; then
    echo "== bench venv: $_venv (requirements/bench.txt) ==" >&2
    "$_base" -m venv "$_venv"
    "$_venv/bin/python" -m pip install -q --disable-pip-version-check -r "$_req" >&2
    echo "$_want" >"$_stamp"
fi
BENCH_PY="$_venv/bin/python"
export BENCH_PY
