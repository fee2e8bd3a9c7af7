//! One error enum per operation: connecting a port, publishing, receiving, saving.

pub use graft_schemas::transport::ConnectError;

/// A sample could not be loaned, validated or sent.
#[derive(Debug, Clone, thiserror::Error)]
pub enum PublishError {
    /// The frame header fails graftd's checks (or names another camera than the publisher's).
    #[error("invalid frame: {0}")]
    InvalidFrame(#[from] graft_schemas::FrameError),
    /// The scan header fails graftd's checks.
    #[error("invalid scan: {0}")]
    InvalidScan(#[from] graft_schemas::ScanError),
    /// The calibration fails [`StereoCalibration::check`](graft_schemas::StereoCalibration::check) (the reason).
    #[error("invalid calibration: {0}")]
    InvalidCalibration(String),
    /// The frame is larger than the publisher's shared memory was sized for
    /// ([`CameraPublisherBuilder::max_size`](crate::CameraPublisherBuilder::max_size)).
    #[error("frame is {width}x{height}, larger than this publisher's {max_width}x{max_height}")]
    LargerThanConfigured {
        /// Requested width in pixels.
        width: u32,
        /// Requested height in pixels.
        height: u32,
        /// The publisher's configured maximum width in pixels.
        max_width: u32,
        /// The publisher's configured maximum height in pixels.
        max_height: u32,
    },
    /// A payload does not match the size its frame needs. Not returned by this crate's
    /// publishers, which report it as [`InvalidFrame`](Self::InvalidFrame)
    /// ([`FrameError::PayloadSize`](graft_schemas::FrameError::PayloadSize)).
    #[error("payload of {got} bytes does not match the {expected} bytes the frame needs")]
    PayloadSize {
        /// Bytes the frame needs.
        expected: usize,
        /// Bytes given.
        got: usize,
    },
    /// No sample could be loaned in shared memory (e.g. all loans are out).
    #[error("cannot loan a sample on `{service}`")]
    Loan {
        /// The service's name.
        service: String,
        /// iceoryx2's reason.
        #[source]
        source: graft_schemas::transport::Cause,
    },
    /// The sample could not be sent.
    #[error("cannot send on `{service}`")]
    Send {
        /// The service's name.
        service: String,
        /// iceoryx2's reason.
        #[source]
        source: graft_schemas::transport::Cause,
    },
}

/// A result could not be received.
#[derive(Debug, Clone, thiserror::Error)]
pub enum ReceiveError {
    /// iceoryx2 could not receive a sample (or tell whether one is queued).
    #[error("cannot receive on `{service}`")]
    Receive {
        /// The service's name.
        service: String,
        /// iceoryx2's reason.
        #[source]
        source: graft_schemas::transport::Cause,
    },
    /// Waiting on the service's event failed; a signal that cuts the wait short lands here too.
    #[error("cannot wait for `{service}`")]
    Wait {
        /// The service's name.
        service: String,
        /// iceoryx2's reason.
        #[source]
        source: graft_schemas::transport::Cause,
    },
    /// The result's header disagrees with its payload (the mismatch).
    #[error("malformed result: {0}")]
    Malformed(String),
    /// A wait cut short by a signal. Not returned by this crate's subscriber, which reports
    /// that as [`Wait`](Self::Wait).
    #[error("interrupted by a signal")]
    Interrupted,
}

/// A result could not be written to disk.
#[derive(Debug, thiserror::Error)]
pub enum SaveError {
    /// Encoding or writing the PNG failed.
    #[error(transparent)]
    Write(#[from] graft_dataset::DatasetError),
}
