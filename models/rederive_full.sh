#!/usr/bin/env bash
# Re-derive models/full (early + late fusion) from models/default: widen the
# default model's encoder input to RGB + XYZ (new channels zero: step 0 is the default model),
# fine-tune with the frozen neural pre-fill (models/prefill), export, and rerun the ablation
# tables of the model card. Resumable (same command); run it with the cores free.
#   models/rederive_full.sh [STEPS (400)]        GRAFT_TRAIN_THREADS (2), GRAFT_ITERS (12),
#   GRAFT_MAX_ITERS (models/default's anytime.max_iters, else 8): model.json's cap,
#   GRAFT_DAMPING (models/default's anytime.damping as AFTER:RATE, else none)
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
steps=${1:-400}
threads=${GRAFT_TRAIN_THREADS:-2}
iters=${GRAFT_ITERS:-12}
py=models/.venv/bin/python
run=out/full-rederive
data=out/probe16/data
sim=out/heldout-seed90210

scripts/fetch-ort.sh
cargo build --release --locked -q -p graft-sim -p graftd
sim_set() {  # folder frames seed guidance
  [[ -f "$1/.complete" ]] && return
  target/release/graft-sim --out "$1" --frames "$2" --seed "$3" --guidance "$4"
  touch "$1/.complete"
}
sim_set "$data/train600" 600 1 beams:4,beams:8,beams:16
sim_set "$data/trainval" 8 2 uniform:300
sim_set "$sim" 30 90210 uniform:300,uniform:1000,uniform:3000,beams:4,beams:8,beams:16

mkdir -p "$run"
# (models/full/base-checkpoint.pth stays the previous default, which the model card's
# "previous default" section describes; the export records this checkpoint's sha256.)
OMP_NUM_THREADS=$threads $py models/train_fusion.py --data "$data/train600" --val "$data/trainval" \
  --init models/default/checkpoint.pth --prefill models/prefill/checkpoint.pth \
  --out "$run" --steps "$steps" --iters "$iters" --threads "$threads" --resume 2>&1 | tee -a "$run/train.log"
cp "$run/weights.pth" models/full/checkpoint.pth
max_iters=${GRAFT_MAX_ITERS:-$($py -c 'import json,sys; print(json.load(open(sys.argv[1])).get("anytime", {}).get("max_iters", 8))' models/default/model.json)}
damping=${GRAFT_DAMPING:-$($py -c 'import json,sys; d=json.load(open(sys.argv[1])).get("anytime", {}).get("damping"); print(str(d["after"]) + ":" + str(d["rate"]) if d else "")' models/default/model.json)}
damping_args=()
[[ -n $damping ]] && damping_args=(--damping "$damping")
$py models/export.py --checkpoint models/full/checkpoint.pth --name graft-cpu-census2-full --out models/full \
  --max-iters "$max_iters" "${damping_args[@]}"

# The ablation (model card, "Ablation on the held-out sim set"): late fusion = models/default.
mkdir -p models/eval/ablation
eval_rows() {  # name model guidance...
  local name=$1 model=$2; shift 2
  target/release/graftd eval --dataset "$sim" --format sim --model "$model" --guidance "$(IFS=,; echo "$*")" \
    --iters 0,8,16,32 --json "models/eval/ablation/$name.json" --markdown "models/eval/ablation/$name.md"
}
eval_rows late models/default ipbasic_300 neural_300
eval_rows full models/full naive_300 ipbasic_300 neural_300 none
echo "models/full re-derived from models/default: models/eval/ablation/{late,full}.md"
