//! VEGA-Bench shards: one MCAP file per shard (a frame range of a job), written by [`ShardWriter`], read back
//! by [`ShardReader`] with random access by frame id, and opened as a benchmark by [`Bench`] (one shard or a
//! directory of them), with the prediction format and the two baselines of VEGA-Bench.
//!
//! Key design decisions:
//! - **Two views of the same frame.** Every channel is protobuf. Foxglove well-known messages
//!   (`foxglove.CompressedImage`, `ImageAnnotations`, `Grid`, `SceneUpdate`, `FrameTransforms`) make a shard
//!   open as it is in Foxglove; the `vega.*` messages (`/vega/frame`, `/vega/goals`, `/vega/reject`) carry the
//!   training data exactly (f32 bit for bit). The reader rebuilds a [`FrameRecord`] from `/vega/frame`,
//!   `/vega/goals`, `/camera/image` and the two grids, and the round trip is exact.
//! - **Deterministic bytes.** Same records → byte-identical file and BLAKE3 digest: no wall clock, fixed
//!   library/profile strings, single-threaded zstd at a fixed level, channels registered in a fixed order,
//!   log time = publish time = `frame_id × 100 ms`, sequence = frame id.
//! - **Visible only when complete.** The writer writes `.shard-NNNNN.mcap.tmp`, fsyncs it, renames it to
//!   `shard-NNNNN.mcap` and fsyncs the directory; a reader never sees a partial shard under the final name.
//! - **Seek, don't scan.** The reader reads the footer, the summary (CRC-checked) and the per-chunk message
//!   indexes, then reads and decompresses only the chunk(s) holding the frame asked for (decompressed chunks cached within a byte budget, 64 MiB by default).
//!
//! Channels (all `protobuf`, registered in this order; see [`CHANNELS`]): `/camera/image`
//! (`foxglove.CompressedImage`, JPEG, frame `camera`), `/camera/goals` (`foxglove.ImageAnnotations`: goal
//! boxes, labels, projected waypoints, dropped detections in grey), `/bev/esdf` (`foxglove.Grid`, float32
//! field `esdf`), `/bev/classes` (`foxglove.Grid`, uint8 field `class`: 0 free, 1 occupied, 2 unknown),
//! `/scene/goals` (`foxglove.SceneUpdate`: a sphere and label per goal, a line strip per trajectory, frame
//! `robot`), `/tf` (`foxglove.FrameTransforms`: camera pose in `robot`), `/vega/frame` (`vega.FrameInfo`),
//! `/vega/goals` (`vega.FrameGoals`, the training data), `/vega/reject` (`vega.FrameReject`). An accepted
//! frame writes one message on each channel but `/vega/reject`; a rejected frame one on `/vega/reject`.
//!
//! Metadata: one MCAP metadata record named `vega.job` (see [`METADATA_NAME`]) with string values `format`
//! (`vega-shard`), `format_version` (`1`), `shard_index`, `frame_start` (inclusive), `frame_end`
//! (exclusive), `seed`, `source`, `software_version`, `models` (a JSON array of strings) and
//! `job_spec_toml` (the whole job spec). A second metadata record, `vega.items` (see
//! [`ITEMS_METADATA_NAME`]), written when the shard is finished, lists every accepted frame's goals and
//! their modalities (`version` `1`; `frames`: `ID:MASKS[/INDICES]` per frame, `;`-separated, ascending ids:
//! one digit per goal in index order, bit 0 text, bit 1 box, bit 2 waypoint, and the goals' indices,
//! comma-separated, when they are not `0..n`, as where detections were dropped), so that a training index of a dataset
//! is built from the summaries without decompressing a chunk ([`ShardReader::goal_modalities`]). It is
//! optional: shards written before it existed have none, and readers then scan `/vega/goals`.
//!
//! Grid layout: vega grids are x-major (`data[ix * ny + iy]`); Foxglove's `Grid` is row-major along its y
//! axis (row `iy`, column `ix`: `data[iy * nx + ix]`). The writer transposes into the Foxglove layout and the
//! reader transposes back; the grid's pose puts its corner at `(origin_x, origin_y, 0)` in frame `robot`.

mod bench;
mod convert;
pub mod evaluate;
pub mod metrics;
mod reader;
mod records;
mod writer;

pub use bench::{
    Bench, Prediction, StraightParams, baseline_reference, baseline_straight, read_predictions_jsonl, straight_line,
    write_predictions_jsonl,
};
pub use reader::{FrameModalities, ReadStats, ShardReader};
pub use records::{
    DroppedGoalRecord, FrameRecord, GoalKindRecord, GoalRecord, ModalityRecord, RejectRecord, ShardMeta,
    TrajectoryRecord, encode_jpeg,
};
pub use writer::{ShardInfo, ShardWriter};

use std::path::PathBuf;

