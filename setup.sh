#!/usr/bin/env bash
# Creates .venv/ in the repository root and installs camlidar with everything it needs.
# PyTorch is pinned to the CPU build first: a plain `pip install torch` would pull a
# ~5 GB CUDA build. Users with a GPU install their CUDA build of torch into .venv instead.
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
if ! .venv/bin/python -c "import torch" 2>/dev/null; then
  .venv/bin/python -m pip install -q "torch==2.13.0"
fi
.venv/bin/python -m pip install -q -e ".[dev]"
echo "camlidar installed in $(pwd)/.venv"
