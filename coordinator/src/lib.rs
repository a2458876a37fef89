//! The vega cluster coordinator: durable job state, shard planning, leases, retries, progress and the
//! shard store, served over Zenoh; plus the client library the CLI uses (submit, status, pull, cancel).
//!
//! Key design decision: one single-threaded state machine ([`state::State`], pure, no IO) owns all job
//! state; the server feeds it batches of requests and commits every durable change of a batch to redb in
//! one transaction *before* answering any request of that batch (group commit), so whatever a worker or
//! user was told survives a SIGKILL, and throughput does not pay one fsync per message. Lease deadlines and
//! progress are deliberately not durable: a restarted coordinator gives every in-flight lease a fresh
//! deadline. Everything that must arrive travels as a Zenoh query (the reply is the acknowledgement);
//! large payloads move in 1 MiB chunks, each BLAKE3-checked, and a shard becomes visible only once its whole
//! digest matched and it was fsynced and renamed into place.
//!
//! Modules: [`protocol`] (the wire types and keys of [`vega_proto::wire`], re-exported), [`state`] (state machine), [`store`] (redb schema),
//! [`server`] (the coordinator process), [`client`] (RPCs and pulls), [`net`] (Zenoh configs).

/// The job spec (`vega_proto::spec`), re-exported.
pub use vega_proto::spec;

pub mod client;
pub mod net;
pub mod protocol;
pub mod server;
pub mod state;
pub mod store;

pub use client::{Client, PullOutcome};
pub use server::{Coordinator, CoordinatorConfig};
pub use state::{DEFAULT_LEASE_MS, DEFAULT_MAX_ATTEMPTS};

/// Errors of the coordinator crate.
#[derive(Debug, thiserror::Error)]
pub enum CoordinatorError {
    /// Zenoh could not open a session, declare something or send a query.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// The redb store failed (the message says which record).
    #[error("state store: {0}")]
    Store(String),
    #[error("io: {0}")]
    Io(String),
    /// The coordinator answered with an error.
    #[error("coordinator: {0}")]
    Rpc(protocol::RpcError),
    /// No answer in time (coordinator unreachable?).
    #[error("timeout: {0}")]
    Timeout(String),
    /// A message did not parse.
    #[error("protocol: {0}")]
    Protocol(String),
    /// Bytes did not match their BLAKE3 digest.
    #[error("digest mismatch: {0}")]
    Digest(String),
    /// Bad configuration (flag or environment variable).
    #[error("config: {0}")]
    Config(String),
}

impl From<zenoh::Error> for CoordinatorError {
    fn from(e: zenoh::Error) -> Self {
        CoordinatorError::Zenoh(e.to_string())
    }
}
