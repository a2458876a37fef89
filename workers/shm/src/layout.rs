//! The `vega.PerceptionFrame.v1` payload: one perception frame as one contiguous, 64-byte aligned byte
//! block, readable in place.
//!
//! ```text
//! offset 0     FrameHeader (256 bytes, #[repr(C)], little-endian host layout)
//! 256          points   H×W×[f32; 3]   (camera frame, OpenCV), row-major
//! align 64     mask     H×W u8         (only when FLAG_HAS_MASK)
//! align 64     rgb      rgb_len bytes  (JPEG, or raw H×W×3 RGB8; see `RgbEncoding`)
//! align 64     detections  detection_count × DetectionRecord (84 bytes each, ≤ 64)
//! align 64     context  context_len bytes (opaque to this crate: the worker puts the job spec here)
//! align 64     end (= total_len)
//! ```
//!
//! Every section starts on a 64-byte boundary of the payload and iceoryx2 aligns the payload itself to
//! 64 bytes, so the point section can be viewed as `&[[f32; 3]]` with a checked `bytemuck` cast: the
//! planner's `PointMap` borrows the shared-memory bytes directly. The context section and its 64-bit
//! digest let a planner receive whatever it needs to process the frame (the job spec) with the frame
//! itself, so a redelivered frame is self-contained and a planner re-parses the spec only when the digest
//! changes. The layout is versioned three ways: the
//! iceoryx2 payload type name (`vega.PerceptionFrame.v2`, checked when a port opens the service), the
//! service name (which carries the same string) and the header's magic + version (checked per frame).

use std::mem::MaybeUninit;

use bytemuck::{Pod, Zeroable};
use vega_geometry::PointMap;

use crate::ShmError;

/// The payload type name; also the last component of every service name.
pub const FRAME_TYPE_NAME: &str = "vega.PerceptionFrame.v2";
/// The request header type name (planner → perception).
pub const REQUEST_TYPE_NAME: &str = "vega.FrameRequest.v2";
/// The request payload type name: the result bytes an ack carries (opaque to this crate).
pub const RESULT_TYPE_NAME: &str = "vega.FrameResult.v1";
/// `b"VEGAPFv2"` read as a little-endian u64.
pub const MAGIC: u64 = u64::from_le_bytes(*b"VEGAPFv2");
/// Layout version carried in the header.
pub const LAYOUT_VERSION: u32 = 2;
/// Largest context section (the job spec TOML is a few KB).
pub const MAX_CONTEXT_BYTES: usize = 1 << 20;
/// Most detections one frame carries.
pub const MAX_DETECTIONS: usize = 64;
/// Capacity of a detection label in UTF-8 bytes.
pub const LABEL_CAPACITY: usize = 64;
/// Alignment of the payload and of every section in it.
pub const SECTION_ALIGN: usize = 64;
/// Size of [`FrameHeader`].
pub const HEADER_BYTES: usize = 256;
/// Size of [`DetectionRecord`].
pub const DETECTION_BYTES: usize = 84;

/// Header flag: a mask section is present.
pub const FLAG_HAS_MASK: u32 = 1;

/// What a payload is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum PayloadKind {
    /// A perception frame.
    Frame = 1,
    /// The producer has no more frames: the planner should finish.
    End = 2,
    /// The producer processed a request that wanted no frame (an ack after `End`, or a goodbye; every
    /// earlier request of that planner was processed before it).
    Ack = 3,
}

impl PayloadKind {
    fn from_u32(v: u32) -> Option<Self> {
        match v {
            1 => Some(Self::Frame),
            2 => Some(Self::End),
            3 => Some(Self::Ack),
            _ => None,
        }
    }
}

/// How the colour image is stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum RgbEncoding {
    /// Encoded JPEG bytes (what a perception process usually has at hand).
    Jpeg = 1,
    /// Raw H×W×3 RGB8, row-major.
    Raw = 2,
}

