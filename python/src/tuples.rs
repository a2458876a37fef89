//! The paper's training tuples `(I_t, g_j, m_j, y_j)` of whole frames, built without the GIL: one decoded
//! (resized, planar) image per frame and every (goal, modality) item of the frame stacked into arrays.
//! `vega_bench.torch.VegaDataset` indexes these per item (views) or gathers them per batch.
//!
//! Frames are read, decoded, resized and converted in parallel on scoped threads (one `ImageDecoder`
//! each, from a process-wide pool, so its image buffers are reused across calls), taking frames in input
//! order; the shard readers cache decompressed chunks within a byte budget
//! ([`ChunkBudget`]) and decompress a chunk once when several threads want it.

use fast_image_resize as fir;
use numpy::IntoPyArray;
use numpy::ndarray::{Array1, Array2, Array3};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use vega_shard::{Bench, FrameRecord, ModalityRecord, ShardError};

use crate::errors::value_err;

/// Largest image side `image_size` may ask for.
pub const MAX_IMAGE_SIDE: u32 = 16_384;

/// Checks a requested `(height, width)`.
pub fn check_image_size(size: Option<(u32, u32)>) -> PyResult<()> {
    if let Some((h, w)) = size
        && (h == 0 || w == 0 || h > MAX_IMAGE_SIDE || w > MAX_IMAGE_SIDE)
    {
        return Err(value_err(format!("image_size must be (height, width) in 1..={MAX_IMAGE_SIDE}, got ({h}, {w})")));
    }
    Ok(())
}

/// Integer id of a modality: 0 text, 1 box, 2 wp (the paper's order).
pub fn modality_id(m: ModalityRecord) -> u8 {
    match m {
        ModalityRecord::Text => 0,
        ModalityRecord::Box => 1,
        ModalityRecord::Waypoint => 2,
    }
}

/// Interleaved RGB (H×W×3) → planar (3×H×W), SIMD where the CPU has it ([`crate::planar`]). Pixels
/// `px` does not hold stay zero.
pub fn to_planar(px: &[u8], n_pixels: usize) -> Vec<u8> {
    if let Some(out) = crate::planar::to_planar_exact(px, n_pixels) {
        return out;
    }
    // A short buffer (never from the decoder, which checks the size): the pixels it holds, zeros after.
    let mut out = vec![0u8; 3 * n_pixels];
    for (i, p) in px.chunks_exact(3).take(n_pixels).enumerate() {
        out[i] = p[0];
        out[n_pixels + i] = p[1];
        out[2 * n_pixels + i] = p[2];
    }
    out
}

/// Resizes an interleaved RGB image `w`×`h` to `nw`×`nh`: separable bilinear (triangle) convolution whose
/// support widens with the reduction (antialiased, as Pillow's `BILINEAR` and torch's
/// `interpolate(mode="bilinear", antialias=True)`), SIMD where the CPU has it.
pub fn resize_rgb(
    resizer: &mut fir::Resizer,
    px: Vec<u8>,
    (w, h): (u32, u32),
    (nw, nh): (u32, u32),
) -> Result<Vec<u8>, String> {
    if (w, h) == (nw, nh) {
        return Ok(px);
    }
    let mut out = vec![0u8; nw as usize * nh as usize * 3];
    resize_into(resizer, &px, (w, h), &mut out, (nw, nh))?;
    Ok(out)
}

/// [`resize_rgb`] from and into borrowed buffers (`dst` must hold `nw`×`nh`×3 bytes).
pub fn resize_into(
    resizer: &mut fir::Resizer,
    src: &[u8],
    (w, h): (u32, u32),
    dst: &mut [u8],
    (nw, nh): (u32, u32),
) -> Result<(), String> {
    let src = fir::images::ImageRef::new(w, h, src, fir::PixelType::U8x3).map_err(|e| format!("image buffer: {e}"))?;
    let mut dst =
        fir::images::Image::from_slice_u8(nw, nh, dst, fir::PixelType::U8x3).map_err(|e| format!("output buffer: {e}"))?;
    let opts = fir::ResizeOptions::new().resize_alg(fir::ResizeAlg::Convolution(fir::FilterType::Bilinear));
    resizer.resize(&src, &mut dst, &opts).map_err(|e| format!("resize to {nw}x{nh}: {e}"))
}

