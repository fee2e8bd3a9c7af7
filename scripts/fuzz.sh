#!/usr/bin/env bash
# Coverage-guided fuzzing of every parser of untrusted input (tools/fuzz; cargo-fuzz with
# libFuzzer on the nightly toolchain): MINUTES of CPU time per target (default 10), an RSS
# limit of 1 GiB and a 10 s limit per input, so a hang or a memory balloon counts as a crash.
# Each target starts from its seeds (tools/fuzz/seeds/TARGET) and every input that ever
# failed (tools/fuzz/regressions/TARGET), which are replayed first; a new failure lands in
# tools/fuzz/artifacts/TARGET and fails the script. Prints one summary line per target.
#   scripts/fuzz.sh [MINUTES] [TARGET...]
# FUZZ_SEED=N fixes libFuzzer's random seed (-seed=N), so that a run can be repeated.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root/tools/fuzz"
minutes=${1:-10}
shift || true
command -v cargo-fuzz >/dev/null || cargo install --locked cargo-fuzz@0.13.2
targets=("$@")
[[ ${#targets[@]} -gt 0 ]] || targets=(bag_file ros_messages wire_headers kitti_calibration graftd_config)
seconds=$(python3 -c "print(max(1, int(float('$minutes') * 60)))")
seed=()
[[ -z ${FUZZ_SEED:-} ]] || seed=("-seed=$FUZZ_SEED")
fuzz() { cargo +nightly fuzz "$1" -O --fuzz-dir . "${@:2}"; }
fuzz build
status=0
for t in "${targets[@]}"; do
  mkdir -p "corpus/$t" "seeds/$t" "regressions/$t"
  log=$(mktemp)
  # Regressions first: each must pass on its own.
  if compgen -G "regressions/$t/*" >/dev/null; then
    fuzz run "$t" regressions/$t/* -- -rss_limit_mb=1024 -timeout=10 >"$log" 2>&1 ||
      { echo "fuzz $t: a regression input fails again"; tail -20 "$log"; status=1; continue; }
  fi
  if fuzz run "$t" "corpus/$t" "seeds/$t" -- -max_total_time="$seconds" "${seed[@]}" \
      -rss_limit_mb=1024 -timeout=10 -print_final_stats=1 >"$log" 2>&1; then
    runs=$(grep -m1 -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo "?")
    peak=$(grep -m1 -o 'stat::peak_rss_mb: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo "?")
    echo "fuzz $t: ${seconds} s, $runs inputs, 0 crashes, 0 hangs, peak RSS $peak MB, corpus $(ls "corpus/$t" | wc -l)"
  else
    echo "fuzz $t: FAILED (input in tools/fuzz/artifacts/$t; copy it to tools/fuzz/regressions/$t once fixed)"
    grep -E "ERROR|panicked|SUMMARY|Test unit written" "$log" | head -10
    status=1
  fi
  rm -f "$log"
done
exit $status
