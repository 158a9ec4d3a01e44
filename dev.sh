#!/usr/bin/env bash
# helilab's one entry point for a fresh checkout.
#   ./dev.sh demo [OUT]   identify, compare and export on the built-in default (writes OUT, default demo-out/)
#   ./dev.sh test [ARGS]  run the test suite (pytest ARGS)
#   ./dev.sh bench        run every benchmark script
# The first call creates .venv from requirements.lock (every dependency pinned);
# later calls reuse it while requirements.lock and pyproject.toml are unchanged.
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
VENV=.venv
STAMP=$VENV/.helilab-stamp
want=$(cat requirements.lock pyproject.toml | sha256sum | cut -d' ' -f1)
if [[ ! -x $VENV/bin/python || ! -f $STAMP || "$(cat "$STAMP")" != "$want" ]]; then
    echo "dev.sh: installing pinned dependencies into $VENV" >&2
    "$PY" -m venv "$VENV"
    "$VENV/bin/python" -m pip install -q -r requirements.lock
    "$VENV/bin/python" -m pip install -q --no-deps --no-build-isolation -e .
    echo "$want" > "$STAMP"
fi
export MPLBACKEND=Agg
cmd=${1:-}
shift || true
case "$cmd" in
    demo)  exec "$VENV/bin/python" demo.py --out "${1:-demo-out}" ;;
    test)  exec "$VENV/bin/python" -m pytest -q "$@" ;;
    bench) for f in benchmarks/bench_*.py; do echo "== $f"; "$VENV/bin/python" "$f"; done ;;
    *) echo "usage: ./dev.sh demo [OUT] | test [PYTEST ARGS] | bench" >&2; exit 2 ;;
esac
