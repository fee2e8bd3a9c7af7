#!/usr/bin/env bash
# The model card's evaluation in one command: renders the held-out graft-sim set (seed 90210,
# never used in training; skipped when already there) and scores a model on it with
# `graftd eval` — guidance none / naive 300 / IP-Basic 300, 1000, 3000 points and 4/8/16 beams
# at t = 0 (pre-fill alone), 1, 2, 4, 8, 16, 32, plus the anytime budget sweep (up to 32
# iterations, to show the curve in time; graftd itself stops at the model's anytime.max_iters).
#
#   scripts/eval-model.sh [MODEL_DIR (models/default)] [OUT_DIR (models/eval)] [graftd eval options...]
#
# Writes OUT_DIR/eval.md, eval.json, anytime.png (and the budget plot).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
model=${1:-models/default}
out=${2:-models/eval}
shift $(($# < 2 ? $# : 2))
data=out/heldout-seed90210

scripts/fetch-ort.sh
cargo build --release --locked -q -p graft-sim -p graftd
if [[ ! -f "$data/.complete" ]]; then
  target/release/graft-sim --out "$data" --frames 30 --seed 90210 \
    --guidance uniform:300,uniform:1000,uniform:3000,beams:4,beams:8,beams:16
  touch "$data/.complete"
fi
mkdir -p "$out"
target/release/graftd eval --dataset "$data" --format sim --model "$model" \
  --guidance none,naive_300,ipbasic --iters 0,1,2,4,8,16,32 --budget-ms 50,100,200 --budget-max-iters 32 \
  --json "$out/eval.json" --markdown "$out/eval.md" --plot "$out/anytime.png" "$@"
