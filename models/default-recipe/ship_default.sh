#!/usr/bin/env bash
# Ship a snapshot of the longer run as models/default and rerun every table of the
# model card that depends on it (held-out sim, the two real KITTI frames with the local match
# on and off, the local-match sweep). Run it with the training stopped (quiet cores).
#   models/default-recipe/ship_default.sh [WEIGHTS (out/probe16/runs/main-census2/weights.pth)]
#   GRAFT_MAX_ITERS (8): the most iterations its held-out curve supports (model.json's
#   anytime.max_iters, graftd's cap; the 100 ms rows below run under it, as graftd does);
#   GRAFT_DAMPING (none): AFTER:RATE, the loop's damping of the later steps (anytime.damping).
# Writes models/default/*, models/eval/*, out/ship/kitti-{semi_global,census,off}.md and
# out/local-match/sweep.md. Then: models/rederive_full.sh (models/full from this model).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
cd "$root"
weights=${1:-out/probe16/runs/main-census2/weights.pth}
max_iters=${GRAFT_MAX_ITERS:-8}
damping=()
[[ -n ${GRAFT_DAMPING:-} ]] && damping=(--damping "$GRAFT_DAMPING")
kitti=../shared/data/kitti-object-sample
out=out/ship
mkdir -p "$out"
py=models/.venv/bin/python

cp "$weights" models/default/checkpoint.pth
$py models/export.py --checkpoint models/default/checkpoint.pth --name graft-cpu-census2 --out models/default \
  --max-iters "$max_iters" "${damping[@]}"
scripts/eval-model.sh models/default models/eval
[[ -f out/sgbm-kitti-object/.complete ]] || {
  $py models/tools/sgbm_reference.py --dataset "$kitti" --out out/sgbm-kitti-object
  touch out/sgbm-kitti-object/.complete
}
for lm in semi_global census off; do
  target/release/graftd eval --dataset "$kitti" --guidance ipbasic,none --points 300 --beams \
    --iters 0,8,16,32 --budget-ms 100 --threads 1 --local-match "$lm" \
    --reference sgbm_nearest=out/sgbm-kitti-object \
    --json "$out/kitti-$lm.json" --markdown "$out/kitti-$lm.md" > "$out/kitti-$lm.txt"
done
# The real-frame target holds per frame: each one alone (its own folder of links; the same points,
# drawn per frame name).
for id in $(ls "$kitti/image_2" | sed 's/\.png$//'); do
  one=out/kitti-frame-$id
  for d in calib image_2 image_3 velodyne; do
    mkdir -p "$one/$d"
    ln -sf "$(realpath "$kitti/$d")"/$id.* "$one/$d/"
  done
  for lm in semi_global census; do
    target/release/graftd eval --dataset "$one" --guidance ipbasic,none --points 300 --beams \
      --iters 0,8,16 --budget-ms 100 --threads 1 --local-match "$lm" \
      --reference sgbm_nearest=out/sgbm-kitti-object \
      --json "$out/kitti-frame-$id-$lm.json" --markdown "$out/kitti-frame-$id-$lm.md" > "$out/kitti-frame-$id-$lm.txt"
  done
done
scripts/local-match-sweep.sh models/default
echo "shipped $weights: models/eval/eval.md, $out/kitti-*.md, out/local-match/sweep.md"
