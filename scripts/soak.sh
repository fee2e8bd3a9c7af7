#!/usr/bin/env bash
# The soak: graftd (release, the shipped model, 300 points, 100 ms budget) with the simulated
# rig at 10 Hz for MINUTES, once idle and once with a competing busy process on the other core.
# Each run samples graftd's RSS and the domain's shared-memory files every 10 s (the end-to-end
# bench's --sample-every-s) and passes when
#   - every frame sent came back as a result,
#   - graftd's RSS after the first 60 s (or the first fifth of a short run) moved <= 5 MB,
#   - the domain's files in /dev/shm and /tmp/iceoryx2 neither grew nor stayed behind,
#   - and no result was late (unless --allow-late: CI's short run reports them, and a 2-core
#     VM's scheduler can make one late in a few hundred frames under load).
# Writes out/soak/{idle,load}.{txt,json} and, unless --out says otherwise, docs/soak.md.
#   scripts/soak.sh MINUTES [--out FILE] [--allow-late] [--model DIR]
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
minutes=${1:?usage: scripts/soak.sh MINUTES [--out FILE] [--allow-late] [--model DIR]}
shift
report=docs/soak.md
allow_late=0
model=models/default
while [[ $# -gt 0 ]]; do
  case $1 in
    --out) report=$2; shift 2 ;;
    --allow-late) allow_late=1; shift ;;
    --model) model=$2; shift 2 ;;
    *) echo "soak.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
frames=$(python3 -c "print(max(50, round($minutes * 60 * 10)))")
warm_up=$(python3 -c "print(min(60.0, $minutes * 60 / 5))")
out=out/soak
mkdir -p "$out"
scripts/fetch-ort.sh >/dev/null
cargo build --release --locked -q -p graftd --bin graftd
machine="$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) vCPUs, $(grep -o -m1 -w avx512f /proc/cpuinfo || echo 'no AVX-512')"

failed=0
rows=()
for mode in idle load; do
  load_flag=()
  [[ $mode == load ]] && load_flag=(--load)
  cargo bench --locked -q --bench end_to_end -- --frames "$frames" --model "$model" \
    --sample-every-s 10 --warm-up-s "$warm_up" --json "$out/$mode.json" "${load_flag[@]}" | tee "$out/$mode.txt"
  verdict=$(python3 - "$out/$mode.json" "$allow_late" <<'PY'
import json, sys
r = json.load(open(sys.argv[1])); allow_late = sys.argv[2] == "1"
s = r["soak"]
checks = {
    "all frames received": r["frames_received"] == r["frames_sent"],
    "RSS flat (<= 5 MB)": s["rss_spread_mb"] is not None and s["rss_spread_mb"] <= 5.0,
    "no shm growth": s["shm_files_spread"] == 0 and s["shm_bytes_spread"] == 0 and s["left_behind"] == 0,
    "0 late": r["deadline_misses"] == 0 or allow_late,
}
failed = [k for k, ok in checks.items() if not ok]
print("|".join([
    f"{r['frames_received']}/{r['frames_sent']}",
    f"{r['deadline_misses']}",
    f"{r['latency_ms']['p50']:.1f} / {r['latency_ms']['p99']:.1f} / {r['latency_ms']['max']:.1f}",
    f"{r['iterations_median']}",
    f"{s['rss_spread_mb']:.2f}" if s["rss_spread_mb"] is not None else "-",
    f"{s['shm_files_spread']} / {s['shm_bytes_spread']} / {s['left_behind']}",
    "pass" if not failed else "FAIL: " + ", ".join(failed),
]))
PY
)
  rows+=("| $mode | ${verdict//|/ | } |")
  [[ $verdict == *FAIL* ]] && failed=1
done

{
  echo "# Soak"
  echo
  echo "Written by \`scripts/soak.sh $minutes\` on $(date -u +%Y-%m-%d): $machine. One run each, noisy;"
  echo "the raw output is in out/soak/. $frames frames at 10 Hz per run, model \`$model\`, 300 LiDAR"
  echo "points, 100 ms budget; RSS and shared-memory files sampled every 10 s, spreads after the first ${warm_up} s."
  echo
  echo "| run | results / sent | late | latency p50 / p99 / max ms | iterations median | RSS spread MB | shm files / bytes spread / left behind | verdict |"
  echo "|---|---|---|---|---|---|---|---|"
  printf '%s\n' "${rows[@]}"
} >"$report"
cat "$report"
exit $failed
