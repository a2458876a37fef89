//! The shard writer: deterministic MCAP, atomic finalize.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};
use prost::Message;
use vega_proto::HasSchema;
use vega_proto::foxglove as fg;
use vega_proto::vega;

use crate::convert;
use crate::records::{FrameRecord, ModalityRecord, RejectRecord, ShardMeta};
use crate::{
    CHANNELS, CHUNK_SIZE, FORMAT_NAME, FORMAT_VERSION, ITEMS_METADATA_NAME, MAX_FRAME_ID, MCAP_LIBRARY, MCAP_PROFILE,
    METADATA_NAME, Result, ShardError, ZSTD_LEVEL, io_err, shard_file_name,
};

/// A finished shard.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ShardInfo {
    /// The final path `dir/shard-NNNNN.mcap`.
    pub path: PathBuf,
    /// BLAKE3 of the whole file, lowercase hex.
    pub digest_hex: String,
    pub bytes: u64,
    pub n_frames: u64,
    pub n_rejects: u64,
}

/// Writes one shard. Frames and rejects must come in strictly increasing frame-id order, inside the shard's
/// range `[frame_start, frame_end)`; each frame id appears once (accepted or rejected).
///
/// Dropping a writer without [`ShardWriter::finish`] removes its temporary file.
pub struct ShardWriter {
    meta: ShardMeta,
    tmp_path: PathBuf,
    final_path: PathBuf,
    dir: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    channel_ids: [u16; CHANNELS.len()],
    last_frame: Option<u64>,
    n_frames: u64,
    n_rejects: u64,
    buf: Vec<u8>,
    /// The `vega.items` record's `frames` value so far (`ID:MASKS;` per accepted frame).
    items: String,
    write_items: bool,
}

/// The metadata record's map: `format`, `format_version`, `shard_index`, `frame_start`, `frame_end`, `seed`,
/// `source`, `software_version`, `models` (a JSON array of strings), `job_spec_toml`.
pub(crate) fn meta_map(meta: &ShardMeta) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert("format".to_string(), FORMAT_NAME.to_string());
    m.insert("format_version".to_string(), FORMAT_VERSION.to_string());
    m.insert("shard_index".to_string(), meta.shard_index.to_string());
    m.insert("frame_start".to_string(), meta.frame_start.to_string());
    m.insert("frame_end".to_string(), meta.frame_end.to_string());
    m.insert("seed".to_string(), meta.seed.to_string());
    m.insert("source".to_string(), meta.source.clone());
    m.insert("software_version".to_string(), meta.software_version.clone());
    m.insert("models".to_string(), serde_json::Value::from(meta.models.clone()).to_string());
    m.insert("job_spec_toml".to_string(), meta.job_spec_toml.clone());
    m
}

/// Version of the `vega.items` record's layout.
pub(crate) const ITEMS_VERSION: u32 = 1;

/// A goal's modalities as the `vega.items` digit: bit 0 text, bit 1 box, bit 2 waypoint.
pub(crate) fn modality_mask(m: &[ModalityRecord]) -> u8 {
    m.iter().fold(0u8, |acc, m| {
        acc | match m {
            ModalityRecord::Text => 1,
            ModalityRecord::Box => 2,
            ModalityRecord::Waypoint => 4,
        }
    })
}

fn schema_of(name: &str) -> vega_proto::MessageSchema {
    match name {
        "foxglove.CompressedImage" => fg::CompressedImage::schema(),
        "foxglove.ImageAnnotations" => fg::ImageAnnotations::schema(),
        "foxglove.Grid" => fg::Grid::schema(),
        "foxglove.SceneUpdate" => fg::SceneUpdate::schema(),
        "foxglove.FrameTransforms" => fg::FrameTransforms::schema(),
        "vega.FrameInfo" => vega::FrameInfo::schema(),
        "vega.FrameGoals" => vega::FrameGoals::schema(),
        _ => vega::FrameReject::schema(),
    }
}

