"""The checks graft_client applies before sending (the Rust client's), as exceptions that say
what was wrong; no graftd needed except where named."""

import ctypes

import iceoryx2 as iox2
import numpy as np
import pytest

import graft_client as graft
from graft_client import wire

from conftest import kitti_sample


def test_images_graftd_would_reject_are_refused_before_sending(make_node):
    node = make_node()
    cam = graft.CameraPublisher(node, "left", max_size=(64, 32))
    with pytest.raises(graft.InvalidFrame, match="dtype is float32, expected uint8"):
        cam.publish(1, 0, np.zeros((32, 64, 3), np.float32))
    with pytest.raises(graft.InvalidFrame, match=r"shape is \(32, 64, 4\)"):
        cam.publish(1, 0, np.zeros((32, 64, 4), np.uint8))
    with pytest.raises(graft.InvalidFrame, match="empty image 0x32"):
        cam.publish(1, 0, np.zeros((32, 0, 3), np.uint8))
    with pytest.raises(graft.FrameTooLarge, match="larger than this publisher's 64x32"):
        cam.publish(1, 0, np.zeros((33, 64, 3), np.uint8))
    with pytest.raises(graft.FrameTooLarge, match="exceeds the limit 2048x1024"):
        cam.publish(1, 0, np.zeros((8, 2049), np.uint8))
    with pytest.raises(graft.InvalidFrame, match="MONO8 needs 1 channel"):
        cam.publish(1, 0, np.zeros((32, 64, 3), np.uint8), encoding="mono8")
    with pytest.raises(graft.InvalidFrame, match="unknown pixel encoding `yuv`"):
        cam.publish(1, 0, np.zeros((32, 64, 3), np.uint8), encoding="yuv")
    with pytest.raises(graft.InvalidFrame, match="unknown camera `middle`"):
        graft.CameraPublisher(node, "middle")
    # Errors are ValueErrors too, and all GraftErrors.
    with pytest.raises(ValueError):
        cam.publish(1, 0, np.zeros((32, 64, 3), np.int16))
    # A good frame, mono and colour, goes (nobody listens: that is not an error).
    cam.publish(1, 0, np.zeros((32, 64), np.uint8))
    cam.publish(2, 0, np.zeros((32, 64, 3), np.uint8), encoding="bgr8")


def test_scans_over_the_limit_or_of_the_wrong_shape_are_refused(make_node):
    lidar = graft.LidarPublisher(make_node(), typical_points=16)
    with pytest.raises(graft.InvalidScan, match=r"shape is \(10, 3\), expected Nx4"):
        lidar.publish(1, 0, np.zeros((10, 3), np.float32))
    with pytest.raises(graft.InvalidScan, match="dtype is float64, expected float32"):
        lidar.publish(1, 0, np.zeros((10, 4)))
    with pytest.raises(graft.ScanTooLarge, match="262145 points exceeds the limit of 262144"):
        lidar.publish(1, 0, np.zeros((262_145, 4), np.float32))
    lidar.publish(1, 0, np.zeros((0, 4), np.float32))  # an empty scan is valid
    lidar.publish(2, 0, np.ones((100, 4), np.float32))  # grows past typical_points


def test_calibrations_that_are_no_stereo_rig_are_refused(make_node):
    good = graft.StereoCalibration.from_kitti_file(kitti_sample() / "calib/000001.txt")
    assert good.focal_px == 721.5377 and good.baseline_m == pytest.approx(0.5327, abs=1e-3)
    with pytest.raises(graft.InvalidCalibration, match="missing entry `P3`"):
        graft.StereoCalibration.from_kitti_str("P2: " + " ".join(["1"] * 12))
    with pytest.raises(graft.InvalidCalibration, match="`x` is not a number"):
        graft.StereoCalibration.from_kitti_str("P2: 1 x")
    with pytest.raises(graft.InvalidCalibration, match="cannot read"):
        graft.StereoCalibration.from_kitti_file("/nonexistent/calib.txt")
    tilted = graft.StereoCalibration(good.p_left.copy(), good.p_right, good.r0_rect, good.velo_to_cam)
    tilted.p_left[2, 0] = 0.2
    swapped = graft.StereoCalibration(good.p_right, good.p_left, good.r0_rect, good.velo_to_cam)
    publisher = graft.CalibrationPublisher(make_node())
    with pytest.raises(graft.InvalidCalibration, match="third row"):
        publisher.publish(tilted)
    with pytest.raises(graft.InvalidCalibration, match="baseline must be positive"):
        publisher.publish(swapped)
    with pytest.raises(graft.InvalidCalibration, match=r"expected 3x4"):
        graft.StereoCalibration(np.eye(3), good.p_right, good.r0_rect, good.velo_to_cam)
    # From numpy matrices; without a subscriber nobody confirms it (False), which is no error.
    assert publisher.publish(graft.StereoCalibration(good.p_left, good.p_right, good.r0_rect, good.velo_to_cam)) is False
    assert list(good.to_wire().p_left)[3] == good.p_left[0, 3], "row-major on the wire"


def test_a_service_of_another_schema_is_a_schema_mismatch(make_node):
    class OtherHeader(ctypes.Structure):
        _fields_ = [("frame_id", ctypes.c_uint64)]

        @classmethod
        def type_name(cls):
            return "graft.CameraFrameHeader.v2"

    node = make_node()
    other = (node.iceoryx2.service_builder(iox2.ServiceName.new("graft/camera/left"))
             .publish_subscribe(iox2.Slice[ctypes.c_uint8]).user_header(OtherHeader)
             .max_publishers(2).max_subscribers(3).subscriber_max_buffer_size(2)
             .subscriber_max_borrowed_samples(3).history_size(0).enable_safe_overflow(True).create())
    with pytest.raises(graft.SchemaMismatch, match=f"graft.CameraFrameHeader.v{graft.wire.SCHEMA_VERSION}") as e:
        graft.CameraPublisher(node, "left")
    assert isinstance(e.value, graft.ConnectError) and e.value.service == "graft/camera/left"
    del other


def test_waiting_without_graftd_says_so(make_node):
    results = graft.DisparitySubscriber(make_node())
    assert not results.graftd_connected()
    with pytest.raises(graft.NoGraftd, match="no graftd publishes on `graft/disparity`"):
        results.wait(timeout=0.05)
    assert results.try_receive() is None


def test_a_loaned_frame_is_sent_once_and_discarded_on_error(make_node):
    cam = graft.CameraPublisher(make_node(), "right", max_size=(64, 32))
    frame = cam.loan(64, 32, "mono8")
    assert frame.pixels.shape == (32, 64) and (frame.pixels == 0).all()
    frame.frame_id = 5
    frame.send()
    with pytest.raises(graft.SampleReleased):
        frame.send()
    with pytest.raises(RuntimeError, match="boom"):
        with cam.loan(64, 32) as frame:
            assert frame.pixels.shape == (32, 64, 3)
            raise RuntimeError("boom")
    assert frame.pixels is None  # discarded, not sent
    with pytest.raises(graft.FrameTooLarge):
        cam.loan(65, 32)
    # Two loans at once are the publisher's limit (max_loaned_samples 2), as in Rust.
    a, b = cam.loan(8, 8), cam.loan(8, 8)
    with pytest.raises(graft.PublishError, match="cannot loan"):
        cam.loan(8, 8)
    a.discard()
    b.discard()


def test_status_and_guidance_are_named():
    assert graft.Status(0b1001).names == ["deadline_reached", "missing_lidar"]
    assert graft.Guidance(2) is graft.Guidance.IPBASIC
    assert wire.PixelEncoding.MONO8.bytes_per_pixel == 1