/// Per-thread image state: the resizer's scratch and the interleaved images of the last frame, reused
/// frame after frame (a fresh 1 MB buffer per frame cost its page faults every time: about a tenth of
/// a frame's build).
#[derive(Default)]
pub struct ImageDecoder {
    pub resizer: fir::Resizer,
    /// The last frame decoded, interleaved, at the stored size.
    full: Vec<u8>,
    /// The last frame resized, interleaved.
    resized: Vec<u8>,
}

/// Decoders (with their buffers) kept between calls of [`build_many`], whose threads live for one call.
static DECODERS: std::sync::Mutex<Vec<ImageDecoder>> = std::sync::Mutex::new(Vec::new());

impl ImageDecoder {
    /// A decoder from the process's pool (or a new one); [`Self::release`] returns it.
    pub fn pooled() -> ImageDecoder {
        DECODERS.lock().unwrap_or_else(|p| p.into_inner()).pop().unwrap_or_default()
    }

    /// Returns a decoder to the pool (which keeps at most 8).
    pub fn release(self) {
        let mut pool = DECODERS.lock().unwrap_or_else(|p| p.into_inner());
        if pool.len() < 8 {
            pool.push(self);
        }
    }

    /// The frame's JPEG decoded to `(pixels H×W×3, height, width)` at full resolution (zune-jpeg through
    /// `image`), resized to `size = (height, width)` when given.
    pub fn decode(&mut self, record: &FrameRecord, size: Option<(u32, u32)>) -> Result<(Vec<u8>, usize, usize), ShardError> {
        let (w, h) = (record.width, record.height);
        let (nh, nw) = size.unwrap_or((h, w));
        let out = resize_rgb(&mut self.resizer, record.decode_rgb()?, (w, h), (nw, nh))
            .map_err(|why| ShardError::Image { frame_id: record.frame_id, why })?;
        Ok((out, nh as usize, nw as usize))
    }

    /// [`Self::decode`], planar (3×H×W): the same pixels, decoded and resized in this decoder's buffers,
    /// the planar image the one allocation.
    pub fn decode_planar(
        &mut self,
        record: &FrameRecord,
        size: Option<(u32, u32)>,
    ) -> Result<(Vec<u8>, usize, usize), ShardError> {
        let (w, h) = (record.width, record.height);
        let (nh, nw) = size.unwrap_or((h, w));
        record.decode_rgb_into(&mut self.full)?;
        let px: &[u8] = if (nw, nh) == (w, h) {
            &self.full
        } else {
            self.resized.resize(nw as usize * nh as usize * 3, 0);
            resize_into(&mut self.resizer, &self.full, (w, h), &mut self.resized, (nw, nh))
                .map_err(|why| ShardError::Image { frame_id: record.frame_id, why })?;
            &self.resized
        };
        let (nh, nw) = (nh as usize, nw as usize);
        Ok((to_planar(px, nh * nw), nh, nw))
    }
}

/// What to build for each frame.
#[derive(Clone, Debug)]
pub struct TupleSpec {
    /// Items are made for these modalities only (in the goal's own modality order).
    pub modalities: Vec<ModalityRecord>,
    /// `(height, width)` of the image; `None`: the stored size.
    pub image_size: Option<(u32, u32)>,
    /// Keep every `traj_stride`-th point of the 100 Hz path (≥ 1).
    pub traj_stride: usize,
    /// Decode the image at all.
    pub image: bool,
    /// Hand over the ESDF.
    pub esdf: bool,
}

