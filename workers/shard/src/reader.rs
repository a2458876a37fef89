//! The shard reader: validates the footer, summary and indexes once, then reads frames by id by seeking to
//! the chunk that holds them.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use mcap::records::{ChunkIndex, Record};
use prost::Message;
use vega_proto::foxglove as fg;
use vega_proto::vega;

use crate::convert;
use crate::records::{FrameRecord, RejectRecord, ShardMeta};
use crate::writer::digest_file;
use crate::records::ModalityRecord;
use crate::writer::{ITEMS_VERSION, modality_mask};
use crate::{
    CHANNELS, FORMAT_NAME, FORMAT_VERSION, FRAME_PERIOD_NS, ITEMS_METADATA_NAME, METADATA_NAME, Result, ShardError,
    io_err,
};

const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
/// Footer record: opcode (1) + length (8) + summary_start (8) + summary_offset_start (8) + crc (4).
const FOOTER_RECORD_LEN: u64 = 1 + 8 + 20;
/// DataEnd record: opcode (1) + length (8) + crc (4).
const DATA_END_RECORD_LEN: u64 = 1 + 8 + 4;
/// Refuse chunks that claim to decompress to more than this (a corrupt size must not allocate gigabytes).
const MAX_CHUNK_UNCOMPRESSED: u64 = 1 << 30;
/// Chunks kept whatever the byte budget: the two used last (a frame's messages can straddle two chunks).
const MIN_CACHED_CHUNKS: usize = 2;

/// One cached chunk. `data` is filled by the thread that decompresses it; threads asking for the same
/// chunk meanwhile wait on its lock instead of decompressing it a second time.
struct CacheSlot {
    chunk: usize,
    last_use: u64,
    /// Decompressed size once loaded (0 while loading).
    size: usize,
    data: Arc<Mutex<Option<Arc<Vec<u8>>>>>,
}

/// The decompressed chunks of a reader, least recently used evicted first beyond `limit` bytes.
struct ChunkCache {
    limit: usize,
    bytes: usize,
    clock: u64,
    slots: Vec<CacheSlot>,
}

impl ChunkCache {
    fn new(limit: usize) -> ChunkCache {
        ChunkCache { limit, bytes: 0, clock: 0, slots: Vec::new() }
    }

    /// The slot of chunk `n` (made empty when absent), marked as used now.
    fn slot(&mut self, n: usize) -> Arc<Mutex<Option<Arc<Vec<u8>>>>> {
        self.clock += 1;
        let now = self.clock;
        if let Some(s) = self.slots.iter_mut().find(|s| s.chunk == n) {
            s.last_use = now;
            return s.data.clone();
        }
        let data = Arc::new(Mutex::new(None));
        self.slots.push(CacheSlot { chunk: n, last_use: now, size: 0, data: data.clone() });
        data
    }

    /// Records that chunk `n` holds `size` bytes now, then evicts beyond the budget.
    fn loaded(&mut self, n: usize, size: usize) {
        if let Some(s) = self.slots.iter_mut().find(|s| s.chunk == n && s.size == 0) {
            s.size = size;
            self.bytes += size;
        }
        self.evict();
    }

    fn forget(&mut self, n: usize) {
        if let Some(i) = self.slots.iter().position(|s| s.chunk == n) {
            self.bytes -= self.slots[i].size;
            self.slots.remove(i);
        }
    }

    fn evict(&mut self) {
        while self.bytes > self.limit && self.slots.len() > MIN_CACHED_CHUNKS {
            let Some(i) = self.slots.iter().enumerate().filter(|(_, s)| s.size > 0).min_by_key(|(_, s)| s.last_use).map(|(i, _)| i)
            else {
                break;
            };
            self.bytes -= self.slots[i].size;
            self.slots.remove(i);
        }
    }

    fn clear(&mut self) {
        self.slots.clear();
        self.bytes = 0;
    }
}

mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const MESSAGE_INDEX: u8 = 0x07;
    pub const CHUNK_INDEX: u8 = 0x08;
    pub const STATISTICS: u8 = 0x0B;
    pub const METADATA: u8 = 0x0C;
    pub const METADATA_INDEX: u8 = 0x0D;
    pub const DATA_END: u8 = 0x0F;
}

// Channel positions in `CHANNELS`.
const CH_IMAGE: usize = 0;
const CH_ESDF: usize = 2;
const CH_CLASSES: usize = 3;
const CH_FRAME: usize = 6;
const CH_GOALS: usize = 7;
const CH_REJECT: usize = 8;

/// Where one message lives: chunk number (in file order) and offset in the decompressed chunk.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct MsgLoc {
    chunk: usize,
    offset: u64,
}

#[derive(Clone, Copy, Debug)]
struct FrameLoc {
    image: MsgLoc,
    esdf: MsgLoc,
    classes: MsgLoc,
    info: MsgLoc,
    goals: MsgLoc,
}

/// What the reader has done since it was opened (for tests and diagnostics).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ReadStats {
    /// Chunks read from disk and decompressed.
    pub chunks_decompressed: u64,
    /// Chunk requests served from the cache.
    pub chunk_cache_hits: u64,
    /// Bytes read from the file (footer, summary, indexes, chunks).
    pub bytes_read: u64,
}

