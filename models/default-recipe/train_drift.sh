#!/usr/bin/env bash
# Issue 16, the guided drift past t = 8: fine-tune the shipped model (models/default, step 8,000
# of the main run) with 24 training iterations, so that the sequence loss and the settle term
# (`--settle-weight`, the second half of the iterations: 13-24) reach the iterations where it
# drifts most (the main run trained 16). Resumable; start or resume (same command):
#   GRAFT_TRAIN_CORE=0,1 GRAFT_TRAIN_THREADS=2 setsid nohup models/probe/train_drift.sh > /dev/null 2>&1 < /dev/null &
# Stop cleanly: kill -TERM $(cat out/probe16/train_drift.pid)
# Needs out/probe16/data/train600 (ARCH_PROBE.md, "Reproduce"). Log: out/probe16/train_drift.log;
# checkpoints: out/probe16/runs/drift24/ (copied to models/probe/checkpoints/drift24-* at the end
# of a session). Evaluate as train_main.sh says, with --iters 1,8,16,24,32.
set -euo pipefail
cd "$(dirname "$0")/../.."
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
CORE=${GRAFT_TRAIN_CORE:-1}
THREADS=${GRAFT_TRAIN_THREADS:-1}
run=out/probe16/runs/drift24
mkdir -p "$run"
# A resumed session starts from the committed checkpoint when out/ is fresh.
if [[ ! -f $run/last.pth && -f models/probe/checkpoints/drift24-last.pth ]]; then
  cp models/probe/checkpoints/drift24-last.pth "$run/last.pth"
  cp models/probe/checkpoints/drift24-log.jsonl "$run/log.jsonl"
fi
echo $$ > out/probe16/train_drift.pid
exec taskset -c "$CORE" models/.venv/bin/python models/probe/train_probe.py --config census2 \
    --data out/probe16/data/train600 --out "$run" --init models/default/checkpoint.pth \
    --steps 1500 --crop 256x640 --batch 4 --iters 24 --zero-p 0.3 --settle-weight 0.5 \
    --lr 1e-4 --pct-start 0.05 \
    --threads "$THREADS" --ckpt-minutes 5 --resume >> out/probe16/train_drift.log 2>&1
