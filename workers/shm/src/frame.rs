//! The owned frame the perception side hands to [`crate::FrameProducer::send`].

use std::sync::Arc;

use crate::layout::{FrameParts, RgbEncoding};

/// One perception frame, owned (the producer keeps it until a planner acknowledges it, so it can be
/// redelivered if that planner dies).
#[derive(Clone, Debug, PartialEq)]
pub struct ShmFrame {
    pub id: u64,
    pub timestamp_ns: u64,
    pub width: u32,
    pub height: u32,
    /// fx, fy, cx, cy in pixels.
    pub intrinsics: [f64; 4],
    /// H×W points in the camera frame (OpenCV), row-major.
    pub points: Vec<[f32; 3]>,
    /// H×W validity mask (non-zero = valid), if the source has one.
    pub mask: Option<Vec<u8>>,
    /// JPEG bytes or raw RGB8, see `rgb_encoding`.
    pub rgb: Vec<u8>,
    pub rgb_encoding: RgbEncoding,
    /// (label, [x1, y1, x2, y2] in pixels); at most 64, labels at most 64 UTF-8 bytes.
    pub detections: Vec<(String, [f32; 4])>,
    /// Opaque bytes travelling with the frame (shared between the frames of one job, hence `Arc`).
    pub context: Arc<[u8]>,
    /// The caller's digest of `context` (echoed in the planner's ack).
    pub context_digest: u64,
}

impl ShmFrame {
    /// The borrowed form the encoder takes.
    pub fn parts(&self) -> FrameParts<'_> {
        FrameParts {
            id: self.id,
            timestamp_ns: self.timestamp_ns,
            width: self.width,
            height: self.height,
            intrinsics: self.intrinsics,
            points: &self.points,
            mask: self.mask.as_deref(),
            rgb: &self.rgb,
            rgb_encoding: self.rgb_encoding,
            detections: &self.detections,
            context: &self.context,
            context_digest: self.context_digest,
        }
    }
}
