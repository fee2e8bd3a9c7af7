"""ctypes mirrors of graft's wire types (``schemas/src/*.rs``), with the limits and the
iceoryx2 service settings graft uses (``schemas/src/transport/mod.rs``).

The Rust schemas are the one source of truth. Each class here copies one ``#[repr(C)]``
struct field by field and answers iceoryx2's ``type_name()`` with the Rust type's
``#[type_name(...)]``, so iceoryx2 refuses to connect (``IncompatibleTypes``) when the
names or sizes disagree. ``tests/test_layout.py`` runs ``graftd print-wire-layout`` and
checks every size, alignment, field offset and type name below against it.
"""

from __future__ import annotations

import ctypes
import enum
from dataclasses import dataclass

SCHEMA_VERSION = 3


class _Wire(ctypes.Structure):
    """A wire struct: iceoryx2 identifies it by its Rust type name."""

    _type_name_: str = ""

    @classmethod
    def type_name(cls) -> str:
        return cls._type_name_

    def __repr__(self) -> str:
        fields = ", ".join(f"{name}={getattr(self, name)!r}" for name, *_ in self._fields_)
        return f"{type(self).__name__}({fields})"


u32, u64, f32, f64 = ctypes.c_uint32, ctypes.c_uint64, ctypes.c_float, ctypes.c_double


class CameraFrameHeader(_Wire):
    """User header of a camera frame sample (``graft.CameraFrameHeader.v3``)."""

    _type_name_ = "graft.CameraFrameHeader.v3"
    _fields_ = [
        ("frame_id", u64),
        ("stamp_ns", u64),
        ("deadline_ns", u64),
        ("camera", u32),
        ("encoding", u32),
        ("width", u32),
        ("height", u32),
        ("row_stride", u32),
        ("reserved", u32),
    ]


class LidarPoint(_Wire):
    """One LiDAR return, KITTI velodyne layout (``graft.LidarPoint.v3``)."""

    _type_name_ = "graft.LidarPoint.v3"
    _fields_ = [("x", f32), ("y", f32), ("z", f32), ("intensity", f32)]


class LidarScanHeader(_Wire):
    """User header of a LiDAR scan sample (``graft.LidarScanHeader.v3``)."""

    _type_name_ = "graft.LidarScanHeader.v3"
    _fields_ = [("frame_id", u64), ("stamp_ns", u64), ("point_count", u32), ("reserved", u32)]


class CalibrationWire(_Wire):
    """The calibration sample, matrices row-major (``graft.CalibrationWire.v3``)."""

    _type_name_ = "graft.CalibrationWire.v3"
    _fields_ = [
        ("stamp_ns", u64),
        ("p_left", f64 * 12),
        ("p_right", f64 * 12),
        ("r0_rect", f64 * 9),
        ("velo_to_cam", f64 * 12),
    ]


class ResultStatus(_Wire):
    """Status bits of a result (``graft.ResultStatus.v3``); see :class:`Status`."""

    _type_name_ = "graft.ResultStatus.v3"
    _fields_ = [("bits", u32)]


class StageTimings(_Wire):
    """Wall time of each stage of one frame, microseconds (``graft.StageTimings.v3``)."""

    _type_name_ = "graft.StageTimings.v3"
    _fields_ = [
        ("preprocess_us", u32),
        ("projection_us", u32),
        ("prefill_us", u32),
        ("encoder_us", u32),
        ("iterations_us", u32),
        ("upsample_us", u32),
        ("publish_us", u32),
        ("total_us", u32),
    ]


class ValidWindow(_Wire):
    """Where the map is valid, as ROS ``RegionOfInterest`` (``graft.ValidWindow.v3``)."""

    _type_name_ = "graft.ValidWindow.v3"
    _fields_ = [("x_offset", u32), ("y_offset", u32), ("width", u32), ("height", u32)]


class Registration(_Wire):
    """graftd's LiDAR-camera registration check (``graft.Registration.v3``); see
    :class:`RegistrationVerdict`."""

    _type_name_ = "graft.Registration.v3"
    _fields_ = [
        ("verdict", u32),
        ("score", f32),
        ("alternative_score", f32),
        ("shift_x_px", f32),
        ("shift_y_px", f32),
        ("points", u32),
    ]


