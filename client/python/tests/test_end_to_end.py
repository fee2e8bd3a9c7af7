"""A Python producer → a real graftd → a Python subscriber, over real shared memory."""

from __future__ import annotations

import subprocess
import time

import cv2
import numpy as np
import pytest

import graft_client as graft

from conftest import HEIGHT, REPO, WIDTH, graftd_bin, graftd_env, kitti_sample

FRAME = "000001"
ITERS = 2


def load_rgb(path) -> np.ndarray:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert bgr is not None, path
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def visible_points(points: np.ndarray, calib: graft.StereoCalibration, width: int, height: int,
                   n: int, seed: int = 0) -> np.ndarray:
    """n random points of the scan that land in the left image (in front of the camera)."""
    homogeneous = np.c_[points[:, :3].astype(np.float64), np.ones(len(points))]
    q = homogeneous @ calib.velo_to_left_image().T
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = q[:, 0] / q[:, 2], q[:, 1] / q[:, 2]
    visible = np.flatnonzero((q[:, 2] > 0.5) & (u >= 0) & (u < width) & (v >= 0) & (v < height))
    keep = np.random.default_rng(seed).choice(visible, size=min(n, len(visible)), replace=False)
    return np.ascontiguousarray(points[keep], dtype=np.float32)


def shm_mapping_of(address: int) -> str:
    """The file /proc/self/maps names for the mapping holding `address` ('' if anonymous)."""
    with open("/proc/self/maps") as maps:
        for line in maps:
            parts = line.split()
            lo, hi = (int(x, 16) for x in parts[0].split("-"))
            if lo <= address < hi:
                return parts[5] if len(parts) > 5 else ""
    return ""


@pytest.fixture(scope="module")
def kitti():
    root = kitti_sample()
    calib = graft.StereoCalibration.from_kitti_file(root / f"calib/{FRAME}.txt")
    left, right = load_rgb(root / f"image_2/{FRAME}.png"), load_rgb(root / f"image_3/{FRAME}.png")
    scan = np.fromfile(root / f"velodyne/{FRAME}.bin", dtype=np.float32).reshape(-1, 4)
    h, w = left.shape[:2]
    points = visible_points(scan, calib, w, h, 300)
    assert points.shape == (300, 4)
    return root, calib, left, right, points


def test_python_producer_and_subscriber_match_graftd_infer(kitti, domain, start_graftd, make_node):
    root, calib, left, right, points = kitti
    h, w = left.shape[:2]
    # The reference: `graftd infer` on the same frame, the same 300 points, the same settings.
    velodyne = domain.scratch / "points.bin"
    points.tofile(velodyne)
    raw = domain.scratch / "infer.raw"
    subprocess.run(
        [str(graftd_bin()), "infer", "--left", str(root / f"image_2/{FRAME}.png"),
         "--right", str(root / f"image_3/{FRAME}.png"), "--velodyne", str(velodyne),
         "--calib", str(root / f"calib/{FRAME}.txt"), "--points", "0", "--iters", str(ITERS),
         "--threads", "1", "--model", str(REPO / "models/golden"),
         "--out", str(domain.scratch / "infer.png"), "--raw-out", str(raw)],
        check=True, capture_output=True, env=graftd_env(), timeout=300)
    reference = np.fromfile(raw, dtype=np.float32).reshape(h, w)

    graftd = start_graftd(width=w, height=h, max_iters=ITERS, budget_ms=600_000.0)
    node = make_node(name="pytest-producer")
    results = graft.DisparitySubscriber(node)
    assert graft.CalibrationPublisher(node).publish(calib), "graftd did not confirm the calibration"
    cameras = graft.CameraPublisher(node, "left", max_size=(w, h)), graft.CameraPublisher(node, "right", max_size=(w, h))
    lidar = graft.LidarPublisher(node)
    stamp = graft.monotonic_ns()
    lidar.publish(7, stamp, points)
    cameras[0].publish(7, stamp, left)
    cameras[1].publish(7, stamp, right)

    result = results.wait(timeout=120)
    assert result is not None, graftd.log()
    with result as r:
        assert r.frame_id == 7 and (r.width, r.height) == (w, h)
        assert r.focal_px == np.float32(calib.focal_px)
        assert r.baseline_m == pytest.approx(calib.baseline_m, rel=1e-6)
        assert r.iterations == ITERS and graft.Status.MAX_ITERATIONS in r.status, r.status
        assert not r.status & (graft.Status.MISSING_LIDAR | graft.Status.MISSING_CALIBRATION), r.status
        assert r.guidance == graft.Guidance.IPBASIC and r.lidar_points_used > 0
        d = r.disparity
        assert d.shape == (h, w) and d.dtype == np.float32 and not d.flags.writeable
        np.testing.assert_allclose(d, reference, rtol=0, atol=1e-4)
        # No copy: the array's buffer is the sample, in a shared-memory segment of this domain.
        start, length = r.sample_address
        assert d.ctypes.data == start and d.nbytes == length
        segment = shm_mapping_of(d.ctypes.data)
        assert segment.startswith("/dev/shm/") and domain.prefix in segment, segment
        depth = r.depth
        valid = d > 0
        np.testing.assert_allclose(depth[valid], r.focal_px * r.baseline_m / d[valid], rtol=1e-6)
        assert (depth[~valid] == 0).all()
    with pytest.raises(graft.SampleReleased):
        result.disparity
    with pytest.raises(graft.SampleReleased):
        result.frame_id
    for port in (*cameras, lidar, results):
        port.close()