/// The fixed header at offset 0 of every payload.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct FrameHeader {
    pub magic: u64,
    pub version: u32,
    /// [`PayloadKind`] as u32.
    pub kind: u32,
    pub frame_id: u64,
    pub timestamp_ns: u64,
    pub width: u32,
    pub height: u32,
    /// fx, fy, cx, cy in pixels.
    pub intrinsics: [f64; 4],
    /// Bytes of the whole payload that are meaningful (≤ the slice length).
    pub total_len: u64,
    pub points_offset: u64,
    pub mask_offset: u64,
    pub rgb_offset: u64,
    pub rgb_len: u64,
    pub detections_offset: u64,
    pub detection_count: u32,
    /// [`RgbEncoding`] as u32.
    pub rgb_encoding: u32,
    /// `FLAG_*` bits.
    pub flags: u32,
    /// 0 on first delivery, 1 on the first redelivery after a planner died, …
    pub delivery_attempt: u32,
    pub context_offset: u64,
    pub context_len: u64,
    /// The producer's digest of the context bytes (identifies the job the frame belongs to).
    pub context_digest: u64,
    pub reserved: [u64; 12],
}

const _: () = assert!(std::mem::size_of::<FrameHeader>() == HEADER_BYTES);

/// One detection: a box in pixels (x1, y1, x2, y2) and a UTF-8 label of at most 64 bytes.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct DetectionRecord {
    pub bbox: [f32; 4],
    pub label_len: u32,
    pub label: [u8; LABEL_CAPACITY],
}

const _: () = assert!(std::mem::size_of::<DetectionRecord>() == DETECTION_BYTES);

#[inline]
const fn align_up(x: usize) -> usize {
    (x + SECTION_ALIGN - 1) & !(SECTION_ALIGN - 1)
}

/// A frame to be sent, borrowed from wherever the perception side keeps it.
#[derive(Clone, Copy, Debug)]
pub struct FrameParts<'a> {
    pub id: u64,
    pub timestamp_ns: u64,
    pub width: u32,
    pub height: u32,
    /// fx, fy, cx, cy in pixels.
    pub intrinsics: [f64; 4],
    pub points: &'a [[f32; 3]],
    pub mask: Option<&'a [u8]>,
    pub rgb: &'a [u8],
    pub rgb_encoding: RgbEncoding,
    pub detections: &'a [(String, [f32; 4])],
    /// Opaque bytes travelling with the frame (at most [`MAX_CONTEXT_BYTES`]).
    pub context: &'a [u8],
    /// The caller's digest of `context`; echoed in the ack so a result is matched to the right job.
    pub context_digest: u64,
}

/// Byte offsets of one frame's sections.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SectionLayout {
    pub points_offset: usize,
    pub mask_offset: usize,
    pub rgb_offset: usize,
    pub detections_offset: usize,
    pub context_offset: usize,
    pub total_len: usize,
}

/// Where each section of a frame of this shape goes.
pub fn section_layout(pixels: usize, has_mask: bool, rgb_len: usize, detections: usize, context_len: usize) -> SectionLayout {
    let points_offset = HEADER_BYTES;
    let mask_offset = align_up(points_offset + pixels * 12);
    let rgb_offset = align_up(mask_offset + if has_mask { pixels } else { 0 });
    let detections_offset = align_up(rgb_offset + rgb_len);
    let context_offset = align_up(detections_offset + detections * DETECTION_BYTES);
    let total_len = align_up(context_offset + context_len);
    SectionLayout { points_offset, mask_offset, rgb_offset, detections_offset, context_offset, total_len }
}

/// The payload size of the largest frame a service must carry (what a service is sized for).
pub fn max_payload_bytes(max_width: u32, max_height: u32, max_rgb_bytes: usize, max_context_bytes: usize) -> usize {
    let pixels = max_width as usize * max_height as usize;
    section_layout(pixels, true, max_rgb_bytes, MAX_DETECTIONS, max_context_bytes).total_len
}

