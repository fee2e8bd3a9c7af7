#!/usr/bin/env bash
# Architecture search: the short screening run + held-out evaluation of every candidate,
# one after another, pinned to core 1 with one thread (the machine's other core is shared).
#   models/default-recipe/run_candidates.sh [STEPS] [CONFIG...]
# Needs out/probe16/data/{train,heldout} (see models/default-recipe/ARCH_SEARCH.md, "Reproduce").
set -euo pipefail
cd "$(dirname "$0")/../.."
STEPS=${1:-550}; shift || true
CONFIGS=${*:-base census4 fcorr8 census4-fcorr8 fcorr4 census2}
PY=models/.venv/bin/python
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
for c in $CONFIGS; do
  run=out/probe16/runs/$c
  taskset -c 1 $PY models/default-recipe/train_fine.py --config "$c" --data out/probe16/data/train \
      --out "$run" --steps "$STEPS" --crop 256x512 --batch 4 --iters 8 --threads 1 --resume \
      >> "out/probe16/train_$c.log" 2>&1
  taskset -c 1 $PY models/default-recipe/eval_fine.py --checkpoint "$run/weights.pth" \
      --data out/probe16/data/heldout --out "$run/eval.json" > "out/probe16/eval_$c.log" 2>&1
done
