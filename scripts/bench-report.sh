#!/usr/bin/env bash
# Every latency figure graft reports, in one run (about 12 minutes; run it on an otherwise
# idle machine, and read the numbers as noisy), written into docs/performance.md:
#   1. micro benches of each hot-path stage (divan);
#   2. per-stage cost of one KITTI frame (real sample 000001, 300 points, 8 iterations,
#      30 repeats) with the IP-Basic and the neural pre-fill;
#   3. the Python client's receive path (try_receive + numpy view + release), p50 and p99;
#   4. the end-to-end bench, 1,000 frames at 10 Hz, idle and with a competing busy process,
#      each also with one pixel thread (`engine.pixel_threads = 1`, side by side with the
#      default 2), and the full model (early + late fusion) idle;
#   5. where it can start (root, for SCHED_FIFO), the end-to-end bench idle and with the busy
#      process on an emulated slower machine (`--slow-cpu 0.5`: half of each core's time left;
#      about a 2-vCPU Xeon VM whose encoder took ~30 ms), and the KITTI budget run at 100 ms
#      there.
# Writes out/report/*.txt and *.json (raw), then docs/performance.md from them.
#   scripts/bench-report.sh [FRAMES (1000)]
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
frames=${1:-1000}
out=out/report
rm -rf "$out"   # a report is one run: nothing of an earlier one mixes in
mkdir -p "$out"
scripts/fetch-ort.sh
cargo build --release --locked -q -p graftd --bin graftd
cargo build --release --locked -q -p graft-rig --bin graft-slow-cpu
cargo bench --locked --no-run -q 2>/dev/null

{ uname -m; grep -m1 "model name" /proc/cpuinfo; nproc; date -u; uptime; } >"$out/machine.txt"
cargo bench --locked -q --bench micro 2>/dev/null | tee "$out/micro.txt"

kitti=../shared/data/kitti-object-sample
stages() { # NAME MODEL GUIDANCE
  target/release/graftd infer --left $kitti/image_2/000001.png --right $kitti/image_3/000001.png \
    --velodyne $kitti/velodyne/000001.bin --calib $kitti/calib/000001.txt --points 300 \
    --model "$2" --guidance "$3" --iters 8 --repeat 30 --out "$out/infer-$1.png" 2>/dev/null |
    tee "$out/stages-$1.txt"
}
stages late-ipbasic models/default ipbasic
[[ -f models/prefill/prefill.json ]] && stages late-neural models/default neural
[[ -f models/full/model.json ]] && stages full models/full neural

# The Python client's receive path (client/python), against the release graftd.
models/setup-venv.sh >/dev/null
models/.venv/bin/python -m pip install --quiet ./client/python
models/.venv/bin/python client/python/bench/receive.py target/release/graftd "$root/models/default" \
  "$root/$kitti" 200 | tee "$out/python-receive.txt"

one_thread=$out/one-pixel-thread.toml
printf '[engine]\npixel_threads = 1\n' >"$one_thread"
e2e() { # NAME ARGS...
  local name=$1
  shift
  cargo bench --locked -q --bench end_to_end -- --frames "$frames" "$@" --json "$out/e2e-$name.json" | tee "$out/e2e-$name.txt"
}
e2e idle
e2e idle-1-pixel-thread --graftd-config "$one_thread"
e2e load --load
e2e load-1-pixel-thread --load --graftd-config "$one_thread"
if [[ -f models/full/model.json ]]; then
  cargo bench --locked -q --bench end_to_end -- --frames "$frames" --model models/full --guidance neural \
    --json "$out/e2e-full-idle.json" | tee "$out/e2e-full-idle.txt"
fi

slow=0.5
if target/release/graft-slow-cpu --share-left $slow -- true 2>/dev/null; then
  e2e slow-idle --slow-cpu $slow
  e2e slow-load --slow-cpu $slow --load
  target/release/graft-slow-cpu --share-left $slow -- target/release/graftd eval --dataset $kitti \
    --guidance ipbasic,none --points 300 --beams --iters 0 --budget-ms 100 --threads 2 \
    --json "$out/kitti-slow.json" 2>/dev/null | tee "$out/kitti-slow.txt"
else
  echo "bench-report: no emulated slower machine (graft-slow-cpu needs root or CAP_SYS_NICE)" | tee "$out/slow-skipped.txt"
fi

python3 scripts/write-performance.py "$out" docs/performance.md
