"""The exceptions graft_client raises; every one says what was wrong.

They follow the Rust client's errors (``client/src/error.rs``): connecting a port, publishing
(the checks before a sample is sent), receiving.
"""

from __future__ import annotations


class GraftError(Exception):
    """Base of every graft_client error."""


class ConnectError(GraftError):
    """A node, service or port could not be opened."""


class SchemaMismatch(ConnectError):
    """The service exists with other wire types: the peer was built against another schema."""

    def __init__(self, service: str, type_name: str, detail: str = ""):
        self.service = service
        self.type_name = type_name
        super().__init__(
            f"`{service}` exists with different wire types than {type_name} "
            f"(schema mismatch: graftd and this client disagree on the layout){detail}"
        )


class PublishError(GraftError):
    """A sample could not be checked, loaned or sent."""


class InvalidFrame(PublishError, ValueError):
    """A camera image graftd would reject (dtype, shape, encoding, camera)."""


class FrameTooLarge(InvalidFrame):
    """An image over graft's limits or over the publisher's ``max_size``."""


class InvalidScan(PublishError, ValueError):
    """A LiDAR scan graftd would reject (dtype, shape)."""


class ScanTooLarge(InvalidScan):
    """A scan with more points than graft's limit."""


class InvalidCalibration(PublishError, ValueError):
    """A calibration that is not a usable rectified stereo rig."""


class ReceiveError(GraftError):
    """A result could not be received."""


class MalformedResult(ReceiveError):
    """A result whose header disagrees with its payload."""


class NoGraftd(ReceiveError):
    """Waited for a result, but no graftd publishes on this prefix and iceoryx2 domain."""


class SampleReleased(GraftError, RuntimeError):
    """A result was used after its ``with`` block released its shared-memory sample."""