class DisparityHeader(_Wire):
    """User header of a disparity result sample (``graft.DisparityHeader.v3``)."""

    _type_name_ = "graft.DisparityHeader.v3"
    _fields_ = [
        ("frame_id", u64),
        ("left_stamp_ns", u64),
        ("right_stamp_ns", u64),
        ("lidar_stamp_ns", u64),
        ("complete_stamp_ns", u64),
        ("publish_stamp_ns", u64),
        ("deadline_ns", u64),
        ("width", u32),
        ("height", u32),
        ("focal_px", f32),
        ("baseline_m", f32),
        ("valid_window", ValidWindow),
        ("min_disparity", f32),
        ("max_disparity", f32),
        ("delta_d", f32),
        ("iterations", u32),
        ("guidance", u32),
        ("lidar_points_used", u32),
        ("status", ResultStatus),
        ("confidence", u32),
        ("timings", StageTimings),
        ("registration", Registration),
    ]


#: Every mirrored type, by its Rust name (what ``graftd print-wire-layout`` lists).
WIRE_TYPES: dict[str, type[_Wire]] = {
    t.__name__: t
    for t in (
        CameraFrameHeader,
        LidarPoint,
        LidarScanHeader,
        CalibrationWire,
        ResultStatus,
        StageTimings,
        ValidWindow,
        Registration,
        DisparityHeader,
    )
}


class CameraId(enum.IntEnum):
    """Which camera of the rig (``CameraId``): disparity is in the left camera's pixels."""

    LEFT = 0
    RIGHT = 1


class PixelEncoding(enum.IntEnum):
    """How pixels are laid out (``PixelEncoding``)."""

    RGB8 = 1
    BGR8 = 2
    MONO8 = 3

    @property
    def bytes_per_pixel(self) -> int:
        return 1 if self is PixelEncoding.MONO8 else 3


class Guidance(enum.IntEnum):
    """Which LiDAR guidance started the iterations (``Guidance``)."""

    NONE = 0
    NAIVE = 1
    IPBASIC = 2
    NEURAL = 3


class RegistrationVerdict(enum.IntEnum):
    """What graftd's registration check says of the calibration (``RegistrationVerdict``)."""

    UNCHECKED = 0
    AGREES = 1
    INCONCLUSIVE = 2
    POOR = 3
    RECTIFIED_FRAME_BETTER = 4
    SHIFT_BETTER = 5


class Status(enum.IntFlag):
    """Status bits of a result (``ResultStatus``'s constants); several may be set."""

    DEADLINE_REACHED = 1 << 0
    CONVERGED_EARLY = 1 << 1
    PREFILL_ONLY = 1 << 2
    MISSING_LIDAR = 1 << 3
    DEGRADED_INPUT = 1 << 4
    DEADLINE_MISSED = 1 << 5
    MAX_ITERATIONS = 1 << 6
    MISSING_CALIBRATION = 1 << 7
    NON_FINITE_OUTPUT = 1 << 8
    LIDAR_MISREGISTERED = 1 << 9

    @property
    def names(self) -> list[str]:
        """Lower-case names of the set flags, as graftd's logs write them."""
        return [f.name.lower() for f in Status if f in self and f.name]


@dataclass(frozen=True)
class Limits:
    """Hard size limits (``Limits::DEFAULT``); both sides check them before a payload moves."""

    max_width: int = 2048
    max_height: int = 1024
    max_points: int = 262_144


# The iceoryx2 service settings of schemas/src/transport/mod.rs (checked by test_layout.py).
INPUT_MAX_PUBLISHERS = 2
INPUT_MAX_SUBSCRIBERS = 3
INPUT_BUFFER = 2
INPUT_BORROWED = 3
RESULT_MAX_PUBLISHERS = 1
RESULT_MAX_SUBSCRIBERS = 8
RESULT_BUFFER = 2
CALIBRATION_MAX_SUBSCRIBERS = 4
EVENT_MAX_NOTIFIERS = INPUT_MAX_PUBLISHERS + 2
EVENT_MAX_LISTENERS = RESULT_MAX_SUBSCRIBERS
EVENT_SAMPLE = 1
EVENT_NOTIFIER_DEAD = 2
