//! Integration tests of the `vega` binary and the workspace, one module per topic.

/// Dependency direction of the crates (DESIGN.md's "must not depend on" column).
mod deps;

/// The single-host pipeline end to end through the binary.
mod cli;

/// The cluster: coordinator and workers as real processes over Zenoh on loopback, with SIGKILL / SIGSTOP.
mod cluster;

/// Real-input sources: `video:` and the `python:` model source through the binary.
mod sources;

/// Split worker roles (one perception + planner processes over iceoryx2) with real processes and SIGKILL.
mod roles;