def small(kitti):
    """A WIDTH x HEIGHT crop of the frame, the projections shifted to match, and its points."""
    root, calib, left, right, points = kitti
    x0, y0 = 450, 130
    crop = np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1]], dtype=np.float64)
    cropped = graft.StereoCalibration(crop @ calib.p_left, crop @ calib.p_right, calib.r0_rect, calib.velo_to_cam)
    left = np.ascontiguousarray(left[y0:y0 + HEIGHT, x0:x0 + WIDTH])
    right = np.ascontiguousarray(right[y0:y0 + HEIGHT, x0:x0 + WIDTH])
    return cropped, left, right, visible_points(points, cropped, WIDTH, HEIGHT, 300)


def test_services_python_created_first_are_opened_by_a_later_graftd(kitti, domain, start_graftd, make_node):
    """Python opens every service before graftd exists (so with its own settings), and
    publishes the calibration; a graftd started afterwards opens them, gets the calibration
    from the publisher's history and answers frames."""
    cropped, left, right, pts = small(kitti)
    node = make_node()
    results = graft.DisparitySubscriber(node)
    calibration = graft.CalibrationPublisher(node)
    assert calibration.publish(cropped) is False  # nobody to confirm it yet
    lp = graft.LidarPublisher(node)
    cl, cr = graft.CameraPublisher(node, "left", (WIDTH, HEIGHT)), graft.CameraPublisher(node, "right", (WIDTH, HEIGHT))
    graftd = start_graftd(max_iters=1)
    calibration.update_connections()  # hands the history sample to the new subscriber
    assert calibration.wait_received(10), graftd.log()
    stamp = graft.monotonic_ns()
    lp.publish(1, stamp, pts)
    cl.publish(1, stamp, left)
    cr.publish(1, stamp, right)
    result = results.wait(timeout=60)
    assert result is not None, graftd.log()
    with result as r:
        assert r.frame_id == 1 and not r.status & graft.Status.MISSING_CALIBRATION, r.status
        assert r.focal_px == np.float32(cropped.focal_px) and r.lidar_points_used > 0
        # While this result is held, the next one cannot be taken (one borrow per subscriber):
        # what the 1,000-receive test below guards against.
        stamp = graft.monotonic_ns()
        lp.publish(2, stamp, pts)
        cl.publish(2, stamp, left)
        cr.publish(2, stamp, right)
        deadline = time.monotonic() + 60
        while not results._subscriber.has_samples() and time.monotonic() < deadline:
            time.sleep(0.01)
        with pytest.raises(graft.ReceiveError, match="release it first"):
            results.try_receive()
    with results.wait(timeout=10) as r:
        assert r.frame_id == 2


