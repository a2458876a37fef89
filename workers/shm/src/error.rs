//! The crate's one error type.

use std::time::Duration;

/// Everything that can go wrong handing frames through shared memory.
#[derive(Debug, thiserror::Error)]
pub enum ShmError {
    /// A frame to be sent does not fit the layout or the service's sizing.
    #[error("invalid frame {frame_id}: {reason}")]
    InvalidFrame { frame_id: u64, reason: String },
    /// A received payload failed validation (wrong magic/version, out-of-bounds section, bad UTF-8, …).
    #[error("corrupt frame payload: {0}")]
    Corrupt(String),
    /// An iceoryx2 call failed.
    #[error("iceoryx2 {op} failed: {detail}")]
    Ipc { op: &'static str, detail: String },
    /// The configuration is unusable (zero planners, a service name iceoryx2 rejects, …).
    #[error("invalid shm configuration: {0}")]
    Config(String),
    /// Another live perception process already serves this instance.
    #[error("a producer is already serving instance {instance:?}")]
    ProducerExists { instance: String },
    /// No producer appeared within the wait, or the producer went away (exited or died).
    #[error("the producer of instance {instance:?} is gone")]
    ProducerGone { instance: String },
    /// A bounded wait ran out. Nothing is lost: queued frames stay queued, held frames stay held.
    #[error("timed out after {waited:?} waiting for {what}")]
    Timeout { what: &'static str, waited: Duration },
    /// SIGINT/SIGTERM was received while waiting (iceoryx2's signal handling).
    #[error("interrupted by a termination signal")]
    Interrupted,
    /// A frame id was sent twice while the first copy is still queued or in flight.
    #[error("frame {0} is already queued or in flight")]
    DuplicateFrame(u64),
}

impl ShmError {
    pub(crate) fn ipc(op: &'static str, e: impl std::fmt::Debug) -> Self {
        ShmError::Ipc { op, detail: format!("{e:?}") }
    }
}