impl ShardWriter {
    /// Starts `dir/.shard-NNNNN.mcap.tmp` (replacing a stale one from an earlier attempt). `dir` must exist.
    pub fn create(dir: impl AsRef<Path>, meta: ShardMeta) -> Result<ShardWriter> {
        let dir = dir.as_ref().to_path_buf();
        if meta.frame_start > meta.frame_end || meta.frame_end > MAX_FRAME_ID + 1 {
            return Err(ShardError::InvalidRecord {
                frame_id: None,
                why: format!(
                    "shard frame range [{}, {}) is empty-reversed or beyond the largest frame id {MAX_FRAME_ID}",
                    meta.frame_start, meta.frame_end
                ),
            });
        }
        let name = shard_file_name(meta.shard_index);
        let tmp_path = dir.join(format!(".{name}.tmp"));
        let final_path = dir.join(&name);
        let file = File::create(&tmp_path).map_err(io_err(&tmp_path))?;
        let werr = |p: &Path| {
            let p = p.to_path_buf();
            move |e: mcap::McapError| ShardError::Write { path: p, why: e.to_string() }
        };
        let opts = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(ZSTD_LEVEL)
            .compression_threads(0)
            .chunk_size(Some(CHUNK_SIZE))
            .library(MCAP_LIBRARY)
            .profile(MCAP_PROFILE)
            .emit_statistics(true)
            .emit_message_indexes(true)
            .emit_chunk_indexes(true)
            .emit_metadata_indexes(true)
            .emit_summary_offsets(true);
        let mut writer = opts.create(BufWriter::with_capacity(1 << 20, file)).map_err(werr(&tmp_path))?;
        let mut schema_ids: BTreeMap<&str, u16> = BTreeMap::new();
        let mut channel_ids = [0u16; CHANNELS.len()];
        for (k, (topic, schema_name)) in CHANNELS.iter().enumerate() {
            let sid = match schema_ids.get(schema_name) {
                Some(&id) => id,
                None => {
                    let s = schema_of(schema_name);
                    debug_assert_eq!(s.name, *schema_name);
                    let id = writer.add_schema(s.name, s.encoding, &s.data).map_err(werr(&tmp_path))?;
                    schema_ids.insert(schema_name, id);
                    id
                }
            };
            channel_ids[k] =
                writer.add_channel(sid, topic, vega_proto::PROTOBUF_ENCODING, &BTreeMap::new()).map_err(werr(&tmp_path))?;
        }
        writer
            .write_metadata(&Metadata { name: METADATA_NAME.to_string(), metadata: meta_map(&meta) })
            .map_err(werr(&tmp_path))?;
        Ok(ShardWriter {
            meta,
            tmp_path,
            final_path,
            dir,
            writer: Some(writer),
            channel_ids,
            last_frame: None,
            n_frames: 0,
            n_rejects: 0,
            buf: Vec::with_capacity(1 << 20),
            items: String::new(),
            write_items: true,
        })
    }

    /// The shard's metadata.
    pub fn meta(&self) -> &ShardMeta {
        &self.meta
    }

    /// Frames and rejects written so far.
    pub fn counts(&self) -> (u64, u64) {
        (self.n_frames, self.n_rejects)
    }

    fn check_id(&self, frame_id: u64) -> Result<()> {
        let bad = |why: String| Err(ShardError::InvalidRecord { frame_id: Some(frame_id), why });
        if frame_id < self.meta.frame_start || frame_id >= self.meta.frame_end {
            return bad(format!("outside the shard's range [{}, {})", self.meta.frame_start, self.meta.frame_end));
        }
        if let Some(last) = self.last_frame
            && frame_id <= last
        {
            return bad(format!("frame ids must increase strictly; the last one written was {last}"));
        }
        Ok(())
    }

    fn write_msg(&mut self, channel: usize, frame_id: u64, msg: &impl Message) -> Result<()> {
        self.buf.clear();
        msg.encode(&mut self.buf).map_err(|e| ShardError::Write { path: self.tmp_path.clone(), why: e.to_string() })?;
        let t = convert::log_time(frame_id);
        let header = MessageHeader {
            channel_id: self.channel_ids[channel],
            // MCAP sequence numbers are u32: the frame id for ids below 2³², wrapping above.
            sequence: frame_id as u32,
            log_time: t,
            publish_time: t,
        };
        let Some(w) = self.writer.as_mut() else {
            return Err(ShardError::Write { path: self.tmp_path.clone(), why: "writer already finished".into() });
        };
        w.write_to_known_channel(&header, &self.buf)
            .map_err(|e| ShardError::Write { path: self.tmp_path.clone(), why: e.to_string() })
    }

    /// Writes one accepted frame (eight messages, one per channel but `/vega/reject`).
    pub fn write_frame(&mut self, frame: &FrameRecord) -> Result<()> {
        self.check_id(frame.frame_id)?;
        validate_frame(frame)?;
        let id = frame.frame_id;
        self.write_msg(0, id, &convert::compressed_image(frame))?;
        self.write_msg(1, id, &convert::annotations(frame))?;
        self.write_msg(2, id, &convert::esdf_grid(frame))?;
        self.write_msg(3, id, &convert::classes_grid(frame))?;
        self.write_msg(4, id, &convert::scene(frame))?;
        self.write_msg(5, id, &convert::transforms(frame))?;
        self.write_msg(6, id, &convert::frame_info(frame))?;
        self.write_msg(7, id, &convert::frame_goals(frame))?;
        if !self.items.is_empty() {
            self.items.push(';');
        }
        self.items.push_str(&id.to_string());
        self.items.push(':');
        self.items.extend(frame.goals.iter().map(|g| char::from(b'0' + modality_mask(&g.modalities()))));
        if frame.goals.iter().enumerate().any(|(k, g)| g.index as usize != k) {
            self.items.push('/');
            for (k, g) in frame.goals.iter().enumerate() {
                if k > 0 {
                    self.items.push(',');
                }
                self.items.push_str(&g.index.to_string());
            }
        }
        self.last_frame = Some(id);
        self.n_frames += 1;
        Ok(())
    }