impl FrameParts<'_> {
    /// Checks the frame against the layout's limits; returns its section layout.
    pub fn validate(&self) -> Result<SectionLayout, ShmError> {
        let bad = |reason: String| ShmError::InvalidFrame { frame_id: self.id, reason };
        let pixels = (self.width as usize)
            .checked_mul(self.height as usize)
            .filter(|&p| p <= (1 << 28))
            .ok_or_else(|| bad(format!("{}×{} is too large", self.width, self.height)))?;
        if self.points.len() != pixels {
            return Err(bad(format!("{} points for {}×{} pixels", self.points.len(), self.width, self.height)));
        }
        if let Some(m) = self.mask
            && m.len() != pixels
        {
            return Err(bad(format!("mask has {} entries for {pixels} pixels", m.len())));
        }
        if self.rgb_encoding == RgbEncoding::Raw && self.rgb.len() != pixels * 3 {
            return Err(bad(format!("raw RGB has {} bytes for {pixels} pixels", self.rgb.len())));
        }
        if self.detections.len() > MAX_DETECTIONS {
            return Err(bad(format!("{} detections (at most {MAX_DETECTIONS})", self.detections.len())));
        }
        for (label, _) in self.detections {
            if label.len() > LABEL_CAPACITY {
                return Err(bad(format!("label {label:?} has {} bytes (at most {LABEL_CAPACITY})", label.len())));
            }
        }
        if self.context.len() > MAX_CONTEXT_BYTES {
            return Err(bad(format!("context of {} bytes (at most {MAX_CONTEXT_BYTES})", self.context.len())));
        }
        Ok(section_layout(pixels, self.mask.is_some(), self.rgb.len(), self.detections.len(), self.context.len()))
    }

    /// Writes the frame into `out` (at least `layout.total_len` bytes; bytes past it are left alone).
    /// Every byte of `out[..total_len]` is written, padding included (zeros).
    pub fn encode_into(&self, out: &mut [MaybeUninit<u8>], delivery_attempt: u32) -> Result<usize, ShmError> {
        let layout = self.validate()?;
        if out.len() < layout.total_len {
            return Err(ShmError::InvalidFrame {
                frame_id: self.id,
                reason: format!("needs {} payload bytes, the service carries {}", layout.total_len, out.len()),
            });
        }
        let header = FrameHeader {
            magic: MAGIC,
            version: LAYOUT_VERSION,
            kind: PayloadKind::Frame as u32,
            frame_id: self.id,
            timestamp_ns: self.timestamp_ns,
            width: self.width,
            height: self.height,
            intrinsics: self.intrinsics,
            total_len: layout.total_len as u64,
            points_offset: layout.points_offset as u64,
            mask_offset: layout.mask_offset as u64,
            rgb_offset: layout.rgb_offset as u64,
            rgb_len: self.rgb.len() as u64,
            detections_offset: layout.detections_offset as u64,
            detection_count: self.detections.len() as u32,
            rgb_encoding: self.rgb_encoding as u32,
            flags: if self.mask.is_some() { FLAG_HAS_MASK } else { 0 },
            delivery_attempt,
            context_offset: layout.context_offset as u64,
            context_len: self.context.len() as u64,
            context_digest: self.context_digest,
            reserved: [0; 12],
        };
        let mut w = Writer { out, pos: 0 };
        w.put(bytemuck::bytes_of(&header));
        w.put(bytemuck::cast_slice(self.points));
        w.pad_to(layout.mask_offset);
        if let Some(m) = self.mask {
            w.put(m);
        }
        w.pad_to(layout.rgb_offset);
        w.put(self.rgb);
        w.pad_to(layout.detections_offset);
        for (label, bbox) in self.detections {
            let mut rec = DetectionRecord { bbox: *bbox, label_len: label.len() as u32, label: [0; LABEL_CAPACITY] };
            rec.label[..label.len()].copy_from_slice(label.as_bytes());
            w.put(bytemuck::bytes_of(&rec));
        }
        w.pad_to(layout.context_offset);
        w.put(self.context);
        w.pad_to(layout.total_len);
        debug_assert_eq!(w.pos, layout.total_len);
        Ok(layout.total_len)
    }
}

/// Writes a header-only control payload (End / Ack); returns its length.
pub fn encode_control(out: &mut [MaybeUninit<u8>], kind: PayloadKind) -> Result<usize, ShmError> {
    if out.len() < HEADER_BYTES {
        return Err(ShmError::Config(format!("payload of {} bytes cannot hold a header", out.len())));
    }
    let header = FrameHeader {
        magic: MAGIC,
        version: LAYOUT_VERSION,
        kind: kind as u32,
        total_len: HEADER_BYTES as u64,
        ..Zeroable::zeroed()
    };
    let mut w = Writer { out, pos: 0 };
    w.put(bytemuck::bytes_of(&header));
    Ok(HEADER_BYTES)
}

/// Sequential writer over uninitialised memory: the positions it passes are exactly the initialised ones.
struct Writer<'o> {
    out: &'o mut [MaybeUninit<u8>],
    pos: usize,
}

impl Writer<'_> {
    #[inline]
    fn put(&mut self, bytes: &[u8]) {
        self.out[self.pos..self.pos + bytes.len()].write_copy_of_slice(bytes);
        self.pos += bytes.len();
    }
    #[inline]
    fn pad_to(&mut self, to: usize) {
        self.out[self.pos..to].fill(MaybeUninit::new(0));
        self.pos = to;
    }
}

