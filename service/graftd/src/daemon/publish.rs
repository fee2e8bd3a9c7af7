//! graftd's output side: loan a result in shared memory, write the disparity in place, send.
//!
//! The disparity service overflows safely (a full subscriber loses its oldest result), so a
//! slow or absent subscriber never blocks graftd.

use graft_schemas::{DisparityHeader, Limits, ServiceNames};
use graft_transport::ConnectError;
use graft_transport::{self as transport, EVENT_SAMPLE};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;

/// Why a result could not be published.
#[derive(Debug, Clone, thiserror::Error)]
pub enum PublishError {
    #[error("result of {len} values does not match {width}x{height}")]
    Size { len: usize, width: u32, height: u32 },
    #[error("cannot loan a result sample: {0}")]
    Loan(String),
    #[error("cannot send the result: {0}")]
    Send(String),
}

/// The disparity publisher and its event notifier.
pub struct ResultPublisher {
    publisher: Publisher<ipc::Service, [f32], DisparityHeader>,
    notifier: Notifier<ipc::Service>,
}

impl ResultPublisher {
    pub fn open(
        node: &Node<ipc::Service>,
        names: &ServiceNames,
        limits: &Limits,
    ) -> Result<Self, ConnectError> {
        let service = names.disparity();
        let pubsub = transport::open_disparity(node, &service)?;
        let events = transport::open_event(node, &service)?;
        let port = |port, e: String| ConnectError::Port { service: service.clone(), port, reason: e };
        // Sized for KITTI frames up front; larger frames grow the segment (power of two).
        let publisher = pubsub
            .publisher_builder()
            .initial_max_slice_len((1242 * 375).min(limits.max_disparity_len()))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| port("publisher", format!("{e:?}")))?;
        let notifier = events.notifier_builder().create().map_err(|e| port("notifier", format!("{e:?}")))?;
        Ok(Self { publisher, notifier })
    }

    /// Sends one result. `fill_header` runs last, right before the send, so it can stamp it.
    pub fn publish(
        &self,
        disparity: &[f32],
        mut header: DisparityHeader,
        fill_header: impl FnOnce(&mut DisparityHeader),
    ) -> Result<(), PublishError> {
        if disparity.len() != header.width as usize * header.height as usize {
            return Err(PublishError::Size {
                len: disparity.len(),
                width: header.width,
                height: header.height,
            });
        }
        let mut sample = self
            .publisher
            .loan_slice_uninit(disparity.len())
            .map_err(|e| PublishError::Loan(format!("{e:?}")))?;
        let mut sample_filled = {
            let s = sample.payload_mut();
            for (dst, src) in s.iter_mut().zip(disparity) {
                dst.write(*src);
            }
            // SAFETY: every element was written just above.
            unsafe { sample.assume_init() }
        };
        fill_header(&mut header);
        *sample_filled.user_header_mut() = header;
        sample_filled.send().map_err(|e| PublishError::Send(format!("{e:?}")))?;
        // A lost wake-up only delays subscribers to their next timeout; the result is sent.
        let _ = self.notifier.notify_with_custom_event_id(EVENT_SAMPLE);
        Ok(())
    }
}
