//! One error enum per operation: connecting a port, publishing, receiving, saving.

pub use graft_schemas::transport::ConnectError;

/// A sample could not be loaned, validated or sent.
#[derive(Debug, Clone, thiserror::Error)]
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
    #[error("cannot loan a sample on `{service}`")]
    Loan {
        service: String,
        #[source]
        source: graft_schemas::transport::Cause,
    },
    #[error("cannot send on `{service}`")]
    Send {
        service: String,
        #[source]
        source: graft_schemas::transport::Cause,
    },
}

/// A result could not be received.
#[derive(Debug, Clone, thiserror::Error)]
pub enum ReceiveError {
    #[error("cannot receive on `{service}`")]
    Receive {
        service: String,
        #[source]
        source: graft_schemas::transport::Cause,
    },
    #[error("cannot wait for `{service}`")]
    Wait {
        service: String,
        #[source]
        source: graft_schemas::transport::Cause,
    },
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