/// An open shard. `Send + Sync`. It holds no file handle between reads (a bench of thousands of shards
/// stays under the process's file limit); each chunk read opens the file, seeks and reads.
pub struct ShardReader {
    path: PathBuf,
    file_len: u64,
    summary_start: u64,
    meta: ShardMeta,
    chunks: Vec<ChunkIndex>,
    channel_ids: [u16; CHANNELS.len()],
    frames: BTreeMap<u64, FrameLoc>,
    rejects: BTreeMap<u64, MsgLoc>,
    /// Offset and length of the `vega.items` metadata record, when the shard has one.
    items_loc: Option<(u64, u64)>,
    cache: Mutex<ChunkCache>,
    stats: Mutex<ReadStats>,
}

/// One accepted frame's goals and their modalities, from [`ShardReader::goal_modalities`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FrameModalities {
    pub frame_id: u64,
    /// Per goal, in index order: bit 0 text, bit 1 box, bit 2 waypoint.
    pub masks: Vec<u8>,
    /// The goals' indices (ascending; not always `0..n`: dropped detections leave gaps).
    pub indices: Vec<u32>,
}

impl FrameModalities {
    /// Goal `k`'s modalities in the order of [`crate::GoalRecord::modalities`] (text, box, waypoint).
    pub fn modalities(&self, k: usize) -> impl Iterator<Item = ModalityRecord> + '_ {
        let mask = self.masks.get(k).copied().unwrap_or(0);
        ModalityRecord::ALL.into_iter().enumerate().filter(move |(b, _)| mask & (1 << b) != 0).map(|(_, m)| m)
    }
}

impl std::fmt::Debug for ShardReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ShardReader")
            .field("path", &self.path)
            .field("bytes", &self.file_len)
            .field("frames", &self.frames.len())
            .field("rejects", &self.rejects.len())
            .field("chunks", &self.chunks.len())
            .finish()
    }
}

fn le_u16(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}
fn le_u32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(std::array::from_fn(|i| b[at + i]))
}
fn le_u64(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(std::array::from_fn(|i| b[at + i]))
}

/// Splits `buf` into records (opcode, body), checking every length against the buffer.
fn records(buf: &[u8]) -> impl Iterator<Item = std::result::Result<(u8, &[u8]), String>> + '_ {
    let mut pos = 0usize;
    std::iter::from_fn(move || {
        if pos >= buf.len() {
            return None;
        }
        if buf.len() - pos < 9 {
            pos = buf.len();
            return Some(Err(format!("record header cut short at byte {pos}")));
        }
        let opcode = buf[pos];
        let len = le_u64(buf, pos + 1);
        let start = pos + 9;
        if len > (buf.len() - start) as u64 {
            let at = pos;
            pos = buf.len();
            return Some(Err(format!("record (opcode {opcode:#04x}) at {at} claims {len} bytes, only {} remain", buf.len() - start)));
        }
        pos = start + len as usize;
        Some(Ok((opcode, &buf[start..pos])))
    })
}

impl ShardReader {
    /// Default budget of the decompressed-chunk cache of one reader: 64 MiB, 16 of the writer's 4 MiB
    /// chunks (about 200 frames of the paper's tuples). Shuffled access within that many frames
    /// decompresses each chunk about once; with the former fixed two-chunk cache a shuffled epoch
    /// decompressed a chunk for nearly every frame (about 5× the in-order time per frame). Change it with
    /// [`ShardReader::set_chunk_cache_bytes`].
    pub const DEFAULT_CHUNK_CACHE_BYTES: usize = 64 << 20;

