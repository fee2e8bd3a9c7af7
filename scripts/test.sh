#!/usr/bin/env bash
# The one test command (README): all set-up on a fresh machine, then every check graft has.
# Runs from any directory; CI calls exactly this (.ci/run).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"

step() { printf '\n==> %s\n' "$*"; }

step "provision ONNX Runtime (PyPI wheel, pinned sha256)"
scripts/fetch-ort.sh
step "provision the Python venv for models/ (pinned, installed once)"
models/setup-venv.sh

step "format"
cargo fmt --all -- --check
step "lint"
cargo clippy --workspace --all-targets --locked -- -D warnings
step "Rust tests (unit, integration, multi-process, doc)"
cargo test --workspace --locked
step "Python tests (models/)"
models/.venv/bin/python -m pytest -q models
step "Python client (client/python): pip install into the venv, tests against a real graftd"
cargo build --locked -p graftd --bin graftd
models/.venv/bin/python -m pip install --quiet ./client/python
models/.venv/bin/python -m pytest -q client/python/tests
step "fuzzing, smoke run (each target 30 s from its seeds and past failures; nightly, cargo-fuzz)"
scripts/fuzz.sh 0.5
step "micro benches, smoke run (2 samples each; timings are reported, not judged)"
cargo bench --locked --bench micro -- --sample-count 2 --sample-size 1
step "end-to-end bench, smoke run (release graftd, 20 frames; timings are reported, not judged)"
cargo build --release --locked -p graftd --bin graftd
cargo bench --locked --bench end_to_end -- --frames 20 --model models/golden
step "soak, short run (1 minute idle + 1 with a busy core: every frame back, RSS flat, no shared-memory growth; late results reported, not judged)"
scripts/soak.sh 1 --allow-late --out out/soak/ci.md
