"""Mixed peers through a real graftd: a Rust producer (examples/producer.rs) with a Python
subscriber, and a Python producer with the Rust consumer (examples/consumer.rs)."""

import subprocess

import numpy as np

import graft_client as graft

from conftest import REPO, example_bin, graftd_bin, graftd_env, kitti_sample

FRAME = "000001"
STRIDE = 400  # the producer's default --point-stride: every 400th point of the scan
ITERS = 2


def test_rust_producer_to_python_subscriber(domain, start_graftd, make_node):
    root = kitti_sample()
    # The reference: graftd infer on the very points the producer sends.
    scan = np.fromfile(root / f"velodyne/{FRAME}.bin", dtype=np.float32).reshape(-1, 4)
    velodyne = domain.scratch / "stride.bin"
    np.ascontiguousarray(scan[::STRIDE]).tofile(velodyne)
    raw = domain.scratch / "infer.raw"
    subprocess.run(
        [str(graftd_bin()), "infer", "--left", str(root / f"image_2/{FRAME}.png"),
         "--right", str(root / f"image_3/{FRAME}.png"), "--velodyne", str(velodyne),
         "--calib", str(root / f"calib/{FRAME}.txt"), "--points", "0", "--iters", str(ITERS),
         "--threads", "1", "--model", str(REPO / "models/golden"),
         "--out", str(domain.scratch / "infer.png"), "--raw-out", str(raw)],
        check=True, capture_output=True, env=graftd_env(), timeout=300)

    graftd = start_graftd(width=1242, height=375, max_iters=ITERS, budget_ms=600_000.0)
    results = graft.DisparitySubscriber(make_node())
    producer = subprocess.Popen(
        [str(example_bin("producer")), "--kitti", str(root), "--frame", FRAME, "--frames", "40",
         "--rate-hz", "2", "--point-stride", str(STRIDE), "--shm-prefix", domain.prefix],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=graftd_env())
    try:
        frames = []
        while len(frames) < 3:
            result = results.wait(timeout=60)
            assert result is not None, graftd.log()
            with result as r:
                assert r.focal_px == np.float32(721.5377) and abs(r.baseline_m - 0.5327) < 1e-3
                assert not r.status & (graft.Status.MISSING_CALIBRATION | graft.Status.MISSING_LIDAR), r.status
                d = r.disparity
                if r.frame_id == 1:  # the first frame: graftd's state is as fresh as infer's
                    reference = np.fromfile(raw, dtype=np.float32).reshape(d.shape)
                    np.testing.assert_allclose(d, reference, rtol=0, atol=1e-4)
                median = float(np.median(r.depth[d > 0]))
                assert 3.0 < median < 60.0, f"median depth {median} m on a street scene"
                frames.append(r.frame_id)
        assert frames[0] == 1, frames
    finally:
        producer.kill()
        producer.wait()


def test_python_producer_to_rust_subscriber(domain, start_graftd, make_node):
    """README's Python producer's calls (numpy frames of a real KITTI frame, its calibration
    file) → a real graftd → the Rust consumer (examples/consumer.rs): calibrated, guided,
    street-scene depth."""
    import time

    import cv2

    root = kitti_sample()
    start_graftd(width=1242, height=375, max_iters=ITERS, budget_ms=600_000.0)
    consumer = subprocess.Popen(
        [str(example_bin("consumer")), "--frames", "2", "--timeout-s", "120", "--shm-prefix", domain.prefix],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=graftd_env(), text=True)
    node = make_node()
    assert graft.CalibrationPublisher(node).publish(str(root / f"calib/{FRAME}.txt")), "graftd answers"
    left = graft.CameraPublisher(node, "left", max_size=(1242, 375))
    right = graft.CameraPublisher(node, "right", max_size=(1242, 375))
    lidar = graft.LidarPublisher(node)
    rgb = lambda p: cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB)
    images = rgb(root / f"image_2/{FRAME}.png"), rgb(root / f"image_3/{FRAME}.png")
    scan = np.fromfile(root / f"velodyne/{FRAME}.bin", np.float32).reshape(-1, 4)
    try:
        frame_id = 0
        while consumer.poll() is None and frame_id < 400:
            stamp = graft.monotonic_ns()
            lidar.publish(frame_id, stamp, scan)
            left.publish(frame_id, stamp, images[0])
            right.publish(frame_id, stamp, images[1])
            frame_id += 1
            time.sleep(0.5)
        out, _ = consumer.communicate(timeout=60)
    finally:
        if consumer.poll() is None:
            consumer.kill()
            consumer.wait()
    assert consumer.returncode == 0, out
    lines = [line for line in out.splitlines() if line.startswith("frame ")]
    assert len(lines) == 2, out
    for line in lines:
        assert "f 721.5 px, T 0.533 m" in line, line
        assert "missing_calibration" not in line and "missing_lidar" not in line, line
        median = float(line.split("median depth ")[1].split(" ")[0])
        assert 3.0 < median < 60.0, line
