//! A deterministic fake frame generator for tests, demos and the hand-off benchmark.
//!
//! Every value is a pure function of (frame id, pixel index): a receiver can regenerate the frame it
//! should have got and compare bit for bit. The "JPEG" is pseudo-random bytes of a JPEG's typical size
//! (the transport never decodes it); points include NaNs and masked pixels like a real point map.

use crate::frame::ShmFrame;
use crate::layout::{FrameView, RgbEncoding};

/// Typical size of a 640×480 JPEG at quality ~90, used by the benchmark.
pub const FAKE_JPEG_BYTES: usize = 60_000;

#[inline]
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The fake frame `id` of size `width`×`height` with a `jpeg_bytes`-byte pseudo-JPEG.
pub fn fake_frame(id: u64, width: u32, height: u32, jpeg_bytes: usize) -> ShmFrame {
    let n = width as usize * height as usize;
    let seed = mix(id ^ 0x005E_ED0F_FA4E);
    let (fx, fy) = (0.8 * width as f64, 0.8 * width as f64);
    let (cx, cy) = (0.5 * width as f64, 0.5 * height as f64);
    let mut points = Vec::with_capacity(n);
    let mut mask = Vec::with_capacity(n);
    for i in 0..n {
        let h = mix(seed ^ i as u64);
        let (u, v) = ((i % width as usize) as f64, (i / width as usize) as f64);
        let z = 0.5 + (h & 0xFFFF) as f64 / 4096.0;
        let p = if h >> 60 == 0 {
            [f32::NAN; 3]
        } else {
            [((u - cx) / fx * z) as f32, ((v - cy) / fy * z) as f32, z as f32]
        };
        points.push(p);
        mask.push(u8::from((h >> 56) & 0xF != 0));
    }
    let rgb = (0..jpeg_bytes)
        .map(|i| (mix(seed ^ 0xC0FFEE ^ ((i as u64) << 20)) >> 24) as u8)
        .collect();
    let labels = ["chair", "table", "potted plant", "door", "person — äöü"];
    let detections = (0..(id % 5 + 1))
        .map(|k| {
            let x = (mix(seed ^ k) % width.max(2) as u64) as f32;
            let y = (mix(seed ^ k ^ 1) % height.max(2) as u64) as f32;
            (format!("{} {k}", labels[(id as usize + k as usize) % labels.len()]), [x * 0.5, y * 0.5, x, y])
        })
        .collect();
    ShmFrame {
        id,
        timestamp_ns: 1_000_000_000 + id * 33_333_333,
        width,
        height,
        intrinsics: [fx, fy, cx, cy],
        points,
        mask: Some(mask),
        rgb,
        rgb_encoding: RgbEncoding::Jpeg,
        detections,
        context: std::sync::Arc::from(format!("fake context {}", id % 3).into_bytes()),
        context_digest: id % 3,
    }
}

/// Whether `view` carries exactly `frame` (bit for bit: NaNs compare by bits). `Err` names the first
/// difference.
pub fn compare(view: &FrameView<'_>, frame: &ShmFrame) -> Result<(), String> {
    let same_bits = |a: &[[f32; 3]], b: &[[f32; 3]]| -> bool {
        bytemuck::cast_slice::<[f32; 3], u8>(a) == bytemuck::cast_slice::<[f32; 3], u8>(b)
    };
    if view.id() != frame.id {
        return Err(format!("id {} != {}", view.id(), frame.id));
    }
    if view.timestamp_ns() != frame.timestamp_ns || view.width() != frame.width || view.height() != frame.height {
        return Err("timestamp or size differs".into());
    }
    if view.intrinsics().map(f64::to_bits) != frame.intrinsics.map(f64::to_bits) {
        return Err("intrinsics differ".into());
    }
    if !same_bits(view.points(), &frame.points) {
        return Err("points differ".into());
    }
    if view.mask() != frame.mask.as_deref() {
        return Err("mask differs".into());
    }
    if view.rgb() != frame.rgb.as_slice() || view.rgb_encoding() != frame.rgb_encoding {
        return Err("rgb differs".into());
    }
    let dets: Vec<(&str, [u32; 4])> = view.detections().map(|(l, b)| (l, b.map(f32::to_bits))).collect();
    let want: Vec<(&str, [u32; 4])> = frame.detections.iter().map(|(l, b)| (l.as_str(), b.map(f32::to_bits))).collect();
    if dets != want {
        return Err(format!("detections differ: {dets:?} != {want:?}"));
    }
    if view.context() != &frame.context[..] || view.context_digest() != frame.context_digest {
        return Err("context differs".into());
    }
    Ok(())
}
