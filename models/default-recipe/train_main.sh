#!/usr/bin/env bash
# The longer training of the recommended candidate (census2) with the improved
# recipe, on one core, resumable. Start or resume (same command):
#   setsid nohup models/default-recipe/train_main.sh > /dev/null 2>&1 < /dev/null &
# Stop cleanly (finishes the current step, writes last.pth + weights.pth, exits 0):
#   kill -TERM $(cat out/probe16/train_main.pid)
# Log: out/probe16/train_main.log (appended); checkpoints: out/probe16/runs/main-census2/.
# Evaluate a checkpoint (held-out seed 90210):
#   OMP_NUM_THREADS=1 taskset -c 1 models/.venv/bin/python models/default-recipe/eval_fine.py \
#       --checkpoint out/probe16/runs/main-census2/weights.pth --data out/probe16/data/heldout \
#       --out out/probe16/runs/main-census2/eval.json
# Session 9 (from step ~5,970 on): --settle-weight 0.5 prices the late iterations' updates
# (recipe.sequence_loss): the t = 8 -> 16 Bad1 drift was there on training frames too.
set -euo pipefail
cd "$(dirname "$0")/../.."
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
CORE=${GRAFT_TRAIN_CORE:-1}
THREADS=${GRAFT_TRAIN_THREADS:-1}
echo $$ > out/probe16/train_main.pid
exec taskset -c "$CORE" models/.venv/bin/python models/default-recipe/train_fine.py --config census2 \
    --data out/probe16/data/train600 --out out/probe16/runs/main-census2 \
    --init out/probe16/runs/census2/weights.pth \
    --steps 8000 --crop 256x640 --batch 4 \
    --iters-schedule 0:8,2000:12,5000:16 --zero-p-schedule 0:0.5,1500:0.3 \
    --settle-weight 0.5 \
    --threads "$THREADS" --ckpt-minutes 5 --resume >> out/probe16/train_main.log 2>&1
