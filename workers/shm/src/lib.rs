//! `vega-shm`: zero-copy hand-off of perception frames to planner processes on one host, over iceoryx2.
//!
//! Key design decision: **planners pull**. The perception process is the only server of an iceoryx2
//! request-response service (`vega/shm/<instance>/vega.PerceptionFrame.v2`); each planner keeps a few
//! requests outstanding and every request is answered with one frame, written once into the server's
//! shared-memory segment and read in place by the planner (`FrameView::point_map` borrows the segment).
//! Pulling gives load balancing (frames go to whoever is ready), backpressure (the producer blocks when no
//! planner asks; nothing is dropped) and a natural place for acks: the next request carries the ack of the
//! last frame *and its result* (opaque bytes), so results travel back on the same service, and a frame is
//! done exactly when its result is in. Each frame carries an opaque context (the job spec) with its
//! digest, so frames are self-contained and a redelivered one needs nothing else. The producer keeps each unacknowledged frame and redelivers it when iceoryx2's dead-node
//! detection says its planner is gone. See [`transport`] for the protocol and [`layout`] for the bytes.
//!
//! This is the workspace's one crate with `unsafe`, each use with a `SAFETY:` comment: in `transport`
//! (module-level allow) the iceoryx2 derive (`ZeroCopySend`), viewing a loan's words as bytes and
//! `assume_init` after the encoder wrote every byte; in `layout` (one function) `Vec::set_len` after the
//! encoder initialised the spare capacity. Reading needs none: `bytemuck`'s checked casts view the
//! payload in place.

mod bench;
mod error;
pub mod fake;
mod frame;
pub mod layout;
pub mod transport;

pub use bench::{HandoffBenchParams, HandoffReport, bench_handoff};
pub use error::ShmError;
pub use frame::ShmFrame;
pub use layout::{FRAME_TYPE_NAME, FrameHeader, FrameParts, FrameView, PayloadKind, RgbEncoding};
pub use transport::{
    ConsumerStats, FrameConsumer, FrameProducer, FrameResult, Next, ProducerStats, ReceivedFrame, ShmConfig,
};
