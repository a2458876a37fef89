//! vega-mppi integration tests: one module per topic.

mod common;

/// The float64 evaluator against a hand computation, and the f32 sampler against the evaluator.
mod cost;
/// Bit-identity across thread counts, backends and runs.
mod determinism;
/// Error handling for bad parameters and views.
mod errors;
/// Quality against the reference numpy implementation on its map and goals.
mod reference;
/// Planning on analytic maps: open floor, a wall to go around, unreachable goals.
mod scenarios;