/// Topic of the RGB image (`foxglove.CompressedImage`, JPEG, frame `camera`).
pub const TOPIC_IMAGE: &str = "/camera/image";
/// Topic of the goal boxes, labels and projected waypoints on the image (`foxglove.ImageAnnotations`).
pub const TOPIC_ANNOTATIONS: &str = "/camera/goals";
/// Topic of the signed ESDF (`foxglove.Grid`, float32 field `esdf`, frame `robot`).
pub const TOPIC_ESDF: &str = "/bev/esdf";
/// Topic of the visibility classes (`foxglove.Grid`, uint8 field `class`: 0 free, 1 occupied, 2 unknown).
pub const TOPIC_CLASSES: &str = "/bev/classes";
/// Topic of the goals and trajectories in 3D (`foxglove.SceneUpdate`, frame `robot`).
pub const TOPIC_SCENE: &str = "/scene/goals";
/// Topic of the camera pose in the robot frame (`foxglove.FrameTransforms`, parent `robot`, child `camera`).
pub const TOPIC_TF: &str = "/tf";
/// Topic of the frame's metadata (`vega.FrameInfo`).
pub const TOPIC_FRAME: &str = "/vega/frame";
/// Topic of the training data (`vega.FrameGoals`).
pub const TOPIC_GOALS: &str = "/vega/goals";
/// Topic of rejected frames (`vega.FrameReject`).
pub const TOPIC_REJECT: &str = "/vega/reject";

/// Every topic of a shard, in channel-registration order, with its schema name.
pub const CHANNELS: [(&str, &str); 9] = [
    (TOPIC_IMAGE, "foxglove.CompressedImage"),
    (TOPIC_ANNOTATIONS, "foxglove.ImageAnnotations"),
    (TOPIC_ESDF, "foxglove.Grid"),
    (TOPIC_CLASSES, "foxglove.Grid"),
    (TOPIC_SCENE, "foxglove.SceneUpdate"),
    (TOPIC_TF, "foxglove.FrameTransforms"),
    (TOPIC_FRAME, "vega.FrameInfo"),
    (TOPIC_GOALS, "vega.FrameGoals"),
    (TOPIC_REJECT, "vega.FrameReject"),
];

/// Messages an accepted frame writes (one on each channel but `/vega/reject`).
pub const MESSAGES_PER_FRAME: usize = 8;

/// Log time of a frame: `frame_id × 100 ms`, so Foxglove plays a shard frame by frame.
pub const FRAME_PERIOD_NS: u64 = 100_000_000;
/// Largest frame id whose log time fits in u64 nanoseconds and whose Foxglove timestamp fits in u32 seconds.
pub const MAX_FRAME_ID: u64 = (u32::MAX as u64) * 10;
/// Target uncompressed chunk size (4 MiB).
pub const CHUNK_SIZE: u64 = 4 << 20;
/// zstd level of the chunks (single-threaded, so the bytes do not depend on the machine).
pub const ZSTD_LEVEL: u32 = 3;
/// MCAP header `library` string (fixed: no version, no clock).
pub const MCAP_LIBRARY: &str = "vega-shard";
/// MCAP header `profile` string.
pub const MCAP_PROFILE: &str = "";
/// Name of the metadata record holding [`ShardMeta`].
pub const METADATA_NAME: &str = "vega.job";
/// Name of the metadata record listing each accepted frame's goal modalities (see the crate docs).
pub const ITEMS_METADATA_NAME: &str = "vega.items";
/// Format name and version written into the metadata record (`format`, `format_version`).
pub const FORMAT_NAME: &str = "vega-shard";
pub const FORMAT_VERSION: u32 = 1;
/// JPEG quality used by the pipeline for the stored RGB.
pub const DEFAULT_JPEG_QUALITY: u8 = 90;

/// `shard-NNNNN.mcap` (at least five digits).
pub fn shard_file_name(shard_index: u32) -> String {
    format!("shard-{shard_index:05}.mcap")
}

/// The errors of this crate. Every one names the file (or line) it is about.
#[derive(Debug, thiserror::Error)]
pub enum ShardError {
    #[error("I/O error on {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The file is not a complete, intact vega shard (bad magic, no footer/summary, CRC mismatch, bad index,
    /// undecodable message, ...).
    #[error("{path} is not a valid vega shard (truncated or corrupt?): {why}")]
    Corrupt { path: PathBuf, why: String },
    /// The MCAP writer failed.
    #[error("writing {path}: {why}")]
    Write { path: PathBuf, why: String },
    /// A record handed to the writer is inconsistent (lengths, order, range).
    #[error("invalid record{}: {why}", frame_id.map(|f| format!(" for frame {f}")).unwrap_or_default())]
    InvalidRecord { frame_id: Option<u64>, why: String },
    #[error("frame {frame_id}: image: {why}")]
    Image { frame_id: u64, why: String },
    #[error("{path}: BLAKE3 digest is {actual}, expected {expected}")]
    DigestMismatch { path: PathBuf, expected: String, actual: String },
    #[error("{path}: no shard-*.mcap files")]
    NoShards { path: PathBuf },
    #[error("frame {frame_id} is in both {first} and {second}")]
    DuplicateFrame { frame_id: u64, first: PathBuf, second: PathBuf },
    #[error("{path}:{line}: {why}")]
    Predictions { path: PathBuf, line: usize, why: String },
}

pub type Result<T, E = ShardError> = std::result::Result<T, E>;

pub(crate) fn io_err(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> ShardError + '_ {
    move |source| ShardError::Io { path: path.to_path_buf(), source }
}