    /// Opens a shard: checks the magic at both ends, the footer, the summary CRC, the channels and schemas,
    /// the `vega.job` metadata, and reads every chunk's message index (not the chunks).
    pub fn open(path: impl AsRef<Path>) -> Result<ShardReader> {
        let path = path.as_ref().to_path_buf();
        let mut file = File::open(&path).map_err(io_err(&path))?;
        let file_len = file.metadata().map_err(io_err(&path))?.len();
        let corrupt = |why: String| ShardError::Corrupt { path: path.clone(), why };
        let mut stats = ReadStats::default();
        let mut read_at = |file: &mut File, offset: u64, len: u64| -> Result<Vec<u8>> {
            read_exact_at(&path, file, file_len, offset, len, &mut stats)
        };

        let min_len = (MAGIC.len() as u64) * 2 + FOOTER_RECORD_LEN;
        if file_len < min_len {
            return Err(corrupt(format!("only {file_len} bytes, an MCAP file has at least {min_len}")));
        }
        let head = read_at(&mut file, 0, 8.min(file_len))?;
        if head != MAGIC {
            return Err(corrupt("does not start with the MCAP magic".into()));
        }
        let tail_len = FOOTER_RECORD_LEN + MAGIC.len() as u64;
        let footer_pos = file_len - tail_len;
        let tail = read_at(&mut file, footer_pos, tail_len)?;
        if &tail[FOOTER_RECORD_LEN as usize..] != MAGIC {
            return Err(corrupt("no MCAP magic at the end (the file is truncated or was never finished)".into()));
        }
        if tail[0] != op::FOOTER || le_u64(&tail, 1) != 20 {
            return Err(corrupt("the footer record is malformed".into()));
        }
        let summary_start = le_u64(&tail, 9);
        let summary_crc = le_u32(&tail, 25);
        if summary_start == 0 {
            return Err(corrupt("the file has no summary section (no indexes)".into()));
        }
        if summary_start < MAGIC.len() as u64 + DATA_END_RECORD_LEN || summary_start > footer_pos {
            return Err(corrupt(format!("the footer points the summary at byte {summary_start}, outside the file")));
        }
        let summary = read_at(&mut file, summary_start, footer_pos - summary_start)?;
        let mut h = crc32fast::Hasher::new();
        h.update(&summary);
        h.update(&tail[..25]);
        let crc = h.finalize();
        if crc != summary_crc {
            return Err(corrupt(format!("summary CRC mismatch (stored {summary_crc:#010x}, computed {crc:#010x})")));
        }

        // The summary records.
        let mut schemas: BTreeMap<u16, (String, String)> = BTreeMap::new();
        let mut channels: BTreeMap<u16, (String, u16, String)> = BTreeMap::new();
        let mut chunks: Vec<ChunkIndex> = Vec::new();
        let mut stats_rec = None;
        let mut meta_index = None;
        let mut items_loc = None;
        for rec in records(&summary) {
            let (opcode, body) = rec.map_err(|e| corrupt(format!("summary: {e}")))?;
            if !matches!(opcode, op::SCHEMA | op::CHANNEL | op::CHUNK_INDEX | op::STATISTICS | op::METADATA_INDEX) {
                continue;
            }
            let parsed = mcap::parse_record(opcode, body).map_err(|e| corrupt(format!("summary record {opcode:#04x}: {e}")))?;
            match parsed {
                Record::Schema { header, .. } => {
                    schemas.insert(header.id, (header.name, header.encoding));
                }
                Record::Channel(c) => {
                    channels.insert(c.id, (c.topic, c.schema_id, c.message_encoding));
                }
                Record::ChunkIndex(ci) => chunks.push(ci),
                Record::Statistics(s) => stats_rec = Some(s),
                Record::MetadataIndex(mi) if mi.name == METADATA_NAME => meta_index = Some(mi),
                Record::MetadataIndex(mi) if mi.name == ITEMS_METADATA_NAME => items_loc = Some((mi.offset, mi.length)),
                _ => {}
            }
        }

        // Channels and schemas.
        let mut channel_ids = [0u16; CHANNELS.len()];
        for (k, (topic, schema_name)) in CHANNELS.iter().enumerate() {
            let found: Vec<_> = channels.iter().filter(|(_, c)| c.0 == *topic).collect();
            let [(id, (_, schema_id, enc))] = found.as_slice() else {
                return Err(corrupt(format!("{} channels on topic {topic}, expected one", found.len())));
            };
            let Some((sname, senc)) = schemas.get(schema_id) else {
                return Err(corrupt(format!("channel {topic} refers to missing schema {schema_id}")));
            };
            if sname != schema_name || senc != "protobuf" || enc != "protobuf" {
                return Err(corrupt(format!("channel {topic} has schema {sname} ({senc}/{enc}), expected {schema_name} (protobuf)")));
            }
            channel_ids[k] = **id;
        }

        // Metadata.
        let mi = meta_index.ok_or_else(|| corrupt(format!("no {METADATA_NAME} metadata record")))?;
        let mbuf = read_at(&mut file, mi.offset, mi.length)?;
        let meta_map = match records(&mbuf).next() {
            Some(Ok((op::METADATA, body))) => match parse_metadata_record(body) {
                Ok((name, map)) if name == METADATA_NAME => map,
                Ok((name, _)) => return Err(corrupt(format!("the metadata index points at record {name:?}, not {METADATA_NAME}"))),
                Err(e) => return Err(corrupt(format!("metadata record: {e}"))),
            },
            _ => return Err(corrupt("the metadata index does not point at a metadata record".into())),
        };
        let meta = parse_meta(&meta_map).map_err(|e| corrupt(format!("{METADATA_NAME} metadata: {e}")))?;

        // Chunk indexes and their message indexes.
        chunks.sort_by_key(|c| c.chunk_start_offset);
        let data_end = summary_start - DATA_END_RECORD_LEN;
        let mut per_channel: [BTreeMap<u64, MsgLoc>; CHANNELS.len()] = std::array::from_fn(|_| BTreeMap::new());
        let pos_of: BTreeMap<u16, usize> = channel_ids.iter().enumerate().map(|(k, &id)| (id, k)).collect();
        let mut prev_end = MAGIC.len() as u64;
        for (n, ci) in chunks.iter().enumerate() {
            let end = ci.chunk_start_offset.checked_add(ci.chunk_length);
            if ci.chunk_start_offset < prev_end || end.is_none_or(|e| e > data_end) {
                return Err(corrupt(format!("chunk index {n} points outside the data section or overlaps")));
            }
            if !matches!(ci.compression.as_str(), "zstd" | "") {
                return Err(corrupt(format!("chunk {n} uses compression {:?}", ci.compression)));
            }
            prev_end = end.unwrap_or(u64::MAX);
            if ci.message_index_offsets.is_empty() {
                continue;
            }
            let first = ci.message_index_offsets.values().copied().min().unwrap_or(0);
            if first < prev_end || first.checked_add(ci.message_index_length).is_none_or(|e| e > data_end) {
                return Err(corrupt(format!("chunk {n}'s message indexes point outside the data section")));
            }
            let ibuf = read_at(&mut file, first, ci.message_index_length)?;
            prev_end = first + ci.message_index_length;
            let mut seen = 0usize;
            let mut rec_offset = first;
            for rec in records(&ibuf) {
                let (opcode, body) = rec.map_err(|e| corrupt(format!("message index of chunk {n}: {e}")))?;
                let this_offset = rec_offset;
                rec_offset += 9 + body.len() as u64;
                if opcode != op::MESSAGE_INDEX {
                    continue;
                }
                let Ok(Record::MessageIndex(mx)) = mcap::parse_record(opcode, body) else {
                    return Err(corrupt(format!("message index of chunk {n} does not parse")));
                };
                if ci.message_index_offsets.get(&mx.channel_id) != Some(&this_offset) {
                    return Err(corrupt(format!("chunk {n}: message index of channel {} is not where the chunk index says", mx.channel_id)));
                }
                seen += 1;
                let Some(&k) = pos_of.get(&mx.channel_id) else {
                    return Err(corrupt(format!("chunk {n} indexes unknown channel {}", mx.channel_id)));
                };
                for e in mx.records {
                    if e.log_time % FRAME_PERIOD_NS != 0 {
                        return Err(corrupt(format!("a message on {} has log time {} ns, not a frame time", CHANNELS[k].0, e.log_time)));
                    }
                    let fid = e.log_time / FRAME_PERIOD_NS;
                    if per_channel[k].insert(fid, MsgLoc { chunk: n, offset: e.offset }).is_some() {
                        return Err(corrupt(format!("frame {fid} has two messages on {}", CHANNELS[k].0)));
                    }
                }
            }
            if seen != ci.message_index_offsets.len() {
                return Err(corrupt(format!("chunk {n} lists {} message indexes, {seen} found", ci.message_index_offsets.len())));
            }
        }

        // Statistics must agree with the indexes (a lost index entry would silently drop a frame).
        let st = stats_rec.ok_or_else(|| corrupt("no statistics record".into()))?;
        for (k, (topic, _)) in CHANNELS.iter().enumerate() {
            let counted = st.channel_message_counts.get(&channel_ids[k]).copied().unwrap_or(0);
            if counted != per_channel[k].len() as u64 {
                return Err(corrupt(format!("statistics count {counted} messages on {topic}, the indexes {}", per_channel[k].len())));
            }
        }

        // Frames: every accepted frame has all eight messages; rejects have one.
        let mut frames = BTreeMap::new();
        for (&fid, &info) in &per_channel[CH_FRAME] {
            let get = |k: usize| {
                per_channel[k]
                    .get(&fid)
                    .copied()
                    .ok_or_else(|| corrupt(format!("frame {fid} has /vega/frame but nothing on {}", CHANNELS[k].0)))
            };
            for k in 0..CHANNELS.len() {
                if k != CH_REJECT {
                    get(k)?;
                }
            }
            if per_channel[CH_REJECT].contains_key(&fid) {
                return Err(corrupt(format!("frame {fid} is both accepted and rejected")));
            }
            frames.insert(fid, FrameLoc { image: get(CH_IMAGE)?, esdf: get(CH_ESDF)?, classes: get(CH_CLASSES)?, info, goals: get(CH_GOALS)? });
        }
        for (k, m) in per_channel.iter().enumerate() {
            if k != CH_REJECT
                && let Some(fid) = m.keys().find(|f| !frames.contains_key(f))
            {
                return Err(corrupt(format!("frame {fid} has a message on {} but no /vega/frame", CHANNELS[k].0)));
            }
        }
        let rejects = std::mem::take(&mut per_channel[CH_REJECT]);
        for fid in frames.keys().chain(rejects.keys()) {
            if *fid < meta.frame_start || *fid >= meta.frame_end {
                return Err(corrupt(format!("frame {fid} is outside the shard's range [{}, {})", meta.frame_start, meta.frame_end)));
            }
        }

        Ok(ShardReader {
            path,
            file_len,
            summary_start,
            meta,
            chunks,
            channel_ids,
            frames,
            rejects,
            items_loc,
            cache: Mutex::new(ChunkCache::new(Self::DEFAULT_CHUNK_CACHE_BYTES)),
            stats: Mutex::new(stats),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// File size in bytes.
    pub fn bytes(&self) -> u64 {
        self.file_len
    }

    pub fn meta(&self) -> &ShardMeta {
        &self.meta
    }

    /// Accepted frame ids, ascending.
    pub fn frame_ids(&self) -> Vec<u64> {
        self.frames.keys().copied().collect()
    }

    /// Rejected frame ids, ascending.
    pub fn reject_ids(&self) -> Vec<u64> {
        self.rejects.keys().copied().collect()
    }

    pub fn n_frames(&self) -> usize {
        self.frames.len()
    }

    pub fn n_rejects(&self) -> usize {
        self.rejects.len()
    }

    pub fn contains_frame(&self, frame_id: u64) -> bool {
        self.frames.contains_key(&frame_id)
    }

    /// Number of chunks in the file.
    pub fn n_chunks(&self) -> usize {
        self.chunks.len()
    }

    pub fn stats(&self) -> ReadStats {
        *self.stats.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// All rejects, ascending by frame id.
    pub fn rejects(&self) -> Result<Vec<RejectRecord>> {
        self.rejects.keys().filter_map(|&id| self.read_reject(id).transpose()).collect()
    }

    /// The accepted frame `frame_id`, or `None` when this shard has no such accepted frame.
    pub fn read_frame(&self, frame_id: u64) -> Result<Option<FrameRecord>> {
        self.read_frame_parts(frame_id, true)
    }

    /// [`Self::read_frame`], with `grids = false` leaving out the two grids: the `/bev/esdf` and
    /// `/bev/classes` messages are not decoded, and the record's `esdf` and `classes` keep their
    /// [`GridSpec`](vega_geometry::GridSpec) with empty `data` (for readers that need the goals and the image only).
    pub fn read_frame_parts(&self, frame_id: u64, grids: bool) -> Result<Option<FrameRecord>> {
        let Some(loc) = self.frames.get(&frame_id).copied() else {
            return Ok(None);
        };
        let info: vega::FrameInfo = self.decode(loc.info, CH_FRAME, frame_id)?;
        let goals: vega::FrameGoals = self.decode(loc.goals, CH_GOALS, frame_id)?;
        let image: fg::CompressedImage = self.decode(loc.image, CH_IMAGE, frame_id)?;
        let grid_msgs = if grids {
            let esdf: fg::Grid = self.decode(loc.esdf, CH_ESDF, frame_id)?;
            let classes: fg::Grid = self.decode(loc.classes, CH_CLASSES, frame_id)?;
            Some((esdf, classes))
        } else {
            None
        };
        if info.frame_id != frame_id {
            return Err(self.corrupt(format!("the /vega/frame message at frame {frame_id}'s time says frame {}", info.frame_id)));
        }
        convert::frame_record(info, goals, image, grid_msgs.as_ref().map(|(e, c)| (e, c)))
            .map(Some)
            .map_err(|e| self.corrupt(format!("frame {frame_id}: {e}")))
    }

    /// Whether the shard has a `vega.items` record (shards written before it existed have none).
    pub fn has_items_index(&self) -> bool {
        self.items_loc.is_some()
    }

    /// Every accepted frame's goals and their modalities, ascending frame id: from the `vega.items`
    /// record (one small read, no chunk decompressed) when the shard has one, else from each frame's
    /// records. An index that disagrees with the shard's frames is an error naming the shard.
    pub fn goal_modalities(&self) -> Result<Vec<FrameModalities>> {
        let Some((offset, length)) = self.items_loc else {
            return self.scan_goal_modalities();
        };
        let buf = self.read_at(offset, length)?;
        let bad = |why: String| self.corrupt(format!("{ITEMS_METADATA_NAME} metadata: {why}"));
        let map = match records(&buf).next() {
            Some(Ok((op::METADATA, body))) => match parse_metadata_record(body) {
                Ok((name, map)) if name == ITEMS_METADATA_NAME => map,
                Ok((name, _)) => return Err(bad(format!("its index points at record {name:?}"))),
                Err(e) => return Err(bad(e)),
            },
            _ => return Err(bad("its index does not point at a metadata record".into())),
        };
        match map.get("version").map(String::as_str) {
            Some(v) if v == ITEMS_VERSION.to_string() => {}
            v => return Err(bad(format!("version {v:?}, this reader knows {ITEMS_VERSION}"))),
        }
        let frames = map.get("frames").ok_or_else(|| bad("no `frames` value".into()))?;
        let mut out = Vec::with_capacity(self.frames.len());
        if !frames.is_empty() {
            for part in frames.split(';') {
                let (id, rest) = part.split_once(':').ok_or_else(|| bad(format!("entry {part:?} is not ID:MASKS")))?;
                let frame_id: u64 = id.parse().map_err(|_| bad(format!("frame id {id:?} is not a number")))?;
                let (masks, indices) = match rest.split_once('/') {
                    Some((m, i)) => (m, Some(i)),
                    None => (rest, None),
                };
                let masks: Vec<u8> = masks
                    .bytes()
                    .map(|c| match c {
                        b'1'..=b'7' => Ok(c - b'0'),
                        _ => Err(bad(format!("frame {frame_id}: goal modality digit {:?} outside 1..=7", c as char))),
                    })
                    .collect::<Result<_>>()?;
                let indices: Vec<u32> = match indices {
                    None => (0..masks.len() as u32).collect(),
                    Some(list) => list
                        .split(',')
                        .map(|v| v.parse().map_err(|_| bad(format!("frame {frame_id}: goal index {v:?} is not a number"))))
                        .collect::<Result<_>>()?,
                };
                if indices.len() != masks.len() || indices.windows(2).any(|w| w[0] >= w[1]) {
                    return Err(bad(format!(
                        "frame {frame_id}: {} modality digits and {} goal indices (ascending expected)",
                        masks.len(),
                        indices.len()
                    )));
                }
                out.push(FrameModalities { frame_id, masks, indices });
            }
        }
        if out.len() != self.frames.len() || out.iter().zip(self.frames.keys()).any(|(f, &id)| f.frame_id != id) {
            return Err(bad(format!(
                "lists {} frames, the shard's index {} (or in another order)",
                out.len(),
                self.frames.len()
            )));
        }
        Ok(out)
    }

    /// [`Self::goal_modalities`] from the frames' own records (reads every chunk).
    fn scan_goal_modalities(&self) -> Result<Vec<FrameModalities>> {
        let mut out = Vec::with_capacity(self.frames.len());
        for &frame_id in self.frames.keys() {
            let rec = self.read_frame_parts(frame_id, false)?.ok_or_else(|| self.corrupt(format!("frame {frame_id} vanished")))?;
            out.push(FrameModalities {
                frame_id,
                masks: rec.goals.iter().map(|g| modality_mask(&g.modalities())).collect(),
                indices: rec.goals.iter().map(|g| g.index).collect(),
            });
        }
        Ok(out)
    }

    /// The reject of `frame_id`, or `None` when this shard did not reject it.
    pub fn read_reject(&self, frame_id: u64) -> Result<Option<RejectRecord>> {
        let Some(loc) = self.rejects.get(&frame_id).copied() else {
            return Ok(None);
        };
        let m: vega::FrameReject = self.decode(loc, CH_REJECT, frame_id)?;
        if m.frame_id != frame_id {
            return Err(self.corrupt(format!("the /vega/reject message at frame {frame_id}'s time says frame {}", m.frame_id)));
        }
        Ok(Some(convert::reject_record(m)))
    }

    /// BLAKE3 of the whole file (hex).
    pub fn digest_hex(&self) -> Result<String> {
        Ok(digest_file(&self.path)?.0)
    }

    /// Checks the file's BLAKE3 digest against `expected_hex` (case-insensitive).
    pub fn verify_digest(&self, expected_hex: &str) -> Result<()> {
        let actual = self.digest_hex()?;
        if !actual.eq_ignore_ascii_case(expected_hex.trim()) {
            return Err(ShardError::DigestMismatch { path: self.path.clone(), expected: expected_hex.to_string(), actual });
        }
        Ok(())
    }

    /// Full integrity check: the data-section CRC (every byte before the summary), every chunk's CRC, and
    /// that every frame and reject decodes. Reads the whole file.
    pub fn verify(&self) -> Result<()> {
        let data_end = self.summary_start - DATA_END_RECORD_LEN;
        let mut h = crc32fast::Hasher::new();
        {
            let mut f = File::open(&self.path).map_err(io_err(&self.path))?;
            if f.metadata().map_err(io_err(&self.path))?.len() != self.file_len {
                return Err(self.corrupt("the file changed size since it was opened".into()));
            }
            let mut left = data_end;
            let mut buf = vec![0u8; 1 << 20];
            while left > 0 {
                let n = left.min(buf.len() as u64) as usize;
                f.read_exact(&mut buf[..n]).map_err(io_err(&self.path))?;
                h.update(&buf[..n]);
                left -= n as u64;
            }
            let mut rec = [0u8; DATA_END_RECORD_LEN as usize];
            f.read_exact(&mut rec).map_err(io_err(&self.path))?;
            if rec[0] != op::DATA_END || le_u64(&rec, 1) != 4 {
                return Err(self.corrupt("no DataEnd record before the summary".into()));
            }
            let (stored, computed) = (le_u32(&rec, 9), h.finalize());
            if stored != computed {
                return Err(self.corrupt(format!("data section CRC mismatch (stored {stored:#010x}, computed {computed:#010x})")));
            }
        }
        // Header record right after the magic.
        let hdr = self.read_at(8, 9)?;
        if hdr[0] != op::HEADER {
            return Err(self.corrupt("no header record after the magic".into()));
        }
        for n in 0..self.chunks.len() {
            self.chunk(n)?;
        }
        for &id in self.frames.keys() {
            self.read_frame(id)?;
        }
        for &id in self.rejects.keys() {
            self.read_reject(id)?;
        }
        if self.items_loc.is_some() && self.goal_modalities()? != self.scan_goal_modalities()? {
            return Err(self.corrupt(format!("the {ITEMS_METADATA_NAME} record disagrees with the frames' goals")));
        }
        Ok(())
    }

    fn corrupt(&self, why: String) -> ShardError {
        ShardError::Corrupt { path: self.path.clone(), why }
    }

    fn read_at(&self, offset: u64, len: u64) -> Result<Vec<u8>> {
        let mut f = File::open(&self.path).map_err(io_err(&self.path))?;
        let mut st = ReadStats::default();
        let out = read_exact_at(&self.path, &mut f, self.file_len, offset, len, &mut st);
        self.stats.lock().unwrap_or_else(|p| p.into_inner()).bytes_read += st.bytes_read;
        out
    }

    /// Drops the cached decompressed chunks.
    pub fn clear_cache(&self) {
        self.lock_cache().clear();
    }

    /// Sets the budget of the decompressed-chunk cache in bytes (default [`Self::DEFAULT_CHUNK_CACHE_BYTES`]);
    /// the least recently used chunks beyond it are dropped, but the two used last are always kept (0:
    /// just those two). Safe to call at any time, from any thread.
    pub fn set_chunk_cache_bytes(&self, bytes: usize) {
        let mut c = self.lock_cache();
        c.limit = bytes;
        c.evict();
    }

    /// The budget of the decompressed-chunk cache in bytes.
    pub fn chunk_cache_bytes(&self) -> usize {
        self.lock_cache().limit
    }

    /// Bytes of decompressed chunks cached now.
    pub fn cached_bytes(&self) -> usize {
        self.lock_cache().bytes
    }

    fn lock_cache(&self) -> std::sync::MutexGuard<'_, ChunkCache> {
        self.cache.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Decompresses the chunks holding accepted frame `frame_id`'s messages into the cache ahead of its
    /// read (the two grids' chunks too when `grids`), so that a reader thread does not wait for them: a
    /// chunk already cached, or being decompressed by another thread, is skipped (this never waits).
    /// Returns whether the shard holds the frame; errors as the read would (a corrupt chunk).
    pub fn prefetch_frame(&self, frame_id: u64, grids: bool) -> Result<bool> {
        let Some(loc) = self.frames.get(&frame_id).copied() else {
            return Ok(false);
        };
        let mut chunks = vec![loc.info.chunk, loc.goals.chunk, loc.image.chunk];
        if grids {
            chunks.extend([loc.esdf.chunk, loc.classes.chunk]);
        }
        chunks.sort_unstable();
        chunks.dedup();
        for n in chunks {
            let cell = self.lock_cache().slot(n);
            let mut slot = match cell.try_lock() {
                Ok(slot) => slot,
                Err(std::sync::TryLockError::Poisoned(p)) => p.into_inner(),
                Err(std::sync::TryLockError::WouldBlock) => continue, // another thread decompresses it
            };
            if slot.is_none() {
                self.fill(n, &mut slot)?;
            }
        }
        Ok(true)
    }

    /// The decompressed, CRC-checked content of chunk `n` (cached; decompressed once when several threads
    /// ask for it at the same time).
    fn chunk(&self, n: usize) -> Result<Arc<Vec<u8>>> {
        let cell = self.lock_cache().slot(n);
        let mut slot = cell.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(c) = slot.as_ref() {
            self.stats.lock().unwrap_or_else(|p| p.into_inner()).chunk_cache_hits += 1;
            return Ok(c.clone());
        }
        self.fill(n, &mut slot)
    }

    /// Decompresses chunk `n` into its (locked, empty) cache slot.
    fn fill(&self, n: usize, slot: &mut Option<Arc<Vec<u8>>>) -> Result<Arc<Vec<u8>>> {
        match self.load_chunk(n) {
            Ok(out) => {
                *slot = Some(out.clone());
                self.lock_cache().loaded(n, out.len());
                Ok(out)
            }
            Err(e) => {
                self.lock_cache().forget(n);
                Err(e)
            }
        }
    }

    /// Reads, decompresses and CRC-checks chunk `n` (no cache).
    fn load_chunk(&self, n: usize) -> Result<Arc<Vec<u8>>> {
        let ci = &self.chunks[n];
        let rec = self.read_at(ci.chunk_start_offset, ci.chunk_length)?;
        let bad = |why: String| self.corrupt(format!("chunk {n} at byte {}: {why}", ci.chunk_start_offset));
        if rec.len() < 9 || rec[0] != op::CHUNK || le_u64(&rec, 1) != ci.chunk_length - 9 {
            return Err(bad("the chunk index does not point at a chunk record".into()));
        }
        let (header, data) = parse_chunk_record(&rec[9..]).map_err(bad)?;
        if header.uncompressed_size != ci.uncompressed_size
            || header.compression != ci.compression
            || header.uncompressed_size > MAX_CHUNK_UNCOMPRESSED
        {
            return Err(bad(format!(
                "chunk header ({} bytes, {:?}) disagrees with its index ({} bytes, {:?}) or is too large",
                header.uncompressed_size, header.compression, ci.uncompressed_size, ci.compression
            )));
        }
        let size = header.uncompressed_size as usize;
        let out = match header.compression {
            "zstd" => zstd::bulk::decompress(data, size).map_err(|e| bad(format!("zstd: {e}")))?,
            "" => data.to_vec(),
            other => return Err(bad(format!("unsupported compression {other:?}"))),
        };
        if out.len() != size {
            return Err(bad(format!("decompressed to {} bytes, expected {size}", out.len())));
        }
        let crc = crc32fast::hash(&out);
        if crc != header.uncompressed_crc {
            return Err(bad(format!("CRC mismatch (stored {:#010x}, computed {crc:#010x})", header.uncompressed_crc)));
        }
        self.stats.lock().unwrap_or_else(|p| p.into_inner()).chunks_decompressed += 1;
        Ok(Arc::new(out))
    }

    /// Decodes the message at `loc`, checking it is on channel `k` at frame `frame_id`'s time.
    fn decode<M: Message + Default>(&self, loc: MsgLoc, k: usize, frame_id: u64) -> Result<M> {
        let chunk = self.chunk(loc.chunk).map_err(|e| match e {
            // A damaged chunk: say which frame's read met it.
            ShardError::Corrupt { path, why } => ShardError::Corrupt { path, why: format!("frame {frame_id}: {why}") },
            other => other,
        })?;
        let bad = |why: String| self.corrupt(format!("frame {frame_id}, {}: {why}", CHANNELS[k].0));
        let at = usize::try_from(loc.offset).unwrap_or(usize::MAX);
        if at > chunk.len() || chunk.len() - at < 9 + 22 {
            return Err(bad(format!("message offset {} is outside its chunk", loc.offset)));
        }
        let (opcode, len) = (chunk[at], le_u64(&chunk, at + 1));
        if opcode != op::MESSAGE || len < 22 || len > (chunk.len() - at - 9) as u64 {
            return Err(bad(format!("no message record at offset {}", loc.offset)));
        }
        let body = &chunk[at + 9..at + 9 + len as usize];
        let (channel, log_time) = (le_u16(body, 0), le_u64(body, 6));
        if channel != self.channel_ids[k] || log_time != convert::log_time(frame_id) {
            return Err(bad(format!("the indexed message is on channel {channel} at {log_time} ns")));
        }
        M::decode(&body[22..]).map_err(|e| bad(format!("protobuf: {e}")))
    }
}

fn read_exact_at(path: &Path, file: &mut File, file_len: u64, offset: u64, len: u64, stats: &mut ReadStats) -> Result<Vec<u8>> {
    if offset.checked_add(len).is_none_or(|e| e > file_len) {
        return Err(ShardError::Corrupt {
            path: path.to_path_buf(),
            why: format!("a record at byte {offset} of {len} bytes runs past the end of the file ({file_len} bytes)"),
        });
    }
    file.seek(SeekFrom::Start(offset)).map_err(io_err(path))?;
    let mut buf = vec![0u8; len as usize];
    file.read_exact(&mut buf).map_err(io_err(path))?;
    stats.bytes_read += len;
    Ok(buf)
}

/// The parts of a chunk record the reader needs.
struct ChunkHead<'a> {
    uncompressed_size: u64,
    uncompressed_crc: u32,
    compression: &'a str,
}

/// A little-endian cursor over a record body that never reads past it.
struct Cur<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Cur<'a> {
    fn take(&mut self, n: usize) -> std::result::Result<&'a [u8], String> {
        if self.b.len() - self.at < n {
            return Err(format!("record cut short: needs {n} bytes at {}, has {}", self.at, self.b.len() - self.at));
        }
        let s = &self.b[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }
    fn u32(&mut self) -> std::result::Result<u32, String> {
        self.take(4).map(|b| le_u32(b, 0))
    }
    fn u64(&mut self) -> std::result::Result<u64, String> {
        self.take(8).map(|b| le_u64(b, 0))
    }
    fn str(&mut self) -> std::result::Result<&'a str, String> {
        let n = self.u32()? as usize;
        std::str::from_utf8(self.take(n)?).map_err(|e| format!("string is not UTF-8: {e}"))
    }
}

/// Parses a chunk record body (without opcode and length): the header and the compressed records.
fn parse_chunk_record(body: &[u8]) -> std::result::Result<(ChunkHead<'_>, &[u8]), String> {
    let mut c = Cur { b: body, at: 0 };
    let _start = c.u64()?;
    let _end = c.u64()?;
    let uncompressed_size = c.u64()?;
    let uncompressed_crc = c.u32()?;
    let compression = c.str()?;
    let compressed_size = c.u64()?;
    let data = c.take(usize::try_from(compressed_size).unwrap_or(usize::MAX)).map_err(|_| {
        format!("the chunk claims {compressed_size} compressed bytes, the record holds {}", body.len() - c.at)
    })?;
    Ok((ChunkHead { uncompressed_size, uncompressed_crc, compression }, data))
}

/// Parses a metadata record body: its name and string map.
fn parse_metadata_record(body: &[u8]) -> std::result::Result<(String, BTreeMap<String, String>), String> {
    let mut c = Cur { b: body, at: 0 };
    let name = c.str()?.to_string();
    let len = c.u32()? as usize;
    let mut m = Cur { b: c.take(len)?, at: 0 };
    let mut map = BTreeMap::new();
    while m.at < m.b.len() {
        let k = m.str()?.to_string();
        let v = m.str()?.to_string();
        if map.insert(k.clone(), v).is_some() {
            return Err(format!("key {k:?} appears twice"));
        }
    }
    Ok((name, map))
}

fn parse_meta(m: &BTreeMap<String, String>) -> std::result::Result<ShardMeta, String> {
    let get = |k: &str| m.get(k).ok_or_else(|| format!("missing key {k}"));
    let num = |k: &str| -> std::result::Result<u64, String> {
        get(k)?.parse::<u64>().map_err(|e| format!("{k}: {e}"))
    };
    if get("format")? != FORMAT_NAME {
        return Err(format!("format is {:?}, expected {FORMAT_NAME:?}", get("format")?));
    }
    let version = num("format_version")?;
    if version != FORMAT_VERSION as u64 {
        return Err(format!("format version {version}, this reader reads {FORMAT_VERSION}"));
    }
    let models: Vec<String> = serde_json::from_str(get("models")?).map_err(|e| format!("models: {e}"))?;
    let shard_index = u32::try_from(num("shard_index")?).map_err(|e| format!("shard_index: {e}"))?;
    Ok(ShardMeta {
        shard_index,
        frame_start: num("frame_start")?,
        frame_end: num("frame_end")?,
        job_spec_toml: get("job_spec_toml")?.clone(),
        seed: num("seed")?,
        source: get("source")?.clone(),
        software_version: get("software_version")?.clone(),
        models,
    })
}

#[cfg(test)]
mod cache_tests {
    use super::*;

