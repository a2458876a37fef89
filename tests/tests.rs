//! Integration tests of the `vega` binary and the workspace, one module per topic.

/// Dependency direction of the crates (DESIGN.md's "must not depend on" column).
mod deps;

/// The single-host pipeline end to end through the binary.
mod cli;

/// The cluster: coordinator and workers as real processes over Zenoh on loopback, with SIGKILL / SIGSTOP.
mod cluster;
