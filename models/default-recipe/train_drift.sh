#!/usr/bin/env bash
# The guided drift past t = 8: fine-tune the main run's step 8,000 (its final state,
# checkpoints/main-census2-last.pth; models/default until this run replaced it) with 24 training iterations, so that the sequence loss and the settle term
# (`--settle-weight`, the second half of the iterations: 13-24) reach the iterations where it
# drifts most (the main run trained 16). Resumable; start or resume (same command):
#   GRAFT_TRAIN_CORE=0,1 GRAFT_TRAIN_THREADS=2 setsid nohup models/default-recipe/train_drift.sh > /dev/null 2>&1 < /dev/null &
# Stop cleanly: kill -TERM $(cat out/probe16/train_drift.pid)
# Needs out/probe16/data/train600 (ARCH_SEARCH.md, "Reproduce"). Log: out/probe16/train_drift.log;
# checkpoints: out/probe16/runs/drift24/. A session that pauses with steps left commits its resume
# state as models/default-recipe/checkpoints/drift24-last.pth (+ drift24-log.jsonl), one file,
# replaced; the run's end removes it (the run ended at step 1,500: its weights are
# models/default/checkpoint.pth). Evaluate as train_main.sh says, with --iters 1,8,16,24,32.
set -euo pipefail
cd "$(dirname "$0")/../.."
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
CORE=${GRAFT_TRAIN_CORE:-1}
THREADS=${GRAFT_TRAIN_THREADS:-1}
run=out/probe16/runs/drift24
mkdir -p "$run"
# A paused run's committed resume state (if any) seeds a fresh out/.
if [[ ! -f $run/last.pth && -f models/default-recipe/checkpoints/drift24-last.pth ]]; then
  cp models/default-recipe/checkpoints/drift24-last.pth "$run/last.pth"
  cp models/default-recipe/checkpoints/drift24-log.jsonl "$run/log.jsonl"
fi
echo $$ > out/probe16/train_drift.pid
exec taskset -c "$CORE" models/.venv/bin/python models/default-recipe/train_fine.py --config census2 \
    --data out/probe16/data/train600 --out "$run" --init models/default-recipe/checkpoints/main-census2-last.pth \
    --steps 1500 --crop 256x640 --batch 4 --iters 24 --zero-p 0.3 --settle-weight 0.5 \
    --lr 1e-4 --pct-start 0.05 \
    --threads "$THREADS" --ckpt-minutes 5 --resume >> out/probe16/train_drift.log 2>&1