    /// Loads chunk `n` of `size` bytes into `c` as `ShardReader::chunk` does.
    fn load(c: &mut ChunkCache, n: usize, size: usize) {
        let cell = c.slot(n);
        *cell.lock().unwrap() = Some(Arc::new(vec![0u8; size]));
        c.loaded(n, size);
    }

    fn held(c: &ChunkCache) -> Vec<usize> {
        let mut v: Vec<usize> = c.slots.iter().map(|s| s.chunk).collect();
        v.sort_unstable();
        v
    }

    #[test]
    fn the_least_recently_used_chunks_go_beyond_the_byte_budget() {
        let mut c = ChunkCache::new(30);
        for n in 0..3 {
            load(&mut c, n, 10);
        }
        assert_eq!((held(&c), c.bytes), (vec![0, 1, 2], 30));
        // Using chunk 0 again makes chunk 1 the oldest: loading chunk 3 evicts it.
        assert!(c.slot(0).lock().unwrap().is_some());
        load(&mut c, 3, 10);
        assert_eq!((held(&c), c.bytes), (vec![0, 2, 3], 30));
        // A smaller budget evicts down to it, but never below the two chunks used last.
        c.limit = 0;
        c.evict();
        assert_eq!((held(&c), c.bytes), (vec![0, 3], 20));
        c.forget(3);
        assert_eq!((held(&c), c.bytes), (vec![0], 10));
        c.clear();
        assert_eq!((held(&c), c.bytes), (vec![], 0));
    }

    #[test]
    fn a_chunk_being_loaded_is_never_evicted_and_counts_once() {
        let mut c = ChunkCache::new(10);
        load(&mut c, 0, 10);
        load(&mut c, 1, 10);
        let _loading = c.slot(2); // another thread is decompressing chunk 2
        c.evict();
        assert!(held(&c).contains(&2));
        load(&mut c, 2, 10);
        // Reporting the same load twice does not count its bytes twice.
        c.loaded(2, 10);
        assert_eq!(c.bytes, c.slots.iter().map(|s| s.size).sum::<usize>());
        assert!(c.bytes <= 20, "{}", c.bytes);
    }
}
