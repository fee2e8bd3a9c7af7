"""The Python receive path's cost per KITTI-size result: try_receive (the sample, its header
decoded) + the numpy view of the disparity + release, timed around exactly those calls, for
results a real graftd publishes while a producer feeds it a KITTI frame at 10 Hz.

usage: receive.py GRAFTD MODEL_DIR KITTI_DIR [RESULTS (200)]
Prints one line: p50 and p99 in microseconds. Timings are noisy; run on an idle machine.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time

import numpy as np

import graft_client as graft

PRODUCER = textwrap.dedent("""
    import sys, time, cv2, numpy as np, graft_client as graft
    node = graft.Node()
    graft.CalibrationPublisher(node).publish("calib/000001.txt")
    left, right = (graft.CameraPublisher(node, s, max_size=(1242, 375)) for s in ("left", "right"))
    lidar = graft.LidarPublisher(node)
    rgb = lambda p: cv2.cvtColor(cv2.imread(p), cv2.COLOR_BGR2RGB)
    l, r = rgb("image_2/000001.png"), rgb("image_3/000001.png")
    scan = np.fromfile("velodyne/000001.bin", np.float32).reshape(-1, 4)
    try:
        for i in range(int(sys.argv[1])):
            stamp = graft.monotonic_ns()
            lidar.publish(i, stamp, scan); left.publish(i, stamp, l); right.publish(i, stamp, r)
            time.sleep(0.1)
    except KeyboardInterrupt:  # the benchmark has its results
        pass
""")


def main():
    graftd, model, kitti = sys.argv[1], sys.argv[2], sys.argv[3]
    wanted = int(sys.argv[4]) if len(sys.argv) > 4 else 200
    prefix = f"graftbench_{os.getpid()}_"
    os.environ["GRAFT_SHM_PREFIX"] = prefix
    work = tempfile.mkdtemp(prefix="graft-py-bench-")
    config = os.path.join(work, "graftd.toml")
    with open(config, "w") as f:
        f.write(f'[service]\nshm_prefix = "{prefix}"\n\n[engine]\nmodel_dir = "{model}"\n'
                f"warm_up_size = [1242, 375]\n")
    log = open(os.path.join(work, "graftd.log"), "wb")
    daemon = subprocess.Popen([graftd, "run", "--config", config], stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 120
        while b"graftd ready" not in open(log.name, "rb").read():
            if daemon.poll() is not None or time.monotonic() > deadline:
                sys.exit(f"graftd did not start:\n{open(log.name).read()}")
            time.sleep(0.1)
        node = graft.Node()
        results = graft.DisparitySubscriber(node)
        producer = subprocess.Popen([sys.executable, "-c", PRODUCER, str(wanted * 2 + 50)], cwd=kitti)
        times_ns = []
        deadline = time.monotonic() + wanted * 0.5 + 60
        while len(times_ns) < wanted and time.monotonic() < deadline:
            t0 = time.perf_counter_ns()
            result = results.try_receive()
            if result is None:
                time.sleep(0.001)
                continue
            disparity = result.disparity
            touched = float(disparity[0, 0])  # the view is usable
            result.release()
            times_ns.append(time.perf_counter_ns() - t0)
            del touched
        producer.send_signal(signal.SIGINT)
        producer.wait(30)
        results.close()
        node.close()
        if len(times_ns) < wanted:
            sys.exit(f"only {len(times_ns)} of {wanted} results arrived")
        us = np.array(times_ns) / 1e3
        print(f"python receive + numpy view + release, 1242x375 f32 results: "
              f"p50 {np.percentile(us, 50):.1f} us, p99 {np.percentile(us, 99):.1f} us over {len(us)} results")
    finally:
        daemon.send_signal(signal.SIGINT)
        daemon.wait(30)
        for folder in ("/dev/shm", "/tmp/iceoryx2"):  # the domain's management segment
            for name in os.listdir(folder) if os.path.isdir(folder) else []:
                if name.startswith(prefix):
                    os.unlink(os.path.join(folder, name))


if __name__ == "__main__":
    main()
