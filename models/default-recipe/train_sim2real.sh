#!/usr/bin/env bash
# From sim to real (issue 36): fine-tune the shipped model (models/default/checkpoint.pth, the
# drift fine-tune's step 1,500) with the sim-to-real augmentation (`--augment sim2real`,
# graft_models/recipe.py `Augment.SIM2REAL`: per-camera photometric, exposure, vignetting, noise,
# blur, JPEG and an occluder in the right image; LiDAR range noise, dropped returns,
# misregistration and outliers before the pre-fill), 600 steps of 16 training iterations (one
# session on 2 vCPUs at ~7-9 s a step: short enough to measure on the real frames, then decide).
# Resumable; start or resume (same command):
#   GRAFT_TRAIN_CORE=1 GRAFT_TRAIN_THREADS=1 setsid nohup models/default-recipe/train_sim2real.sh > /dev/null 2>&1 < /dev/null &
# Stop cleanly: kill -TERM $(cat out/probe16/train_sim2real.pid)
# Needs out/probe16/data/train600 (ARCH_SEARCH.md, "Reproduce"). Log: out/probe16/train_sim2real.log;
# checkpoints: out/probe16/runs/sim2real/. A session that pauses with steps left commits its resume
# state as models/default-recipe/checkpoints/sim2real-last.pth (+ sim2real-log.jsonl), one file,
# replaced; the run's end removes it. Evaluate as train_main.sh says.
set -euo pipefail
cd "$(dirname "$0")/../.."
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
CORE=${GRAFT_TRAIN_CORE:-1}
THREADS=${GRAFT_TRAIN_THREADS:-1}
run=out/probe16/runs/sim2real
mkdir -p "$run"
# A paused run's committed resume state (if any) seeds a fresh out/.
if [[ ! -f $run/last.pth && -f models/default-recipe/checkpoints/sim2real-last.pth ]]; then
  cp models/default-recipe/checkpoints/sim2real-last.pth "$run/last.pth"
  cp models/default-recipe/checkpoints/sim2real-log.jsonl "$run/log.jsonl"
fi
echo $$ > out/probe16/train_sim2real.pid
exec taskset -c "$CORE" nice -n 10 models/.venv/bin/python models/default-recipe/train_fine.py --config census2 \
    --data out/probe16/data/train600 --out "$run" --init models/default/checkpoint.pth \
    --augment sim2real --steps 600 --crop 256x640 --batch 4 --iters 16 --zero-p 0.3 --settle-weight 0.5 \
    --lr 1e-4 --pct-start 0.05 \
    --threads "$THREADS" --ckpt-minutes 5 --resume >> out/probe16/train_sim2real.log 2>&1
