#!/usr/bin/env bash
# Set up vitvs in ./.venv. Usage: bash commands/setup.sh [--test]
#   --test   also install the test tools (pytest, ruff, transformers for the peer test).
# A torch that the base Python already has is used as it is (the venv sees system packages);
# only when there is none is torch==2.13.0 installed: a CPU build where the package index serves
# one (this project's machines, through their pip configuration), the CUDA build of several GB on
# plain PyPI for Linux (install a CPU torch first to avoid it; it is then used as it is).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
extras=""
[ "${1:-}" = "--test" ] && extras="[test]"

if ! "$PY" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
  echo "setup: vitvs needs Python >= 3.11 ($PY is $("$PY" -V 2>&1))" >&2
  exit 1
fi
if [ ! -x .venv/bin/python ]; then
  if "$PY" -c 'import torch' 2>/dev/null; then
    echo "setup: using the torch already installed for $PY"
    "$PY" -m venv --system-site-packages .venv
  else
    "$PY" -m venv .venv
  fi
fi
if ! .venv/bin/python -c 'import torch' 2>/dev/null; then
  echo "setup: installing torch==2.13.0 (the build the package index serves)"
  .venv/bin/python -m pip install -q --disable-pip-version-check torch==2.13.0
fi
log=$(mktemp)
if ! .venv/bin/python -m pip install -q --disable-pip-version-check -e ".${extras}" >"$log" 2>&1; then
  cat "$log" >&2
  echo "setup: pip install failed" >&2
  exit 1
fi
rm -f "$log"
.venv/bin/python -c 'import vitvs_cli, torch; print(f"setup: vitvs {vitvs_cli.__version__}, torch {torch.__version__} ready in .venv")'
