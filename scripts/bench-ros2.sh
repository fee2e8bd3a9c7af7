#!/usr/bin/env bash
# graft-ros2's own cost on a KITTI-size stream (issue 31): an independent ROS 2 peer (Python
# Cyclone DDS) publishes the shared KITTI frame 000001 (1242x375, its full scan) at 10 Hz
# with fresh stamps; graft-ros2 and a release graftd (the default model, 100 ms budget)
# answer. Reported: ROS message in to ROS message out, that minus graftd's own total time
# (what the node, its iceoryx2 hops and DDS add), that minus the node's iceoryx2 round trip
# (DDS and the node's conversions alone), p50 and p99; the node's CPU per frame. Runs in a
# private network namespace (needs root), like the tests. Timings are noisy: read them on an
# idle machine and say which.
#   scripts/bench-ros2.sh [FRAMES (300)] [HZ (10)]
# GRAFT_BENCH_NET_SETUP: a command run inside the namespace first (e.g. sysctl socket buffers).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
frames=${1:-300}
hz=${2:-10}
scripts/fetch-ort.sh
models/setup-venv.sh
cargo build --release --locked -q -p graftd -p graft-ros2
out=out/bench-ros2
mkdir -p "$out"
export CYCLONEDDS_URI='<CycloneDDS><Domain><General><Interfaces><NetworkInterface name="lo"/></Interfaces></General></Domain></CycloneDDS>'
GRAFT_PEER_BENCH_HZ=$hz unshare --net sh -c "ip link set lo up && ip link set lo multicast on && ${GRAFT_BENCH_NET_SETUP:-true} && exec \"\$@\"" sh \
  models/.venv/bin/python service/ros2/tests/py/ros2_peer.py ../shared/data/kitti-object-sample "$out/peer" "$frames" -- \
  target/release/graft-ros2 --graftd target/release/graftd --config examples/graftd.toml >"$out/bench.json"
models/.venv/bin/python - "$out/bench.json" <<'PY'
import json, sys
import numpy as np
b = json.load(open(sys.argv[1]))
e2e, graftd, trip = (np.array(b[k]) for k in ("ros_in_to_out_ms", "graftd_total_ms", "node_round_trip_ms"))
cpu = open("/proc/cpuinfo").read().split("model name")[1].split("\n")[0].strip(" :\t")
print(f"graft-ros2 bench: {b['results']}/{b['frames']} results, frame {b['frame']} {b['width']}x{b['height']}, "
      f"{b['points']} points, {b['hz']} Hz; {cpu}, {len(open('/proc/cpuinfo').read().split('processor')) - 1} CPUs")
print("| ms | p50 | p99 |\n|---|---:|---:|")
for label, v in (("ROS message in to ROS message out", e2e), ("graftd's own total (Status.total_us)", graftd),
                 ("added by the node, iceoryx2 and DDS (in-to-out minus graftd's total)", e2e - graftd),
                 ("added by DDS and the node's conversions (in-to-out minus the node's iceoryx2 round trip)", e2e - trip)):
    print(f"| {label} | {np.percentile(v, 50):.1f} | {np.percentile(v, 99):.1f} |")
print(f"node CPU per frame: {1e3 * b['node_cpu_s'] / max(b['frames'], 1):.1f} ms; iterations median {int(np.median(b['iterations']))}")
PY