/// Reads the header of a payload and checks its magic and version.
pub fn read_header(bytes: &[u8]) -> Result<(&FrameHeader, PayloadKind), ShmError> {
    let head = bytes
        .get(..HEADER_BYTES)
        .ok_or_else(|| ShmError::Corrupt(format!("payload of {} bytes is shorter than a header", bytes.len())))?;
    let header: &FrameHeader = bytemuck::try_from_bytes(head)
        .map_err(|e| ShmError::Corrupt(format!("header not readable in place: {e:?}")))?;
    if header.magic != MAGIC {
        return Err(ShmError::Corrupt(format!("bad magic {:#018x}", header.magic)));
    }
    if header.version != LAYOUT_VERSION {
        return Err(ShmError::Corrupt(format!("layout version {} (expected {LAYOUT_VERSION})", header.version)));
    }
    let kind = PayloadKind::from_u32(header.kind)
        .ok_or_else(|| ShmError::Corrupt(format!("unknown payload kind {}", header.kind)))?;
    Ok((header, kind))
}

/// A perception frame viewed in place (in shared memory, or in any byte buffer with the layout).
#[derive(Clone, Copy, Debug)]
pub struct FrameView<'a> {
    header: &'a FrameHeader,
    point_map: PointMap<'a>,
    rgb: &'a [u8],
    detections: &'a [DetectionRecord],
    context: &'a [u8],
}

fn section<'a>(bytes: &'a [u8], offset: u64, len: usize, what: &str) -> Result<&'a [u8], ShmError> {
    let start = usize::try_from(offset).map_err(|_| ShmError::Corrupt(format!("{what} offset {offset}")))?;
    start
        .checked_add(len)
        .and_then(|end| bytes.get(start..end))
        .ok_or_else(|| ShmError::Corrupt(format!("{what} section [{start}, +{len}) outside {} bytes", bytes.len())))
}

impl<'a> FrameView<'a> {
    /// Validates a frame payload and views it without copying.
    pub fn parse(bytes: &'a [u8]) -> Result<Self, ShmError> {
        let (header, kind) = read_header(bytes)?;
        if kind != PayloadKind::Frame {
            return Err(ShmError::Corrupt(format!("payload is {kind:?}, not a frame")));
        }
        let total = usize::try_from(header.total_len).unwrap_or(usize::MAX);
        let bytes = bytes
            .get(..total)
            .ok_or_else(|| ShmError::Corrupt(format!("total_len {total} exceeds the {}-byte payload", bytes.len())))?;
        let pixels = (header.width as usize)
            .checked_mul(header.height as usize)
            .filter(|&p| p <= (1 << 28))
            .ok_or_else(|| ShmError::Corrupt(format!("{}×{} frame", header.width, header.height)))?;
        let pts = section(bytes, header.points_offset, pixels * 12, "points")?;
        let points: &[[f32; 3]] = bytemuck::try_cast_slice(pts)
            .map_err(|e| ShmError::Corrupt(format!("points not viewable in place: {e:?}")))?;
        let mask = if header.flags & FLAG_HAS_MASK != 0 {
            Some(section(bytes, header.mask_offset, pixels, "mask")?)
        } else {
            None
        };
        let rgb_len = usize::try_from(header.rgb_len).map_err(|_| ShmError::Corrupt("rgb_len".into()))?;
        let rgb = section(bytes, header.rgb_offset, rgb_len, "rgb")?;
        match header.rgb_encoding {
            x if x == RgbEncoding::Jpeg as u32 => {}
            x if x == RgbEncoding::Raw as u32 => {
                if rgb_len != pixels * 3 {
                    return Err(ShmError::Corrupt(format!("raw RGB of {rgb_len} bytes for {pixels} pixels")));
                }
            }
            x => return Err(ShmError::Corrupt(format!("unknown rgb encoding {x}"))),
        }
        let n = header.detection_count as usize;
        if n > MAX_DETECTIONS {
            return Err(ShmError::Corrupt(format!("{n} detections")));
        }
        let det = section(bytes, header.detections_offset, n * DETECTION_BYTES, "detections")?;
        let detections: &[DetectionRecord] = bytemuck::try_cast_slice(det)
            .map_err(|e| ShmError::Corrupt(format!("detections not viewable in place: {e:?}")))?;
        for d in detections {
            let len = d.label_len as usize;
            let label = d.label.get(..len).ok_or_else(|| ShmError::Corrupt(format!("label length {len}")))?;
            std::str::from_utf8(label).map_err(|e| ShmError::Corrupt(format!("label is not UTF-8: {e}")))?;
        }
        let context_len = usize::try_from(header.context_len)
            .ok()
            .filter(|&n| n <= MAX_CONTEXT_BYTES)
            .ok_or_else(|| ShmError::Corrupt(format!("context_len {}", header.context_len)))?;
        let context = section(bytes, header.context_offset, context_len, "context")?;
        let point_map = PointMap::new(header.width as usize, header.height as usize, points, mask)
            .map_err(|e| ShmError::Corrupt(format!("point map: {e}")))?;
        Ok(Self { header, point_map, rgb, detections, context })
    }