/// Every item of one frame, stacked; K items, trajectories padded to the longest with their last point.
#[derive(Clone, Debug)]
pub struct FrameTuples {
    pub frame_id: u64,
    pub width: u32,
    pub height: u32,
    /// Planar 3×H×W pixels, H, W.
    pub image: Option<(Vec<u8>, usize, usize)>,
    pub goal_index: Vec<i64>,
    pub modality: Vec<i64>,
    pub text: Vec<String>,
    /// K×4 `(x1, y1, x2, y2)` in pixels of the (resized) image, zeros unless a box item.
    pub boxes: Vec<f32>,
    /// K×2 goal `(x, y)` for waypoint items, zeros otherwise.
    pub waypoint: Vec<f32>,
    /// K×2 goal `(x, y)` whatever the modality.
    pub goal_position: Vec<f32>,
    /// K×T×2 subsampled paths.
    pub trajectory: Vec<f32>,
    pub trajectory_len: Vec<i64>,
    pub t_max: usize,
    /// `(data, nx, ny)`, x-major.
    pub esdf: Option<(Vec<f32>, usize, usize)>,
}

/// Builds the tuples of one frame (the image included): the GIL-free work of one frame.
pub fn frame_tuples(dec: &mut ImageDecoder, record: FrameRecord, spec: &TupleSpec) -> Result<FrameTuples, ShardError> {
    let image = if spec.image {
        Some(dec.decode_planar(&record, spec.image_size)?)
    } else {
        None
    };
    let (out_h, out_w) = spec.image_size.unwrap_or((record.height, record.width));
    // The same arithmetic as scaling in Python: f64 ratio and product, then f32.
    let sx = out_w as f64 / record.width.max(1) as f64;
    let sy = out_h as f64 / record.height.max(1) as f64;
    let stride = spec.traj_stride.max(1);

    let n_items: usize = record
        .goals
        .iter()
        .map(|g| g.modalities().iter().filter(|m| spec.modalities.contains(m)).count())
        .sum();
    let mut t = FrameTuples {
        frame_id: record.frame_id,
        width: record.width,
        height: record.height,
        image,
        goal_index: Vec::with_capacity(n_items),
        modality: Vec::with_capacity(n_items),
        text: Vec::with_capacity(n_items),
        boxes: Vec::with_capacity(4 * n_items),
        waypoint: Vec::with_capacity(2 * n_items),
        goal_position: Vec::with_capacity(2 * n_items),
        trajectory: Vec::new(),
        trajectory_len: Vec::with_capacity(n_items),
        t_max: 0,
        esdf: None,
    };
    let mut paths: Vec<&[[f32; 2]]> = Vec::with_capacity(n_items);
    for (g, traj) in record.goals.iter().zip(&record.trajectories) {
        if traj.goal_index != g.index {
            return Err(ShardError::InvalidRecord {
                frame_id: Some(record.frame_id),
                why: format!("trajectory {} stored with goal {}", traj.goal_index, g.index),
            });
        }
        for m in g.modalities() {
            if !spec.modalities.contains(&m) {
                continue;
            }
            t.goal_index.push(i64::from(g.index));
            t.modality.push(i64::from(modality_id(m)));
            t.text.push(match m {
                ModalityRecord::Text => g.label.clone().unwrap_or_default(),
                _ => String::new(),
            });
            match (m, g.bbox) {
                (ModalityRecord::Box, Some(b)) => t.boxes.extend([
                    (b[0] as f64 * sx) as f32,
                    (b[1] as f64 * sy) as f32,
                    (b[2] as f64 * sx) as f32,
                    (b[3] as f64 * sy) as f32,
                ]),
                _ => t.boxes.extend([0.0; 4]),
            }
            match m {
                ModalityRecord::Waypoint => t.waypoint.extend(g.waypoint),
                _ => t.waypoint.extend([0.0; 2]),
            }
            t.goal_position.extend(g.waypoint);
            let n = traj.path_100hz.len().div_ceil(stride);
            t.trajectory_len.push(n as i64);
            t.t_max = t.t_max.max(n);
            paths.push(&traj.path_100hz);
        }
    }
    t.trajectory.reserve_exact(n_items * t.t_max * 2);
    for path in paths {
        let kept = path.iter().step_by(stride);
        let n = kept.len();
        for p in kept {
            t.trajectory.extend(p);
        }
        // Pad with the last point (zeros for an empty path), as `collate` pads a batch.
        let last = if n > 0 { path[(n - 1) * stride] } else { [0.0; 2] };
        for _ in n..t.t_max {
            t.trajectory.extend(last);
        }
    }
    if spec.esdf {
        let s = record.esdf.spec;
        t.esdf = Some((record.esdf.data, s.nx, s.ny));
    }
    Ok(t)
}

