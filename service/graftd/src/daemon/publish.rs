//! graftd's output side: loan a result in shared memory, let the engine write the disparity
//! straight into it, stamp the header, send.
//!
//! The disparity service overflows safely (a full subscriber loses its oldest result), so a
//! slow or absent subscriber never blocks graftd.

use graft_schemas::time::monotonic_ns;
use graft_schemas::transport::ConnectError;
use graft_schemas::transport::{self, EVENT_SAMPLE};
use graft_schemas::{ConfidenceKind, DisparityHeader, Limits, ServiceNames};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::{LoanError, SendError};
use iceoryx2::prelude::*;
use iceoryx2::sample_mut::SampleMut;

/// Why a result could not be published.
#[derive(Debug, Clone, thiserror::Error)]
pub enum PublishError {
    #[error("result of {len} values does not match {width}x{height} with confidence kind {confidence}")]
    Size { len: usize, width: u32, height: u32, confidence: u32 },
    #[error("cannot loan a result sample")]
    Loan(#[source] LoanError),
    #[error("cannot send the result")]
    Send(#[source] SendError),
}

/// A result sample on loan: the engine writes the disparity and its confidence into
/// [`Self::planes_mut`].
pub struct ResultLoan {
    sample: SampleMut<ipc::Service, [f32], DisparityHeader>,
    confidence: ConfidenceKind,
}

impl ResultLoan {
    /// The disparity, row-major, in shared memory, and the confidence plane after it (when the
    /// loan has one).
    pub fn planes_mut(&mut self) -> (&mut [f32], Option<&mut [f32]>) {
        let payload = self.sample.payload_mut();
        match self.confidence {
            ConfidenceKind::None => (payload, None),
            ConfidenceKind::WithinOnePx => {
                let (disparity, confidence) = payload.split_at_mut(payload.len() / 2);
                (disparity, Some(confidence))
            }
        }
    }

    /// Replaces every non-finite value by 0 (no disparity) and says how many there were:
    /// a NaN or infinity is never published as a valid disparity.
    pub fn zero_non_finite(&mut self) -> usize {
        zero_non_finite(self.sample.payload_mut())
    }
}

fn zero_non_finite(values: &mut [f32]) -> usize {
    let mut count = 0;
    for v in values.iter_mut().filter(|v| !v.is_finite()) {
        *v = 0.0;
        count += 1;
    }
    count
}

/// The disparity publisher and its event notifier.
pub struct ResultPublisher {
    publisher: Publisher<ipc::Service, [f32], DisparityHeader>,
    notifier: Notifier<ipc::Service>,
}

impl ResultPublisher {
    /// `initial_len`: values per result to size the segment for up front (larger frames grow
    /// it, power of two).
    pub fn open(
        node: &Node<ipc::Service>,
        names: &ServiceNames,
        limits: &Limits,
        initial_len: usize,
    ) -> Result<Self, ConnectError> {
        let service = names.disparity();
        let pubsub = transport::open_disparity(node, &service)?;
        let events = transport::open_event(node, &service)?;
        let port = |port, source| ConnectError::Port { service: service.clone(), port, source };
        let publisher = pubsub
            .publisher_builder()
            .initial_max_slice_len(initial_len.clamp(1, limits.max_disparity_len().max(1)))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| match e {
                PublisherCreateError::ExceedsMaxSupportedPublishers => {
                    ConnectError::AlreadyRunning { service: service.clone() }
                }
                e => port("publisher", graft_schemas::transport::cause(e)),
            })?;
        let notifier = events
            .notifier_builder()
            .create()
            .map_err(|e| port("notifier", graft_schemas::transport::cause(e)))?;
        Ok(Self { publisher, notifier })
    }

    /// Loans a zeroed result of `width × height` values per plane (the disparity, and a
    /// confidence plane of `confidence`'s kind) in shared memory (iceoryx2's `loan_slice`
    /// initialises it: no `unsafe` here, and no copy later).
    pub fn loan(
        &self,
        width: u32,
        height: u32,
        confidence: ConfidenceKind,
    ) -> Result<ResultLoan, PublishError> {
        let len = width as usize * height as usize * confidence.planes();
        let sample = self.publisher.loan_slice(len).map_err(PublishError::Loan)?;
        Ok(ResultLoan { sample, confidence })
    }

    /// Sends a loaned result. `stamp` runs last, right before the send, with the one clock
    /// read of the publish (monotonic ns), which is also returned for the caller's stats.
    pub fn send(
        &self,
        mut loan: ResultLoan,
        mut header: DisparityHeader,
        stamp: impl FnOnce(&mut DisparityHeader, u64),
    ) -> Result<u64, PublishError> {
        header.confidence = loan.confidence as u32;
        let len = loan.sample.payload().len();
        if Some(len) != header.payload_len() {
            let (width, height, confidence) = (header.width, header.height, header.confidence);
            return Err(PublishError::Size { len, width, height, confidence });
        }
        let sent_ns = monotonic_ns();
        stamp(&mut header, sent_ns);
        *loan.sample.user_header_mut() = header;
        loan.sample.send().map_err(PublishError::Send)?;
        // A lost wake-up only delays subscribers to their next timeout; the result is sent.
        let _ = self.notifier.notify_with_custom_event_id(EVENT_SAMPLE);
        Ok(sent_ns)
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn non_finite_values_become_zero_and_are_counted() {
        let mut values = [1.0, f32::NAN, 2.5, f32::INFINITY, f32::NEG_INFINITY, 0.0];
        assert_eq!(super::zero_non_finite(&mut values), 3);
        assert_eq!(values, [1.0, 0.0, 2.5, 0.0, 0.0, 0.0]);
        assert_eq!(super::zero_non_finite(&mut values), 0);
    }
}