    pub fn header(&self) -> &'a FrameHeader {
        self.header
    }
    pub fn id(&self) -> u64 {
        self.header.frame_id
    }
    pub fn timestamp_ns(&self) -> u64 {
        self.header.timestamp_ns
    }
    pub fn width(&self) -> u32 {
        self.header.width
    }
    pub fn height(&self) -> u32 {
        self.header.height
    }
    /// fx, fy, cx, cy in pixels.
    pub fn intrinsics(&self) -> [f64; 4] {
        self.header.intrinsics
    }
    /// 0 on first delivery; n after the frame's n-th redelivery.
    pub fn delivery_attempt(&self) -> u32 {
        self.header.delivery_attempt
    }
    /// The H×W point map, borrowed from the payload (no copy).
    pub fn points(&self) -> &'a [[f32; 3]] {
        self.point_map.points()
    }
    pub fn mask(&self) -> Option<&'a [u8]> {
        self.point_map.mask()
    }
    /// The point map as the geometry kernels take it, borrowing the payload (no copy).
    pub fn point_map(&self) -> PointMap<'a> {
        self.point_map
    }
    pub fn rgb(&self) -> &'a [u8] {
        self.rgb
    }
    pub fn rgb_encoding(&self) -> RgbEncoding {
        if self.header.rgb_encoding == RgbEncoding::Raw as u32 { RgbEncoding::Raw } else { RgbEncoding::Jpeg }
    }
    /// JPEG bytes, when the colour image is JPEG-encoded.
    pub fn jpeg(&self) -> Option<&'a [u8]> {
        (self.rgb_encoding() == RgbEncoding::Jpeg).then_some(self.rgb)
    }
    pub fn detection_count(&self) -> usize {
        self.detections.len()
    }
    /// Detections as (label, box x1 y1 x2 y2 in pixels), borrowed.
    pub fn detections(&self) -> impl ExactSizeIterator<Item = (&'a str, [f32; 4])> + 'a {
        self.detections.iter().map(|d| {
            let label = d.label.get(..d.label_len as usize).unwrap_or(&[]);
            (std::str::from_utf8(label).unwrap_or(""), d.bbox)
        })
    }
    /// Detections as the pipeline's `FrameInput::detections` takes them (allocates the labels).
    pub fn detections_owned(&self) -> Vec<(String, [f32; 4])> {
        self.detections().map(|(l, b)| (l.to_string(), b)).collect()
    }
    /// The context bytes the producer attached (the job spec, for the worker), borrowed.
    pub fn context(&self) -> &'a [u8] {
        self.context
    }
    /// The producer's digest of [`Self::context`].
    pub fn context_digest(&self) -> u64 {
        self.header.context_digest
    }
    /// The address range of the payload bytes the view borrows (for zero-copy checks).
    pub fn points_ptr_range(&self) -> std::ops::Range<usize> {
        let points = self.point_map.points();
        let start = points.as_ptr() as usize;
        start..start + std::mem::size_of_val(points)
    }
}

impl FrameParts<'_> {
    /// Encodes the frame into `out` (cleared and reused: no allocation once it has grown), returning the
    /// payload length. This is the in-process copy the shared-memory hand-off is compared against, and
    /// the bytes a network transport (e.g. Zenoh) would carry.
    #[allow(unsafe_code)]
    pub fn encode_to_vec(&self, out: &mut Vec<u8>) -> Result<usize, ShmError> {
        let total = self.validate()?.total_len;
        out.clear();
        out.reserve(total);
        let n = self.encode_into(&mut out.spare_capacity_mut()[..total], 0)?;
        // SAFETY: `encode_into` initialised every byte of `spare_capacity_mut()[..total]` (it writes the
        // sections and zero-fills all padding up to total_len) and `total` ≤ capacity after `reserve`.
        unsafe { out.set_len(n) };
        Ok(n)
    }
}
