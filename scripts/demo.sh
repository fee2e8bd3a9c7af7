#!/usr/bin/env bash
# The README's demo command: all set-up on a fresh machine, then graftd end to end —
# graftd, a simulated camera + LiDAR rig publishing graft-sim frames at 10 Hz over iceoryx2,
# and a subscriber printing per frame: iterations, end-to-end latency, whether the deadline
# held and the error against the simulator's ground truth. Exits by itself.
# Extra arguments go to graft-demo (e.g. --frames 100 --budget-ms 50 --points 1000).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
scripts/fetch-ort.sh
cargo build --release --locked -p graftd --bin graftd
cargo build --release --locked -p graft-rig --bin graft-demo

model=models/default
if [[ ! -f $model/model.json ]]; then
  echo "note: $model has no trained model yet; running with the golden test model (random weights):"
  echo "      the pipeline and its timings are real, the disparity is not."
  model=models/golden
fi
exec target/release/graft-demo --model "$model" "$@"
