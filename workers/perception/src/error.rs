//! The crate's one error type.

use std::path::PathBuf;

/// Everything that can go wrong while opening a source or producing a frame. Every message names the
/// frame id and/or the file concerned and the reason, so a rejected frame can be explained to a user.
#[derive(Debug, thiserror::Error)]
pub enum PerceptionError {
    /// The source spec string (`synthetic[:SEED]`, `rgbd:MANIFEST`, `video:PATH@FPS`, …) could not be understood.
    #[error("bad source spec {spec:?}: {reason}")]
    BadSpec { spec: String, reason: String },

    /// Parameters out of their valid domain (zero resolution, negative noise, …).
    #[error("invalid parameters: {reason}")]
    InvalidParams { reason: String },

    /// The manifest file could not be read or parsed, or describes an inconsistent source.
    #[error("manifest {}: {reason}", path.display())]
    Manifest { path: PathBuf, reason: String },

    /// A file could not be read (missing, permissions, …).
    #[error("{}: cannot read {}: {source}", frame_label(*frame), path.display())]
    Io {
        frame: Option<u64>,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// A file was read but its content could not be decoded (corrupt PNG/JPEG, wrong pixel format).
    #[error("frame {frame}: cannot decode {}: {reason}", path.display())]
    Decode {
        frame: u64,
        path: PathBuf,
        reason: String,
    },

    /// An image's size disagrees with the intrinsics or with the other image of the frame.
    #[error(
        "frame {frame}: {what} {} is {actual_width}x{actual_height}, expected {expected_width}x{expected_height}",
        path.display()
    )]
    SizeMismatch {
        frame: u64,
        what: &'static str,
        path: PathBuf,
        expected_width: u32,
        expected_height: u32,
        actual_width: u32,
        actual_height: u32,
    },

    /// A detections file is malformed.
    #[error("frame {frame}: bad detections file {}: {reason}", path.display())]
    Detections {
        frame: u64,
        path: PathBuf,
        reason: String,
    },

    /// A video file could not be opened or one of its pictures decoded (`frame` None: at open).
    #[error("{}: video {}: {reason}", frame_label(*frame), path.display())]
    Video {
        frame: Option<u64>,
        path: PathBuf,
        reason: String,
    },

    /// The source gives RGB only (a video): it has no point map to make a frame from.
    #[error(
        "frame {frame}: `{spec}` gives RGB only, no depth or point map; pair it with a model: \
         `python:MODULE:FUNCTION@{spec}` (e.g. vega_bench.adapters.moge:infer), or `precomputed:DIR` whose \
         meta.json has \"rgb\": \"{spec}\""
    )]
    NoGeometry { frame: u64, spec: String },

    /// A model hosted by another crate (the `python:` source) failed on this frame or gave unusable output.
    #[error("frame {frame}: {spec}: {reason}")]
    Model { frame: u64, spec: String, reason: String },

    /// The requested frame id is not in the source.
    #[error("frame {id} is out of range: the source has {len} frames (ids 0..{len})")]
    FrameOutOfRange { id: u64, len: u64 },
}

fn frame_label(frame: Option<u64>) -> String {
    match frame {
        Some(id) => format!("frame {id}"),
        None => "source".to_string(),
    }
}