def test_a_model_with_a_confidence_sends_one_beside_the_disparity(kitti, domain, start_graftd, make_node):
    """The shipped model has a confidence.json: each result carries a second plane, P(|error|
    <= 1 px) per pixel, viewed in place; the golden model has none (None, nothing confident)."""
    cropped, left, right, pts = small(kitti)
    for model, has_confidence in (("models/default", True), ("models/golden", False)):
        node = make_node()
        results = graft.DisparitySubscriber(node)
        graftd = start_graftd(max_iters=2, model=model)
        assert graft.CalibrationPublisher(node).publish(cropped), graftd.log()
        lp = graft.LidarPublisher(node)
        cl, cr = graft.CameraPublisher(node, "left", (WIDTH, HEIGHT)), graft.CameraPublisher(node, "right", (WIDTH, HEIGHT))
        stamp = graft.monotonic_ns()
        lp.publish(1, stamp, pts)
        cl.publish(1, stamp, left)
        cr.publish(1, stamp, right)
        result = results.wait(timeout=120)
        assert result is not None, graftd.log()
        with result as r:
            d, c = r.disparity, r.confidence
            start, length = r.sample_address
            if not has_confidence:
                assert c is None and length == d.nbytes and not r.valid(0.5).any()
                continue
            assert c.shape == d.shape and c.dtype == np.float32 and not c.flags.writeable
            assert c.ctypes.data == start + d.nbytes and length == 2 * d.nbytes  # the second plane
            assert ((c >= 0) & (c <= 1)).all() and (c[~(d > 0)] == 0).all()
            assert 0.2 < c[d > 0].mean() < 0.99, c[d > 0].mean()
            sure = r.valid(min_confidence=0.9)
            assert sure.sum() < (d > 0).sum() and (c[sure] >= 0.9).all() and (d[sure] > 0).all()
            depth = r.depth_into(None, min_confidence=0.9)
            assert (depth[~sure] == 0).all() and (depth[sure] > 0).all()
        graftd.stop()
        for port in (lp, cl, cr, results):
            port.close()


def test_a_thousand_receives_release_every_sample(kitti, domain, start_graftd, make_node):
    """Ping-pong 1,000 small frames: each result is received and released; a leaked sample
    would fail the second receive with ExceedsMaxBorrows (a subscriber may hold one)."""
    cropped, left, right, pts = small(kitti)

    graftd = start_graftd(max_iters=1, budget_ms=2000.0)
    node = make_node()
    results = graft.DisparitySubscriber(node)
    graft.CalibrationPublisher(node).publish(cropped)
    lp = graft.LidarPublisher(node, typical_points=512)
    cl, cr = graft.CameraPublisher(node, "left", (WIDTH, HEIGHT)), graft.CameraPublisher(node, "right", (WIDTH, HEIGHT))
    received = 0
    for frame_id in range(1, 1001):
        stamp = graft.monotonic_ns()
        lp.publish(frame_id, stamp, pts)
        cl.publish(frame_id, stamp, left)
        with cr.loan(WIDTH, HEIGHT) as frame:  # the loan form: written in shared memory
            frame.pixels[:] = right
            frame.frame_id, frame.stamp_ns = frame_id, stamp
        result = results.wait(timeout=30)
        assert result is not None, f"no result for frame {frame_id}:\n{graftd.log()[-3000:]}"
        with result as r:
            assert r.frame_id == frame_id
            assert r.disparity.shape == (HEIGHT, WIDTH)
        received += 1
    assert received == 1000
    for port in (lp, cl, cr, results):
        port.close()
