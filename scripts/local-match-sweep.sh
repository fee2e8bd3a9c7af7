#!/usr/bin/env bash
# The full-resolution local match (engine::local_match): off, its two methods with and
# without the LiDAR check, and the census method's settings, on the two shared KITTI frames (300 LiDAR points in, the rest of the scan as truth) and
# the first 12 held-out sim frames (seed 90210), IP-Basic 300, t = 8. Prints one Markdown table
# (also written to out/local-match/sweep.md); the model card's local-match table comes from it.
#   scripts/local-match-sweep.sh [MODEL_DIR]
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
model=${1:-models/default}
sim=out/heldout-seed90210
kitti=../shared/data/kitti-object-sample
out=out/local-match
mkdir -p "$out"
scripts/fetch-ort.sh
cargo build --release --locked -q -p graft-sim -p graftd
if [[ ! -f "$sim/.complete" ]]; then
  target/release/graft-sim --out "$sim" --frames 30 --seed 90210 \
    --guidance uniform:300,uniform:1000,uniform:3000,beams:4,beams:8,beams:16
  touch "$sim/.complete"
fi
# The Bad1, Bad2, EPE and depth MAE columns of graftd eval's one ipbasic row.
row() {
  local dataset=$1; shift
  local args=(--dataset "$dataset" --model "$model" --iters 8 --threads 1 --guidance ipbasic_300)
  if [[ $dataset == "$sim" ]]; then args+=(--format sim --frames 12); else args+=(--points 300 --beams); fi
  target/release/graftd eval "${args[@]}" "$@" 2>/dev/null | grep -E '^\| ipbasic' | awk -F'|' '{printf "%s | %s | %s | %s", $4, $5, $7, $8}'
}
{
  echo "| local match | sim Bad1 % | sim Bad2 % | sim EPE px | sim depth MAE mm | KITTI Bad1 % | KITTI Bad2 % | KITTI EPE px | KITTI depth MAE mm |"
  echo "|---|---:|---:|---:|---:|---:|---:|---:|---:|"
  while read -r name flags; do
    # shellcheck disable=SC2086
    echo "| $name | $(row "$sim" $flags) | $(row "$kitti" $flags) |"
  done <<'SETTINGS'
off --local-match off
semi_global+lidar-check(default) --local-match semi_global
semi_global,no-check --local-match semi_global --arbitration off
census+lidar-check --local-match census
census,no-check(r3,a9,t10) --local-match census --arbitration off
census,no-check,no-texture-gate --local-match census --arbitration off --local-match-min-texture 0
census,no-check,radius-5 --local-match census --arbitration off --local-match-radius 5
SETTINGS
} | tee "$out/sweep.md"
