"""Ports in the shape of the Rust client (``client/src``): a node, three publishers, a
subscriber. Each opens its iceoryx2 services with graft's settings (``transport/mod.rs``)
and, as the Rust client does, notifies the event service beside each publish-subscribe
service after every send, so graftd wakes instead of polling.
"""

from __future__ import annotations

import ctypes
import os
import time
import weakref
from typing import Optional, Union

import iceoryx2 as iox2
import numpy as np

from . import wire
from .calibration import StereoCalibration
from .errors import (
    ConnectError,
    FrameTooLarge,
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
from .wire import CameraId, Guidance, Limits, PixelEncoding, Status

#: How long a calibration publisher waits for graftd to confirm it read the calibration.
HANDOFF_TIMEOUT_S = 2.0

_SAMPLE = iox2.EventId.new(wire.EVENT_SAMPLE)


def monotonic_ns() -> int:
    """``CLOCK_MONOTONIC`` nanoseconds: the clock of every stamp and deadline in graft."""
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


class ServiceNames:
    """graft's service names under one prefix (``ServiceNames``)."""

    def __init__(self, prefix: str = "graft"):
        self.prefix = prefix.rstrip("/")

    def camera(self, camera: CameraId) -> str:
        return f"{self.prefix}/camera/{'left' if camera == CameraId.LEFT else 'right'}"

    @property
    def lidar(self) -> str:
        return f"{self.prefix}/lidar"

    @property
    def calibration(self) -> str:
        return f"{self.prefix}/calibration"

    @property
    def calibration_received(self) -> str:
        return f"{self.prefix}/calibration/received"

    @property
    def disparity(self) -> str:
        return f"{self.prefix}/disparity"


def _service_name(name: str):
    try:
        return iox2.ServiceName.new(name)
    except Exception as e:  # iceoryx2's SemanticStringError
        raise ConnectError(f"`{name}` is not a valid service name: {e}") from e


def _open_pubsub(node, name: str, payload, header, *, max_publishers: int, max_subscribers: int,
                 buffer: int, borrowed: int, history: int):
    builder = node.service_builder(_service_name(name)).publish_subscribe(payload)
    if header is not None:
        builder = builder.user_header(header)
    builder = (
        builder.max_publishers(max_publishers)
        .max_subscribers(max_subscribers)
        .subscriber_max_buffer_size(buffer)
        .subscriber_max_borrowed_samples(borrowed)
        .history_size(history)
        .enable_safe_overflow(True)
    )
    try:
        return builder.open_or_create()
    except iox2.PublishSubscribeOpenOrCreateError as e:
        type_name = (header or payload).type_name() if hasattr(header or payload, "type_name") else str(payload)
        if "IncompatibleTypes" in repr(e) or "IncompatibleTypes" in str(e):
            raise SchemaMismatch(name, type_name) from e
        raise ConnectError(f"cannot open `{name}`: {e!r} (are the service settings graft's?)") from e


def _open_event(node, name: str):
    try:
        return (
            node.service_builder(_service_name(name))
            .event()
            .max_notifiers(wire.EVENT_MAX_NOTIFIERS)
            .max_listeners(wire.EVENT_MAX_LISTENERS)
            .notifier_dead_event(iox2.EventId.new(wire.EVENT_NOTIFIER_DEAD))
            .open_or_create()
        )
    except iox2.EventOpenOrCreateError as e:
        raise ConnectError(f"cannot open the event service `{name}`: {e!r}") from e


def _port(what: str, service: str, create):
    try:
        return create()
    except Exception as e:  # the port-creation errors of iceoryx2
        raise ConnectError(f"cannot create a {what} on `{service}`: {e!r} (too many ports?)") from e


def _u8_view(ptr: int, n: int) -> np.ndarray:
    return np.frombuffer((ctypes.c_uint8 * n).from_address(ptr), dtype=np.uint8)


class Node:
    """An iceoryx2 node plus the names and limits of one graft deployment (``GraftNode``).

    ``prefix`` is graft's service prefix (graftd's ``service.prefix``), ``shm_prefix`` the
    iceoryx2 domain (graftd's ``service.shm_prefix``; ``None``: ``$GRAFT_SHM_PREFIX`` when
    set, as ROS_DOMAIN_ID picks a ROS 2 domain, else iceoryx2's default). Peers only see each
    other with the same two values.
    """

    def __init__(self, prefix: str = "graft", shm_prefix: Optional[str] = None,
                 name: Optional[str] = None, limits: Limits = Limits()):
        if shm_prefix is None:
            shm_prefix = os.environ.get("GRAFT_SHM_PREFIX") or None
        config = iox2.config.default()
        if shm_prefix is not None:
            try:
                config.global_cfg.prefix = iox2.FileName.new(shm_prefix)
            except Exception as e:
                raise ConnectError(f"`{shm_prefix}` is not a valid shm_prefix: {e}") from e
        # Python keeps its own signal handling (Ctrl-C raises KeyboardInterrupt).
        builder = iox2.NodeBuilder.new().config(config).signal_handling_mode(iox2.SignalHandlingMode.Disabled)
        if name is not None:
            try:
                builder = builder.name(iox2.NodeName.new(name))
            except Exception as e:
                raise ConnectError(f"`{name}` is not a valid node name: {e}") from e
        try:
            self.iceoryx2 = builder.create(iox2.ServiceType.Ipc)
        except Exception as e:
            raise ConnectError(f"cannot create the iceoryx2 node: {e!r}") from e
        self.names = ServiceNames(prefix)
        self.limits = limits
        self.shm_prefix = shm_prefix
        self._ports: "weakref.WeakSet[_Port]" = weakref.WeakSet()

    def __enter__(self) -> "Node":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Closes every port made on this node, then the node."""
        for port in list(self._ports):
            port.close()
        self.iceoryx2 = None

    def _open(self) -> "iox2.Node":
        if self.iceoryx2 is None:
            raise ConnectError("this node is closed")
        return self.iceoryx2

    def camera_publisher(self, side, max_size=(1242, 375)) -> "CameraPublisher":
        return CameraPublisher(self, side, max_size)

    def lidar_publisher(self, typical_points: int = 131_072) -> "LidarPublisher":
        return LidarPublisher(self, typical_points)

    def calibration_publisher(self) -> "CalibrationPublisher":
        return CalibrationPublisher(self)

    def disparity_subscriber(self) -> "DisparitySubscriber":
        return DisparitySubscriber(self)


class _Port:
    """Closes its iceoryx2 ports on ``close()``, on ``with`` exit or when collected."""

    _ports: tuple = ()

    def _register(self, node: Node) -> None:
        node._ports.add(self)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Closes the iceoryx2 ports (idempotent)."""
        for name in self._ports:
            port = getattr(self, name, None)
            if port is not None:
                port.delete()
                setattr(self, name, None)
        self._pubsub = None


def _camera_id(side) -> CameraId:
    if isinstance(side, str):
        try:
            return CameraId[side.upper()]
        except KeyError:
            raise InvalidFrame(f"unknown camera `{side}` (expected 'left' or 'right')") from None
    try:
        return CameraId(side)
    except ValueError:
        raise InvalidFrame(f"unknown camera id {side} (expected 0 = left or 1 = right)") from None


def _parse_encoding(encoding) -> PixelEncoding:
    if isinstance(encoding, str):
        try:
            return PixelEncoding[encoding.upper()]
        except KeyError:
            raise InvalidFrame(f"unknown pixel encoding `{encoding}` (rgb8, bgr8, mono8)") from None
    try:
        return PixelEncoding(encoding)
    except ValueError:
        raise InvalidFrame(f"unknown pixel encoding {encoding} (1 = RGB8, 2 = BGR8, 3 = MONO8)") from None


def _encoding(encoding, channels: int) -> PixelEncoding:
    if encoding is None:
        return PixelEncoding.MONO8 if channels == 1 else PixelEncoding.RGB8
    encoding = _parse_encoding(encoding)
    if encoding.bytes_per_pixel != channels:
        raise InvalidFrame(f"{encoding.name} needs {encoding.bytes_per_pixel} channel(s), the image has {channels}")
    return encoding


class CameraFrameLoan:
    """A frame loaned in shared memory: write :attr:`pixels`, set the header fields, then
    :meth:`send` (or leave the ``with`` block; an exception inside discards the frame)."""

    def __init__(self, publisher: "CameraPublisher", sample, header: wire.CameraFrameHeader, shape):
        self._publisher = publisher
        self._sample = sample
        self.header = header
        n = header.row_stride * header.height
        self.pixels = _u8_view(sample.payload_ptr, n).reshape(shape)
        self.pixels.fill(0)

    def __getattr__(self, name):
        if name in ("frame_id", "stamp_ns", "deadline_ns"):
            return getattr(self.header, name)
        raise AttributeError(name)

    def __setattr__(self, name, value):
        if name in ("frame_id", "stamp_ns", "deadline_ns"):
            setattr(self.header, name, value)
        else:
            object.__setattr__(self, name, value)

    def __enter__(self) -> "CameraFrameLoan":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._sample is None:
            return
        if exc_type is None:
            self.send()
        else:
            self.discard()

    def send(self) -> None:
        """Sends the frame and wakes graftd."""
        if self._sample is None:
            raise SampleReleased("this frame was already sent or discarded")
        sample, self._sample = self._sample, None
        self.pixels = None
        ctypes.memmove(sample.user_header_ptr, ctypes.byref(self.header), ctypes.sizeof(self.header))
        self._publisher._send(sample.assume_init())

    def discard(self) -> None:
        """Returns the loan without sending it."""
        if self._sample is not None:
            self._sample.delete()
            self._sample = None
            self.pixels = None


class CameraPublisher(_Port):
    """Publishes one camera's frames (``CameraPublisher``). ``side`` is ``"left"`` or
    ``"right"``; ``max_size`` = (width, height) sizes its shared memory (default KITTI's)."""

    _ports = ("_publisher", "_notifier")

    def __init__(self, node: Node, side, max_size=(1242, 375)):
        self._register(node)
        self.camera = _camera_id(side)
        self.max_width, self.max_height = (int(v) for v in max_size)
        self.limits = node.limits
        self.service = node.names.camera(self.camera)
        self._pubsub = pubsub = _open_pubsub(
            node._open(), self.service, iox2.Slice[ctypes.c_uint8], wire.CameraFrameHeader,
            max_publishers=wire.INPUT_MAX_PUBLISHERS, max_subscribers=wire.INPUT_MAX_SUBSCRIBERS,
            buffer=wire.INPUT_BUFFER, borrowed=wire.INPUT_BORROWED, history=0,
        )
        events = _open_event(node._open(), self.service)
        max_bytes = self.max_width * self.max_height * 3
        self._publisher = _port("publisher", self.service, lambda: pubsub.publisher_builder()
                                .initial_max_slice_len(max_bytes).max_loaned_samples(2).create())
        self._notifier = _port("notifier", self.service, lambda: events.notifier_builder().create())

    def _check(self, width: int, height: int, encoding: PixelEncoding) -> wire.CameraFrameHeader:
        """The checks of ``CameraFrameHeader::layout`` and the publisher's ``max_size``."""
        if width == 0 or height == 0:
            raise InvalidFrame(f"empty image {width}x{height}")
        lim = self.limits
        if width > lim.max_width or height > lim.max_height:
            raise FrameTooLarge(
                f"image {width}x{height} exceeds the limit {lim.max_width}x{lim.max_height}")
        if width > self.max_width or height > self.max_height:
            raise FrameTooLarge(f"frame is {width}x{height}, larger than this publisher's "
                                f"{self.max_width}x{self.max_height} (its max_size)")
        h = wire.CameraFrameHeader()
        h.camera, h.encoding, h.width, h.height = int(self.camera), int(encoding), width, height
        h.row_stride = width * encoding.bytes_per_pixel
        return h

    def _loan(self, n: int):
        if self._publisher is None:
            raise PublishError(f"the publisher on `{self.service}` is closed")
        try:
            return self._publisher.loan_slice_uninit(n)
        except Exception as e:
            raise PublishError(f"cannot loan a sample on `{self.service}`: {e!r}") from e

    def publish(self, frame_id: int, stamp_ns: int, image: np.ndarray, encoding=None,
                deadline_ns: int = 0) -> None:
        """Copies ``image`` (HxWx3 uint8, RGB unless ``encoding="bgr8"``, or HxW uint8 mono)
        into shared memory and sends it (one copy)."""
        image = np.asarray(image)
        if image.dtype != np.uint8:
            raise InvalidFrame(f"image dtype is {image.dtype}, expected uint8")
        if image.ndim == 3 and image.shape[2] == 3:
            channels = 3
        elif image.ndim == 2:
            channels = 1
        else:
            raise InvalidFrame(f"image shape is {image.shape}, expected HxWx3 or HxW")
        height, width = image.shape[:2]
        header = self._check(width, height, _encoding(encoding, channels))
        header.frame_id, header.stamp_ns, header.deadline_ns = frame_id, stamp_ns, deadline_ns
        n = header.row_stride * height
        sample = self._loan(n)
        np.copyto(_u8_view(sample.payload_ptr, n).reshape(image.shape), image)
        ctypes.memmove(sample.user_header_ptr, ctypes.byref(header), ctypes.sizeof(header))
        self._send(sample.assume_init())

    def loan(self, width: int, height: int, encoding="rgb8") -> CameraFrameLoan:
        """Loans a zeroed, packed frame in shared memory (no copy): fill ``.pixels`` (HxWx3
        or HxW), set ``.frame_id``/``.stamp_ns`` (default: now), then send."""
        enc = _parse_encoding(encoding)
        header = self._check(int(width), int(height), enc)
        header.stamp_ns = monotonic_ns()
        sample = self._loan(header.row_stride * header.height)
        shape = (header.height, header.width) if enc is PixelEncoding.MONO8 else (header.height, header.width, 3)
        return CameraFrameLoan(self, sample, header, shape)

    def _send(self, sample) -> None:
        try:
            sample.send()
        except Exception as e:
            raise PublishError(f"cannot send on `{self.service}`: {e!r}") from e
        # A lost wake-up only delays graftd to its next timeout; the frame itself is sent.
        try:
            self._notifier.notify_with_custom_event_id(_SAMPLE)
        except Exception:
            pass


class LidarPublisher(_Port):
    """Publishes LiDAR scans, points in the LiDAR frame (``LidarPublisher``)."""

    _ports = ("_publisher", "_notifier")

    def __init__(self, node: Node, typical_points: int = 131_072):
        self._register(node)
        self.limits = node.limits
        self.service = node.names.lidar
        self._pubsub = pubsub = _open_pubsub(
            node._open(), self.service, iox2.Slice[wire.LidarPoint], wire.LidarScanHeader,
            max_publishers=wire.INPUT_MAX_PUBLISHERS, max_subscribers=wire.INPUT_MAX_SUBSCRIBERS,
            buffer=wire.INPUT_BUFFER, borrowed=wire.INPUT_BORROWED, history=0,
        )
        events = _open_event(node._open(), self.service)
        self._publisher = _port("publisher", self.service, lambda: pubsub.publisher_builder()
                                .initial_max_slice_len(max(1, int(typical_points)))
                                .allocation_strategy(iox2.AllocationStrategy.PowerOfTwo)
                                .max_loaned_samples(2).create())
        self._notifier = _port("notifier", self.service, lambda: events.notifier_builder().create())

    def publish(self, frame_id: int, stamp_ns: int, points: np.ndarray) -> None:
        """Copies ``points`` (Nx4 float32: x, y, z, intensity, as KITTI's velodyne files)
        into shared memory and sends them as one scan. Zero points is an empty scan."""
        points = np.asarray(points)
        if points.ndim != 2 or points.shape[1] != 4:
            raise InvalidScan(f"points shape is {points.shape}, expected Nx4 (x, y, z, intensity)")
        if points.dtype != np.float32:
            raise InvalidScan(f"points dtype is {points.dtype}, expected float32")
        count = points.shape[0]
        if count > self.limits.max_points:
            raise ScanTooLarge(f"scan of {count} points exceeds the limit of {self.limits.max_points}")
        if self._publisher is None:
            raise PublishError(f"the publisher on `{self.service}` is closed")
        try:
            sample = self._publisher.loan_slice_uninit(count)
        except Exception as e:
            raise PublishError(f"cannot loan a sample on `{self.service}`: {e!r}") from e
        if count:
            dst = np.frombuffer((ctypes.c_float * (4 * count)).from_address(sample.payload_ptr),
                                dtype=np.float32).reshape(count, 4)
            np.copyto(dst, points)
        header = wire.LidarScanHeader(frame_id=frame_id, stamp_ns=stamp_ns, point_count=count)
        ctypes.memmove(sample.user_header_ptr, ctypes.byref(header), ctypes.sizeof(header))
        try:
            sample.assume_init().send()
        except Exception as e:
            raise PublishError(f"cannot send on `{self.service}`: {e!r}") from e
        try:
            self._notifier.notify_with_custom_event_id(_SAMPLE)
        except Exception:
            pass


class CalibrationPublisher(_Port):
    """Publishes the rig's calibration (history 1: a graftd that starts later still gets it).

    A sample lives in its publisher's shared memory, so :meth:`publish` waits (at most
    :data:`HANDOFF_TIMEOUT_S`, only while a subscriber is connected) for graftd's answer on
    ``calibration/received``, as the Rust client's publisher does when dropped.
    """

    _ports = ("_publisher", "_notifier", "_received")

    def __init__(self, node: Node):
        self._register(node)
        self.service = node.names.calibration
        self._pubsub = _open_pubsub(
            node._open(), self.service, wire.CalibrationWire, None,
            max_publishers=wire.INPUT_MAX_PUBLISHERS, max_subscribers=wire.CALIBRATION_MAX_SUBSCRIBERS,
            buffer=1, borrowed=1, history=1,
        )
        events = _open_event(node._open(), self.service)
        self._publisher = _port("publisher", self.service, lambda: self._pubsub.publisher_builder().create())
        self._notifier = _port("notifier", self.service, lambda: events.notifier_builder().create())
        received = node.names.calibration_received
        received_events = _open_event(node._open(), received)
        self._received = _port("listener", received, lambda: received_events.listener_builder().create())
        self._unanswered = False

    def publish(self, calibration: Union[StereoCalibration, str, os.PathLike],
                wait_s: float = HANDOFF_TIMEOUT_S) -> bool:
        """Checks and sends ``calibration`` (a :class:`StereoCalibration` or the path of a KITTI
        ``calib/*.txt``); it replaces any earlier one in graftd. Then waits up to ``wait_s``
        for graftd to confirm it read it, if a subscriber is connected: True once confirmed."""
        if not isinstance(calibration, StereoCalibration):
            calibration = StereoCalibration.from_kitti_file(calibration)
        calibration.check()
        if self._publisher is None:
            raise PublishError(f"the publisher on `{self.service}` is closed")
        # Answers to earlier samples do not count for this one.
        self._received.try_wait()
        try:
            self._publisher.send_copy(calibration.to_wire(monotonic_ns()))
        except Exception as e:
            raise PublishError(f"cannot send on `{self.service}`: {e!r}") from e
        try:
            self._notifier.notify_with_custom_event_id(_SAMPLE)
        except Exception:
            pass
        self._unanswered = True
        if wait_s > 0 and self._pubsub.dynamic_config.number_of_subscribers > 0:
            return self.wait_received(wait_s)
        return False

    def wait_received(self, timeout_s: float = HANDOFF_TIMEOUT_S) -> bool:
        """Waits until graftd has read the samples sent so far (True) or ``timeout_s`` passed."""
        deadline = time.monotonic() + timeout_s
        while self._unanswered:
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            try:
                events = self._received.timed_wait(iox2.Duration.from_secs_f64(left))
            except Exception:
                return False
            if any(a.id.as_value == wire.EVENT_SAMPLE for a in events):
                self._unanswered = False
        return True

    def update_connections(self) -> None:
        """Connects subscribers that arrived since the last send (a graftd started later), so
        they get the history sample without waiting for the next publish."""
        if self._publisher is not None:
            self._publisher.update_connections()

    def close(self) -> None:
        """Hands the last sample over (see the class) and closes the ports."""
        if self._publisher is not None and self._unanswered:
            if self._pubsub.dynamic_config.number_of_subscribers > 0:
                self._publisher.update_connections()
                self.wait_received(HANDOFF_TIMEOUT_S)
        super().close()


_HEADER_FIELDS = {name for name, *_ in wire.DisparityHeader._fields_}

#: ``DisparityHeader.confidence``: no confidence plane / a plane of P(|error| <= 1 px).
CONFIDENCE_NONE = 0
CONFIDENCE_WITHIN_ONE_PX = 1


class DisparityResult:
    """One result, viewed in shared memory. Use it in a ``with`` block: the sample is released
    on exit (a subscriber may hold one at a time), and using the result afterwards raises
    :class:`SampleReleased`. Do not keep :attr:`disparity` past the block (``.copy()`` it).

    The header's fields read as attributes (``result.frame_id``, ``result.focal_px``, ...);
    :attr:`status` is a :class:`Status` flag set, :attr:`guidance` a :class:`Guidance`.
    """

    def __init__(self, sample):
        self._sample = sample
        self._header = wire.DisparityHeader.from_address(sample.user_header_ptr)
        h = self._header
        self._len = sample.header.number_of_elements  # (payload().len() counts bytes)
        planes = {CONFIDENCE_NONE: 1, CONFIDENCE_WITHIN_ONE_PX: 2}.get(h.confidence)
        if planes is None or self._len != h.width * h.height * planes:
            sample.delete()
            self._sample = None
            what = f"confidence kind {h.confidence}" if planes is None else f"{planes} plane(s)"
            raise MalformedResult(f"header says {h.width}x{h.height} with {what} but the payload holds "
                                  f"{self._len} values")
        self._planes = planes
        self._disparity = None
        self._confidence = None

    def __enter__(self) -> "DisparityResult":
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def __del__(self):
        try:
            self.release()
        except Exception:
            pass

    @property
    def released(self) -> bool:
        return self._sample is None

    def release(self) -> None:
        """Returns the sample to graftd (idempotent)."""
        if self._sample is not None:
            self._disparity = None
            self._confidence = None
            self._header = None
            sample, self._sample = self._sample, None
            sample.delete()

    def _live(self):
        if self._sample is None:
            raise SampleReleased("this result's sample was released (its `with` block ended); "
                                 "copy what you need inside the block")
        return self._sample

    @property
    def header(self) -> wire.DisparityHeader:
        """A copy of the header (it stays valid after the release)."""
        self._live()
        return wire.DisparityHeader.from_buffer_copy(self._header)

    def __getattr__(self, name):
        if name in _HEADER_FIELDS:
            self._live()
            value = getattr(self._header, name)
            if name == "status":
                return Status(value.bits)
            if name == "guidance":
                try:
                    return Guidance(value)
                except ValueError:
                    return value
            if isinstance(value, ctypes.Structure):
                return type(value).from_buffer_copy(value)
            return value
        raise AttributeError(f"{type(self).__name__} has no attribute `{name}`")

    @property
    def sample_address(self) -> tuple[int, int]:
        """(start, length in bytes) of the payload in shared memory."""
        return (self._live().payload_ptr, self._len * 4)

    @property
    def disparity(self) -> np.ndarray:
        """Disparity in pixels, ``height x width`` float32, 0 = invalid: a read-only view into
        the shared-memory sample (no copy)."""
        sample = self._live()
        if self._disparity is None:
            h = self._header
            buf = (ctypes.c_float * (h.width * h.height)).from_address(sample.payload_ptr)
            arr = np.frombuffer(buf, dtype=np.float32).reshape(h.height, h.width)
            arr.flags.writeable = False
            self._disparity = arr
        return self._disparity

    @property
    def confidence(self) -> Optional[np.ndarray]:
        """Per pixel, the estimated probability in [0, 1] that the disparity is within 1 px of
        the truth (0 where it is invalid), ``height x width`` float32: a read-only view into the
        sample, or None when graftd sends no confidence (its model has none, or it is off)."""
        sample = self._live()
        if self._planes < 2:
            return None
        if self._confidence is None:
            h = self._header
            n = h.width * h.height
            buf = (ctypes.c_float * n).from_address(sample.payload_ptr + 4 * n)
            arr = np.frombuffer(buf, dtype=np.float32).reshape(h.height, h.width)
            arr.flags.writeable = False
            self._confidence = arr
        return self._confidence

    def valid(self, min_confidence: float = 0.0) -> np.ndarray:
        """Where the disparity is valid (> 0) and, when ``min_confidence`` > 0, its confidence
        at least that (a result without a confidence has no pixel above a positive threshold)."""
        mask = self.disparity > 0
        if min_confidence > 0:
            c = self.confidence
            mask &= (c >= np.float32(min_confidence)) if c is not None else False
        return mask

    @property
    def depth(self) -> np.ndarray:
        """Depth in metres (``f·T/d``, 0 where the disparity is invalid): a new array (it is
        computed, so it cannot be a view); use :meth:`depth_into` to reuse one."""
        return self.depth_into(None)

    def depth_into(self, out: Optional[np.ndarray], min_confidence: float = 0.0) -> np.ndarray:
        """:attr:`depth` into ``out`` (a new array when None), 0 also where the confidence is
        below ``min_confidence``."""
        d = self.disparity
        if out is None:
            out = np.empty_like(d)
        fb = np.float32(self._header.focal_px) * np.float32(self._header.baseline_m)
        keep = self.valid(min_confidence)
        np.divide(fb, d, out=out, where=keep)
        out[~keep] = 0.0
        return out


class DisparitySubscriber(_Port):
    """Receives graftd's disparity results (``DisparitySubscriber``)."""

    _ports = ("_subscriber", "_listener")

    def __init__(self, node: Node):
        self._register(node)
        self.service = node.names.disparity
        self._pubsub = _open_pubsub(
            node._open(), self.service, iox2.Slice[ctypes.c_float], wire.DisparityHeader,
            max_publishers=wire.RESULT_MAX_PUBLISHERS, max_subscribers=wire.RESULT_MAX_SUBSCRIBERS,
            buffer=wire.RESULT_BUFFER, borrowed=1, history=0,
        )
        events = _open_event(node._open(), self.service)
        self._subscriber = _port("subscriber", self.service, lambda: self._pubsub.subscriber_builder().create())
        self._listener = _port("listener", self.service, lambda: events.listener_builder().create())
        self._results: "weakref.WeakSet[DisparityResult]" = weakref.WeakSet()

    def close(self) -> None:
        """Releases results still held, then closes the ports."""
        for result in list(getattr(self, "_results", ())):
            result.release()
        super().close()

    def graftd_connected(self) -> bool:
        """Whether a graftd publishes on this service."""
        return self._pubsub.dynamic_config.number_of_publishers > 0

    def try_receive(self) -> Optional[DisparityResult]:
        """The next result if one is waiting, without blocking."""
        if self._subscriber is None:
            raise ReceiveError(f"the subscriber on `{self.service}` is closed")
        try:
            sample = self._subscriber.receive()
        except Exception as e:
            raise ReceiveError(f"cannot receive on `{self.service}`: {e!r} "
                               "(is an earlier result still held? release it first)") from e
        if sample is None:
            return None
        result = DisparityResult(sample)
        self._results.add(result)
        return result

    def wait(self, timeout: float) -> Optional[DisparityResult]:
        """Waits up to ``timeout`` seconds for the next result (sleeping on graftd's event).
        None on timeout; :class:`NoGraftd` when no graftd publishes here at all."""
        deadline = time.monotonic() + timeout
        while True:
            result = self.try_receive()
            if result is not None:
                return result
            left = deadline - time.monotonic()
            if left <= 0:
                if not self.graftd_connected():
                    raise NoGraftd(
                        f"no result within {timeout} s and no graftd publishes on `{self.service}` "
                        f"(is graftd running with the same prefix and shm_prefix?)")
                return None
            try:
                self._listener.timed_wait(iox2.Duration.from_secs_f64(left))
            except Exception as e:
                raise ReceiveError(f"cannot wait for `{self.service}`: {e!r}") from e
