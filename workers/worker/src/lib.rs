//! The pipeline glue between frame sources, kernels and shards, and the worker roles around it.
//!
//! Kernels (`vega-geometry`, `vega-goals`, `vega-mppi`) are pure and know nothing of job specs or files;
//! this crate converts a [`vega_proto::spec::JobSpec`] into their parameter structs ([`convert`]), runs a
//! frame through them ([`pipeline::process_frame`]), and turns whole frame ranges into MCAP shards
//! ([`pipeline::run_shard`]), which is what `vega generate` and the cluster worker both call. [`lease`] is
//! the cluster worker's loop: lease a shard from the coordinator over Zenoh, run it, renew the lease with
//! progress, upload the finished shard.

pub mod convert;
pub mod lease;
pub mod pipeline;
pub mod split;

/// Errors of the worker crate. Bad *frames* are not errors: they become reject records in the shard.
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    /// The job's source cannot be opened or does not hold the requested frames.
    #[error("source: {0}")]
    Source(String),
    /// A job spec field does not convert into kernel parameters (the message names the field).
    #[error("job spec: {0}")]
    Spec(String),
    #[error("shard: {0}")]
    Shard(#[from] vega_shard::ShardError),
    #[error("io: {0}")]
    Io(String),
    #[error("cancelled")]
    Cancelled,
}
