//! Rust errors → Python exceptions. Shard errors become [`VegaError`] (an `OSError`) carrying the path and
//! the reason; bad arguments become `ValueError`.

use std::path::Path;

use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use vega_shard::ShardError;

pyo3::create_exception!(
    vega_bench,
    VegaError,
    PyOSError,
    "A VEGA-Bench shard could not be opened or read (missing, truncated or corrupt file, bad predictions \
     file). A subclass of OSError; `str(e)` names the file and the reason, and the attributes `path` (str or \
     None) and `reason` (str) hold them separately."
);

/// The file an error is about, and the reason without the file name.
fn path_and_reason(e: &ShardError) -> (Option<&Path>, String) {
    match e {
        ShardError::Io { path, source } => (Some(path), source.to_string()),
        ShardError::Corrupt { path, why } => (Some(path), format!("not a valid vega shard (truncated or corrupt?): {why}")),
        ShardError::Write { path, why } => (Some(path), why.clone()),
        ShardError::DigestMismatch { path, expected, actual } => {
            (Some(path), format!("BLAKE3 digest is {actual}, expected {expected}"))
        }
        ShardError::NoShards { path } => (Some(path), "no shard-*.mcap files".to_string()),
        ShardError::DuplicateFrame { frame_id, first, second } => {
            (Some(second), format!("frame {frame_id} is also in {}", first.display()))
        }
        ShardError::Predictions { path, line, why } => (Some(path), format!("line {line}: {why}")),
        other => (None, other.to_string()),
    }
}

/// A shard error as a `VegaError`. `context` is the file the caller was reading, named in the message when
/// the error itself names none (an undecodable image, an invalid record).
pub fn shard_err(py: Python<'_>, e: ShardError, context: Option<&Path>) -> PyErr {
    let (path, reason) = path_and_reason(&e);
    let path = path.or(context);
    let message = match (path, &e) {
        // These messages already start with the path.
        (_, ShardError::Io { .. } | ShardError::Corrupt { .. } | ShardError::NoShards { .. })
        | (_, ShardError::Predictions { .. } | ShardError::DigestMismatch { .. } | ShardError::Write { .. }) => {
            e.to_string()
        }
        (Some(p), _) => format!("{}: {e}", p.display()),
        (None, _) => e.to_string(),
    };
    let err = VegaError::new_err(message);
    let value = err.value(py);
    // Setting attributes on a fresh exception instance cannot fail in practice; if it ever does, the
    // message still carries everything, so the error is not replaced by a secondary one.
    let _ = value.setattr("path", path.map(|p| p.to_string_lossy().into_owned()));
    let _ = value.setattr("reason", reason);
    if let ShardError::Io { source, .. } = &e
        && let Some(code) = source.raw_os_error()
    {
        let _ = value.setattr("errno", code);
    }
    err
}

/// A `ValueError` with `message`.
pub fn value_err(message: impl Into<String>) -> PyErr {
    PyValueError::new_err(message.into())
}
