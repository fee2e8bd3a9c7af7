#!/usr/bin/env bash
# Issue 36's real-frame evaluation: a model on each shared KITTI frame alone, at the 100 ms
# budget as graftd runs it and at t = 8 (which does not depend on the machine's speed: on a slow
# one the budget row may run no network at all) (IP-Basic pre-fill of 300 random visible LiDAR points, the
# semi-global match and its LiDAR check, one intra-op thread), for several draws of the 300
# points (--seed 0..4): the mean and spread per frame, so that one lucky draw cannot decide.
#   models/default-recipe/eval_real.sh [MODEL_DIR (models/default)] [OUT_DIR (out/real/<model>)] [SEEDS (0 1 2 3 4)]
# Writes OUT_DIR/frame-<id>-seed<S>.json (graftd eval's reports) and OUT_DIR/summary.md.
# Timing-dependent (the budget): run it with the cores quiet.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
cd "$root"
model=${1:-models/default}
out=${2:-out/real/$(basename "$model")}
seeds=(${3:-0 1 2 3 4})
kitti=../shared/data/kitti-object-sample
mkdir -p "$out"
scripts/fetch-ort.sh
cargo build --release --locked -q -p graftd
for id in $(ls "$kitti/image_2" | sed 's/\.png$//'); do
  one=out/kitti-frame-$id  # a folder of links to one frame (ship_default.sh makes the same)
  for d in calib image_2 image_3 velodyne; do
    mkdir -p "$one/$d"
    ln -sf "$(realpath "$kitti/$d")"/$id.* "$one/$d/"
  done
  for s in "${seeds[@]}"; do
    target/release/graftd eval --dataset "$one" --model "$model" --guidance ipbasic --points 300 \
      --iters 8 --budget-ms 100 --threads 1 --local-match semi_global --seed "$s" \
      --json "$out/frame-$id-seed$s.json" > /dev/null
  done
done
models/.venv/bin/python - "$out" <<'PY'
import json, pathlib, statistics as st, sys
out = pathlib.Path(sys.argv[1])
rows = {}
for f in sorted(out.glob("frame-*-seed*.json")):
    frame = f.stem.split("-")[1]
    for rec in json.loads(f.read_text())["records"]:
        if rec.get("reference") or rec["guidance"] != "ipbasic":
            continue
        run = "100 ms budget" if rec["budget_ms"] else f"t = {rec['iters']}"
        rows.setdefault((frame, run), []).append((rec["all"], rec["mean_iterations"]))
lines = [f"Model `{json.loads(next(out.glob('*.json')).read_text())['model']}`, 100 ms budget, seeds of the 300 points: "
         f"{len(next(iter(rows.values())))} per frame (mean ± sample standard deviation).", "",
         "| frame | run | Bad1 % | Bad2 % | EPE px | depth MAE mm | iterations |", "|---|---|---:|---:|---:|---:|---:|"]
def cell(xs, fmt):
    return f"{st.mean(xs):{fmt}} ± {st.stdev(xs):{fmt}}" if len(xs) > 1 else f"{xs[0]:{fmt}}"
for (frame, run), rs in sorted(rows.items()):
    m = [r[0] for r in rs]
    lines.append(f"| {frame} | {run} | {cell([x['bad1'] for x in m], '.2f')} | {cell([x['bad2'] for x in m], '.2f')} | "
                 f"{cell([x['epe'] for x in m], '.3f')} | {cell([x['mae_mm'] for x in m], '.0f')} | "
                 f"{cell([r[1] for r in rs], '.1f')} |")
(out / "summary.md").write_text("\n".join(lines) + "\n")
print("\n".join(lines))
PY
