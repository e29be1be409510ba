#!/usr/bin/env bash
# Train the 3-stage correspondence cascade in sequence (each stage starts from the previous
# stage's best checkpoint) and copy the results into src/camlidar/weights/.
# Usage: scripts/train_cascade.sh [RUNS_DIR] [extra `camlidar train` options, e.g. --device cuda]
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${1:-runs/cascade}
shift || true
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
PY=${PYTHON:-.venv/bin/python}
for s in 1 2 3; do
  if [ -f "$RUNS/stage$s/last.pt" ]; then
    $PY -m camlidar.cli train configs/stage$s.yaml --out "$RUNS/stage$s" --resume "$RUNS/stage$s/last.pt" "$@"
  else
    $PY -m camlidar.cli train configs/stage$s.yaml --out "$RUNS/stage$s" "$@"
  fi
done
