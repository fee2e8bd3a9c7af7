"""graft_client: publish camera frames, LiDAR scans and the calibration to graftd from
numpy, and read its disparity results as zero-copy numpy views of shared memory.

    import graft_client as graft

    node = graft.Node(prefix="graft")
    graft.CalibrationPublisher(node).publish("calib/000001.txt")
    left, right = graft.CameraPublisher(node, "left"), graft.CameraPublisher(node, "right")
    lidar = graft.LidarPublisher(node)
    stamp = graft.monotonic_ns()
    left.publish(1, stamp, left_rgb)          # HxWx3 uint8
    right.publish(1, stamp, right_rgb)
    lidar.publish(1, stamp, points)           # Nx4 float32

    results = graft.DisparitySubscriber(node)
    with results.wait(timeout=1.0) as r:      # None on timeout
        print(r.frame_id, r.status, r.disparity.shape)   # a view into shared memory

The wire types are ctypes mirrors of the Rust schemas (see ``graft_client.wire`` and the
package README for why mirrors and how they are kept equal to the Rust side).
"""

from .calibration import StereoCalibration
from .client import (
    HANDOFF_TIMEOUT_S,
    CalibrationPublisher,
    CameraFrameLoan,
    CameraPublisher,
    DisparityResult,
    DisparitySubscriber,
    LidarPublisher,
    Node,
    ServiceNames,
    monotonic_ns,
)
from .errors import (
    ConnectError,
    FrameTooLarge,
    GraftError,
    InvalidCalibration,
    InvalidFrame,
    InvalidScan,
    MalformedResult,
    NoGraftd,
    PublishError,
    ReceiveError,
    SampleReleased,
    ScanTooLarge,
    SchemaMismatch,
)
from .wire import CameraId, Guidance, Limits, PixelEncoding, RegistrationVerdict, Status

__version__ = "0.1.0"
