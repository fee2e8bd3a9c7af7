//! One error enum per operation: connecting a port, publishing, receiving, saving.

pub use graft_transport::ConnectError;

/// A sample could not be loaned, validated or sent.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PublishError {
    #[error("invalid frame: {0}")]
    InvalidFrame(#[from] graft_schemas::FrameError),
    #[error("invalid scan: {0}")]
    InvalidScan(#[from] graft_schemas::ScanError),
    #[error("invalid calibration: {0}")]
    InvalidCalibration(String),
    #[error("frame is {width}x{height}, larger than this publisher's {max_width}x{max_height}")]
    LargerThanConfigured { width: u32, height: u32, max_width: u32, max_height: u32 },
    #[error("payload of {got} bytes does not match the {expected} bytes the frame needs")]
    PayloadSize { expected: usize, got: usize },
    #[error("cannot loan a sample on `{service}`: {reason}")]
    Loan { service: String, reason: String },
    #[error("cannot send on `{service}`: {reason}")]
    Send { service: String, reason: String },
}

/// A result could not be received.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ReceiveError {
    #[error("cannot receive on `{service}`: {reason}")]
    Receive { service: String, reason: String },
    #[error("cannot wait for `{service}`: {reason}")]
    Wait { service: String, reason: String },
    #[error("malformed result: {0}")]
    Malformed(String),
    #[error("interrupted by a signal")]
    Interrupted,
}

/// A result could not be written to disk.
#[derive(Debug, thiserror::Error)]
pub enum SaveError {
    #[error(transparent)]
    Write(#[from] graft_dataset::DatasetError),
}