/// Decompressed chunks kept across the shards of a bench, in bytes, for shuffled access: each reader
/// gets this budget, and when the shards together hold more the least recently read shards drop theirs
/// (`vega_shard::Bench::read_frame` keeps one shard's chunks only, which thrashes when a shuffled epoch
/// moves between shards).
pub struct ChunkBudget {
    bytes: std::sync::atomic::AtomicUsize,
    /// Shard positions, most recently read first.
    recent: std::sync::Mutex<Vec<usize>>,
}

impl ChunkBudget {
    pub fn new(bytes: usize) -> ChunkBudget {
        ChunkBudget { bytes: bytes.into(), recent: std::sync::Mutex::new(Vec::new()) }
    }

    pub fn bytes(&self) -> usize {
        self.bytes.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Changes the budget (takes effect at the next read).
    pub fn set_bytes(&self, bytes: usize) {
        self.bytes.store(bytes, std::sync::atomic::Ordering::Relaxed);
    }

    /// The accepted frame `frame_id` of `bench` (`None` when it holds no such frame), within the budget.
    pub fn read_frame(&self, bench: &Bench, frame_id: u64) -> Result<Option<FrameRecord>, ShardError> {
        self.read_frame_parts(bench, frame_id, true)
    }

    /// [`Self::read_frame`]; `grids = false` leaves the ESDF and class grids out (empty `data`).
    pub fn read_frame_parts(&self, bench: &Bench, frame_id: u64, grids: bool) -> Result<Option<FrameRecord>, ShardError> {
        let Some(reader) = bench.shard_of(frame_id) else { return Ok(None) };
        self.apply(reader);
        let rec = reader.read_frame_parts(frame_id, grids)?;
        self.note_use(bench, reader);
        Ok(rec)
    }

    /// Decompresses the chunks of frame `frame_id` ahead of its read, within the budget, without waiting
    /// for a chunk another thread decompresses (`ShardReader::prefetch_frame`).
    pub fn prefetch(&self, bench: &Bench, frame_id: u64, grids: bool) -> Result<(), ShardError> {
        let Some(reader) = bench.shard_of(frame_id) else { return Ok(()) };
        self.apply(reader);
        reader.prefetch_frame(frame_id, grids)?;
        self.note_use(bench, reader);
        Ok(())
    }

    /// Gives `reader` the current budget.
    fn apply(&self, reader: &vega_shard::ShardReader) {
        let budget = self.bytes();
        if reader.chunk_cache_bytes() != budget {
            reader.set_chunk_cache_bytes(budget);
        }
    }

    /// Marks `reader` the most recently read shard and drops the chunks of the least recently read ones
    /// beyond the budget.
    fn note_use(&self, bench: &Bench, reader: &vega_shard::ShardReader) {
        let budget = self.bytes();
        let shards = bench.shards();
        let Some(k) = shards.iter().position(|s| std::ptr::eq(s, reader)) else { return };
        let mut recent = self.recent.lock().unwrap_or_else(|p| p.into_inner());
        if recent.first() != Some(&k) {
            recent.retain(|&j| j != k);
            recent.insert(0, k);
        }
        let mut total: usize = recent.iter().map(|&j| shards[j].cached_bytes()).sum();
        while total > budget && recent.len() > 1 {
            if let Some(j) = recent.pop() {
                total -= shards[j].cached_bytes().min(total);
                shards[j].clear_cache();
            }
        }
    }
}

/// Reads frame `frame_id` and builds its tuples (`None` when the bench does not hold it).
pub fn build_one(
    dec: &mut ImageDecoder,
    bench: &Bench,
    budget: &ChunkBudget,
    frame_id: u64,
    spec: &TupleSpec,
) -> Result<Option<FrameTuples>, ShardError> {
    match budget.read_frame_parts(bench, frame_id, spec.esdf)? {
        None => Ok(None),
        Some(rec) => frame_tuples(dec, rec, spec).map(Some),
    }
}

/// Reads and builds the tuples of `frame_ids` on up to `threads` threads (each reads a frame, decodes it
/// and builds its arrays, taking the next frame in input order when done; threads wanting the same
/// compressed chunk share one decompression). Results in input order; `None` for a frame the bench does
/// not hold; the error of the first failing frame (in input order) otherwise.
pub fn build_many(
    bench: &Bench,
    budget: &ChunkBudget,
    frame_ids: &[u64],
    spec: &TupleSpec,
    threads: usize,
) -> Result<Vec<Option<FrameTuples>>, (u64, ShardError)> {
    build_each(bench, budget, frame_ids, spec, threads).into_iter().zip(frame_ids).map(|(r, &id)| r.map_err(|e| (id, e))).collect()
}

/// [`build_many`], every frame's own outcome.
pub fn build_each(
    bench: &Bench,
    budget: &ChunkBudget,
    frame_ids: &[u64],
    spec: &TupleSpec,
    threads: usize,
) -> Vec<Result<Option<FrameTuples>, ShardError>> {
    type Built = Result<Option<FrameTuples>, ShardError>;
    let one = |dec: &mut ImageDecoder, id: u64| -> Built { build_one(dec, bench, budget, id, spec) };
    let threads = threads.clamp(1, frame_ids.len().max(1));
    if threads == 1 {
        let mut dec = ImageDecoder::pooled();
        let r = frame_ids.iter().map(|&id| one(&mut dec, id)).collect();
        dec.release();
        return r;
    }
    let next = std::sync::atomic::AtomicUsize::new(0);
    let work = || {
        let mut dec = ImageDecoder::pooled();
        let mut done = Vec::new();
        loop {
            let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            let Some(&id) = frame_ids.get(i) else { break };
            done.push((i, one(&mut dec, id)));
        }
        dec.release();
        done
    };
    // `threads - 1` helpers; the calling thread is the last worker.
    let parts: Vec<Vec<(usize, Built)>> = std::thread::scope(|s| {
        let handles: Vec<_> = (1..threads).map(|_| s.spawn(work)).collect();
        let mine = work();
        handles.into_iter().map(|h| h.join().unwrap_or_default()).chain([mine]).collect()
    });
    let mut slots: Vec<Option<Built>> = (0..frame_ids.len()).map(|_| None).collect();
    for (i, r) in parts.into_iter().flatten() {
        slots[i] = Some(r);
    }
    slots
        .into_iter()
        .enumerate()
        .map(|(i, r)| {
            r.unwrap_or_else(|| Err(ShardError::Image { frame_id: frame_ids[i], why: "a decoding thread panicked".into() }))
        })
        .collect()
}

/// The tuples of one frame as a dict of NumPy arrays (each takes over its `Vec`).
pub fn tuples_dict(py: Python<'_>, t: FrameTuples) -> PyResult<Bound<'_, PyDict>> {
    let k = t.goal_index.len();
    let d = PyDict::new(py);
    d.set_item("frame_id", t.frame_id)?;
    d.set_item("width", t.width)?;
    d.set_item("height", t.height)?;
    match t.image {
        Some((px, h, w)) => {
            let a = Array3::from_shape_vec((3, h, w), px).map_err(|e| value_err(format!("image shape: {e}")))?;
            d.set_item("image", a.into_pyarray(py))?;
        }
        None => d.set_item("image", py.None())?,
    }
    d.set_item("goal_index", Array1::from_vec(t.goal_index).into_pyarray(py))?;
    d.set_item("modality", Array1::from_vec(t.modality).into_pyarray(py))?;
    d.set_item("text", PyList::new(py, t.text)?)?;
    let shape_err = |e: numpy::ndarray::ShapeError| value_err(format!("tuple array shape: {e}"));
    d.set_item("box", Array2::from_shape_vec((k, 4), t.boxes).map_err(shape_err)?.into_pyarray(py))?;
    d.set_item("waypoint", Array2::from_shape_vec((k, 2), t.waypoint).map_err(shape_err)?.into_pyarray(py))?;
    d.set_item("goal_position", Array2::from_shape_vec((k, 2), t.goal_position).map_err(shape_err)?.into_pyarray(py))?;
    d.set_item(
        "trajectory",
        Array3::from_shape_vec((k, t.t_max, 2), t.trajectory).map_err(shape_err)?.into_pyarray(py),
    )?;
    d.set_item("trajectory_len", Array1::from_vec(t.trajectory_len).into_pyarray(py))?;
    match t.esdf {
        Some((data, nx, ny)) => d.set_item("esdf", Array2::from_shape_vec((nx, ny), data).map_err(shape_err)?.into_pyarray(py))?,
        None => d.set_item("esdf", py.None())?,
    }
    Ok(d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn planar_layout_puts_each_channel_in_its_own_plane() {
        // Two pixels: (1, 2, 3) and (4, 5, 6).
        assert_eq!(to_planar(&[1, 2, 3, 4, 5, 6], 2), vec![1, 4, 2, 5, 3, 6]);
        assert!(to_planar(&[], 0).is_empty());
        // Whole blocks and a tail: every byte lands where the pixel-by-pixel definition puts it.
        for n in [31, 32, 33, 64, 100, 307] {
            let px: Vec<u8> = (0..3 * n).map(|i| (i * 7 % 251) as u8).collect();
            let got = to_planar(&px, n);
            for i in 0..n {
                for c in 0..3 {
                    assert_eq!(got[c * n + i], px[3 * i + c], "n {n} pixel {i} channel {c}");
                }
            }
        }
    }

    #[test]
    fn modality_ids_follow_the_papers_order() {
        let ids: Vec<u8> = ModalityRecord::ALL.iter().map(|&m| modality_id(m)).collect();
        assert_eq!(ids, [0, 1, 2]);
        assert_eq!(ModalityRecord::ALL.map(|m| m.as_str()), ["text", "box", "wp"]);
    }

    #[test]
    fn resizing_a_flat_image_keeps_its_colour_and_same_size_is_identity() {
        let mut r = fir::Resizer::new();
        let px: Vec<u8> = [10u8, 200, 77].repeat(64 * 48);
        let out = resize_rgb(&mut r, px.clone(), (64, 48), (16, 12)).unwrap();
        assert_eq!(out.len(), 16 * 12 * 3);
        assert!(out.chunks_exact(3).all(|p| p == [10, 200, 77]));
        assert_eq!(resize_rgb(&mut r, px.clone(), (64, 48), (64, 48)).unwrap(), px);
        // Upscaling works too; a buffer of the wrong size is an error, not a panic.
        assert_eq!(resize_rgb(&mut r, px, (64, 48), (100, 90)).unwrap().len(), 100 * 90 * 3);
        assert!(resize_rgb(&mut r, vec![0u8; 5], (64, 48), (16, 12)).is_err());
    }

    #[test]
    fn resize_averages_a_two_by_two_checkerboard_block() {
        // 2×2 → 1×1 of a black/white pattern gives mid-grey (the filter's support covers all four pixels).
        let mut r = fir::Resizer::new();
        let px = vec![0, 0, 0, 255, 255, 255, 255, 255, 255, 0, 0, 0];
        let out = resize_rgb(&mut r, px, (2, 2), (1, 1)).unwrap();
        assert!(out.iter().all(|&v| (127..=128).contains(&v)), "{out:?}");
    }
}