    /// Leaves out the `vega.items` record, as shards written before it existed have none (for tests of the
    /// readers' fallback).
    #[doc(hidden)]
    pub fn omit_items_index(&mut self) {
        self.write_items = false;
    }

    /// Writes one rejected frame (`/vega/reject`).
    pub fn write_reject(&mut self, reject: &RejectRecord) -> Result<()> {
        self.check_id(reject.frame_id)?;
        self.write_msg(8, reject.frame_id, &convert::reject(reject))?;
        self.last_frame = Some(reject.frame_id);
        self.n_rejects += 1;
        Ok(())
    }

    /// Writes the summary, fsyncs the file, renames it to `dir/shard-NNNNN.mcap`, fsyncs the directory, and
    /// returns the final path, digest and counts.
    pub fn finish(mut self) -> Result<ShardInfo> {
        let tmp = self.tmp_path.clone();
        let werr = |e: mcap::McapError| ShardError::Write { path: tmp.clone(), why: e.to_string() };
        let mut writer = self.writer.take().ok_or_else(|| ShardError::Write { path: tmp.clone(), why: "writer already finished".into() })?;
        if self.write_items {
            let map = BTreeMap::from([
                ("version".to_string(), ITEMS_VERSION.to_string()),
                ("frames".to_string(), std::mem::take(&mut self.items)),
            ]);
            writer.write_metadata(&Metadata { name: ITEMS_METADATA_NAME.to_string(), metadata: map }).map_err(werr)?;
        }
        writer.finish().map_err(werr)?;
        let file = writer
            .into_inner()
            .into_inner()
            .map_err(|e| ShardError::Io { path: tmp.clone(), source: e.into_error() })?;
        file.sync_all().map_err(io_err(&tmp))?;
        drop(file);
        let (digest_hex, bytes) = digest_file(&tmp)?;
        std::fs::rename(&tmp, &self.final_path).map_err(io_err(&self.final_path))?;
        sync_dir(&self.dir)?;
        Ok(ShardInfo {
            path: self.final_path.clone(),
            digest_hex,
            bytes,
            n_frames: self.n_frames,
            n_rejects: self.n_rejects,
        })
    }
}

impl Drop for ShardWriter {
    fn drop(&mut self) {
        if let Some(w) = self.writer.take() {
            // Not finished: the temporary file is garbage. (mcap's own Drop would try to finish it.)
            drop(w);
            let _ = std::fs::remove_file(&self.tmp_path);
        }
    }
}

/// BLAKE3 (hex) and size of a file.
pub(crate) fn digest_file(path: &Path) -> Result<(String, u64)> {
    let mut f = File::open(path).map_err(io_err(path))?;
    let mut h = blake3::Hasher::new();
    let n = std::io::copy(&mut f, &mut h).map_err(io_err(path))?;
    Ok((h.finalize().to_hex().to_string(), n))
}

fn sync_dir(dir: &Path) -> Result<()> {
    #[cfg(unix)]
    {
        let d = File::open(dir).map_err(io_err(dir))?;
        d.sync_all().map_err(io_err(dir))?;
    }
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

fn validate_frame(f: &FrameRecord) -> Result<()> {
    let bad = |why: String| Err(ShardError::InvalidRecord { frame_id: Some(f.frame_id), why });
    if f.esdf.spec != f.classes.spec {
        return bad(format!("ESDF grid {:?} and class grid {:?} differ", f.esdf.spec, f.classes.spec));
    }
    let s = &f.esdf.spec;
    if s.nx == 0 || s.ny == 0 || s.nx > u32::MAX as usize / 4 || s.ny > u32::MAX as usize {
        return bad(format!("grid of {}×{} cells", s.nx, s.ny));
    }
    if f.esdf.data.len() != s.len() || f.classes.data.len() != s.len() {
        return bad(format!(
            "grid data of {} (ESDF) and {} (classes) cells, the spec says {}",
            f.esdf.data.len(),
            f.classes.data.len(),
            s.len()
        ));
    }
    if f.trajectories.len() != f.goals.len() {
        return bad(format!("{} goals but {} trajectories", f.goals.len(), f.trajectories.len()));
    }
    for (k, (g, t)) in f.goals.iter().zip(&f.trajectories).enumerate() {
        if k > 0 && g.index <= f.goals[k - 1].index {
            return bad(format!("goal indices must increase: goal {} follows goal {}", g.index, f.goals[k - 1].index));
        }
        if g.index != t.goal_index {
            return bad(format!("goal {} is paired with the trajectory of goal {}", g.index, t.goal_index));
        }
    }
    if f.rgb_jpeg.is_empty() {
        return bad("no JPEG bytes".into());
    }
    Ok(())
}
