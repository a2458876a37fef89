//! `video:PATH[@FPS]`: RGB frames sampled at a fixed rate from a video file, decoded by FFmpeg.
//!
//! # Sampling
//!
//! Frame id `k` is the picture on screen at `t_k = start + k / FPS`: the last decoded picture whose
//! presentation timestamp (pts) is `≤ t_k` (the first picture when `t_k` precedes every pts). `start` is the
//! video stream's start time. `FPS` is a positive decimal (`5`, `2.5`) or a ratio (`30000/1001`); without
//! it, the stream's average frame rate is used, so a constant-rate clip gives every picture once. The
//! comparison is exact (integers in the stream's time base), so at the native rate frame `k` is picture
//! `k`. The frame's `timestamp_ns` is that picture's own pts relative to `start`, in nanoseconds (rounded
//! to the nearest), never `k / FPS`: sampling a variable-rate clip, or at a rate that is not a divisor of
//! the native one, reports when the picture was actually taken. Sampling faster than the video gives the
//! same picture (and timestamp) under consecutive ids.
//!
//! `len()` is the number of sample times before the end of the stream: `ceil(duration · FPS)`, the
//! duration being the stream's (or, when the stream has none, the container's).
//!
//! # Random access
//!
//! A shard is a frame range that any worker may compute in any order, so `frame(id)` must not depend on
//! what was asked before. A request seeks to the last keyframe at or before `t_k` and decodes forward. The
//! answer is checked against the packets sent since the seek: the picture due is the one with the largest
//! packet pts `≤ t_k`, and a decoder silently drops pictures it cannot reconstruct (MP4 seeks by decode
//! time, so the keyframe found may be followed by pictures that reference earlier ones; or the data is
//! damaged). When the due picture did not come out, the request seeks again [`SEEK_BACKOFF_S`] earlier,
//! then fails. Decoder states (demuxer + decoder, positioned after the last picture they returned) are
//! kept in a small pool, so sequential and windowed-parallel access (what the pipeline does) decode each
//! picture about once.
//! Decoding is single-threaded per state (rayon parallelises over frames) and the colour conversion to
//! RGB24 uses swscale with `BITEXACT | ACCURATE_RND`, so a frame's bytes do not depend on the pool's
//! history, the thread or the CPU.
//!
//! # Errors
//!
//! A file FFmpeg cannot open or that holds no video stream is a source error at open. A packet the decoder
//! rejects (corrupt data), a picture FFmpeg flags as corrupt or concealed, a due picture the decoder
//! dropped, an I/O error, or a sample time past the last decodable picture (a truncated file) is an error
//! of that frame, naming the frame, the time and the reason. Decoding resumes cleanly at the next keyframe.
//!
//! A video has no depth: [`FrameSource::frame`] of a bare `video:` source is
//! [`PerceptionError::NoGeometry`]. Its pictures feed a model through [`FrameSource::image`]:
//! `python:MODULE:FUNCTION@video:PATH[@FPS]`, or a `precomputed:DIR` whose `meta.json` says
//! `"rgb": "video:PATH[@FPS]"`.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, Once};

use ffmpeg_next as ff;
use ff::format::Pixel;
use ff::software::scaling;

use crate::{Frame, FrameSource, ImageFrame, PerceptionError, SourceInfo};

/// How far ahead (seconds) a cached decoder state decodes forward instead of seeking.
pub const FORWARD_DECODE_LIMIT_S: f64 = 2.0;
/// Decoder states kept between requests (each holds a demuxer, a decoder and its reference pictures).
pub const MAX_CACHED_DECODERS: usize = 8;
/// When the picture due at `t` does not come out after seeking to the keyframe before `t` (the seek landed
/// on a keyframe that later pictures do not start from, or data is damaged), seek again this many seconds
/// earlier, in turn; then the frame is an error.
pub const SEEK_BACKOFF_S: [f64; 2] = [1.0, 10.0];

/// A sampling rate as an exact ratio `num / den` frames per second.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameRate {
    pub num: u64,
    pub den: u64,
}

impl FrameRate {
    /// Parses `5`, `2.5` or `30000/1001` (positive, at most 9 decimals).
    pub fn parse(text: &str) -> Option<Self> {
        let text = text.trim();
        let rate = if let Some((n, d)) = text.split_once('/') {
            Self { num: n.trim().parse().ok()?, den: d.trim().parse().ok()? }
        } else {
            let (int, frac) = text.split_once('.').unwrap_or((text, ""));
            if frac.len() > 9 || !frac.bytes().all(|b| b.is_ascii_digit()) || !int.bytes().all(|b| b.is_ascii_digit()) {
                return None;
            }
            if int.is_empty() && frac.is_empty() {
                return None;
            }
            let den = 10u64.pow(frac.len() as u32);
            let int: u64 = if int.is_empty() { 0 } else { int.parse().ok()? };
            let frac_v: u64 = if frac.is_empty() { 0 } else { frac.parse().ok()? };
            Self { num: int.checked_mul(den)?.checked_add(frac_v)?, den }
        };
        (rate.num > 0 && rate.den > 0).then_some(rate)
    }

    pub fn as_f64(&self) -> f64 {
        self.num as f64 / self.den as f64
    }
}

impl std::fmt::Display for FrameRate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.den == 1 { write!(f, "{}", self.num) } else { write!(f, "{}/{}", self.num, self.den) }
    }
}

/// Splits `PATH[@FPS]`: text after the last `@` made only of digits, `.` and `/` is the rate (and must be a
/// valid one); anything else after an `@` belongs to the path.
pub fn split_video_spec(rest: &str) -> Result<(&str, Option<FrameRate>), String> {
    match rest.rsplit_once('@') {
        Some((path, rate)) if !rate.is_empty() && rate.bytes().all(|b| b.is_ascii_digit() || b == b'.' || b == b'/') => {
            let r = FrameRate::parse(rate)
                .ok_or_else(|| format!("frame rate {rate:?} is not a positive number (e.g. 5, 2.5 or 30000/1001)"))?;
            if path.is_empty() {
                return Err("expected video:PATH[@FPS]".into());
            }
            Ok((path, Some(r)))
        }
        _ => Ok((rest, None)),
    }
}

fn init_ffmpeg() {
    static INIT: Once = Once::new();
    INIT.call_once(|| {
        // `init` only registers devices/network on these versions and cannot fail in a way we could act on;
        // errors surface when a file is opened.
        let _ = ff::init();
        // Corrupt streams make the decoders log one line per macroblock; the errors reach the user as typed
        // per-frame errors instead.
        ff::log::set_level(ff::log::Level::Fatal);
    });
}

/// One positioned demuxer + decoder.
struct DecoderState {
    input: ff::format::context::Input,
    decoder: ff::decoder::Video,
    /// The latest decoded picture with pts ≤ the last target, and its pts.
    prev: Option<(i64, ff::frame::Video)>,
    /// A decoded picture past the last target (look-ahead), and its pts.
    next: Option<(i64, ff::frame::Video)>,
    /// The last target (stream ticks), `i64::MIN` right after a seek.
    position: i64,
    /// The demuxer hit the end of the file (the decoder was sent EOF).
    eof: bool,
    /// Set by a decoding error, cleared by the next keyframe: pictures in between may be damaged.
    damaged: Option<String>,
    /// The pts of the packets sent to the decoder since the seek, from the last returned picture on: the
    /// pictures that must come out. A decoder drops a picture it cannot decode (references before the
    /// seek point, corrupt data) without an error; comparing against this set catches it.
    sent: BTreeSet<i64>,
    /// The state was sought to the very start of the stream.
    from_start: bool,
}

impl DecoderState {
    fn new(input: ff::format::context::Input, decoder: ff::decoder::Video) -> Self {
        Self {
            input,
            decoder,
            prev: None,
            next: None,
            position: i64::MIN,
            eof: false,
            damaged: None,
            sent: BTreeSet::new(),
            from_start: false,
        }
    }
}

/// A video file sampled at a fixed rate (see the module docs).
pub struct VideoSource {
    path: PathBuf,
    rate: FrameRate,
    rate_given: bool,
    stream_index: usize,
    /// Stream time base `num / den` seconds per tick.
    tb_num: i64,
    tb_den: i64,
    start: i64,
    /// Duration in stream ticks.
    duration: i64,
    len: u64,
    width: u32,
    height: u32,
    codec: String,
    pool: Mutex<Vec<DecoderState>>,
}

impl std::fmt::Debug for VideoSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VideoSource")
            .field("path", &self.path)
            .field("rate", &self.rate)
            .field("len", &self.len)
            .field("size", &(self.width, self.height))
            .finish()
    }
}

impl VideoSource {
    /// Opens `path` and reads its header; `rate` defaults to the stream's average frame rate.
    pub fn open(path: impl AsRef<Path>, rate: Option<FrameRate>) -> Result<Self, PerceptionError> {
        init_ffmpeg();
        let path = path.as_ref().to_path_buf();
        let err = |reason: String| PerceptionError::Video { frame: None, path: path.clone(), reason };
        if let Err(source) = std::fs::metadata(&path) {
            return Err(PerceptionError::Io { frame: None, path, source });
        }
        let input = ff::format::input(&path).map_err(|e| err(format!("FFmpeg cannot open it: {e}")))?;
        let stream = input
            .streams()
            .best(ff::media::Type::Video)
            .ok_or_else(|| err("no video stream".into()))?;
        let tb = stream.time_base();
        let (tb_num, tb_den) = (i64::from(tb.numerator()), i64::from(tb.denominator()));
        if tb_num <= 0 || tb_den <= 0 {
            return Err(err(format!("invalid stream time base {tb_num}/{tb_den}")));
        }
        let start = match stream.start_time() {
            t if t == ff::ffi::AV_NOPTS_VALUE => 0,
            t => t,
        };
        let duration = if stream.duration() > 0 {
            stream.duration()
        } else if input.duration() > 0 {
            // Container duration in AV_TIME_BASE (µs) → stream ticks.
            (i128::from(input.duration()) * i128::from(tb_den) / (i128::from(tb_num) * 1_000_000)) as i64
        } else {
            return Err(err("the stream has no duration, so its frame count is unknown".into()));
        };
        let native = [stream.avg_frame_rate(), stream.rate()]
            .into_iter()
            .find(|r| r.numerator() > 0 && r.denominator() > 0)
            .map(|r| FrameRate { num: r.numerator() as u64, den: r.denominator() as u64 });
        let rate_given = rate.is_some();
        let rate = rate
            .or(native)
            .ok_or_else(|| err("the stream has no frame rate: give one, video:PATH@FPS".into()))?;
        let params = stream.parameters();
        let codec = ff::decoder::find(params.id())
            .map(|c| c.name().to_string())
            .ok_or_else(|| err(format!("no decoder for codec {:?} in this FFmpeg build", params.id())))?;
        let decoder = open_decoder(&stream).map_err(|e| err(format!("cannot open the {codec} decoder: {e}")))?;
        let (width, height) = (decoder.width(), decoder.height());
        if width == 0 || height == 0 {
            return Err(err("the video stream has no picture size".into()));
        }
        let stream_index = stream.index();
        // len = ceil(duration · tb · rate) = number of k with k / rate < duration.
        let num = i128::from(duration) * i128::from(tb_num) * i128::from(rate.num);
        let den = i128::from(tb_den) * i128::from(rate.den);
        let len = ((num + den - 1) / den).max(0) as u64;
        let state = DecoderState::new(input, decoder);
        Ok(Self {
            path,
            rate,
            rate_given,
            stream_index,
            tb_num,
            tb_den,
            start,
            duration,
            len,
            width,
            height,
            codec,
            pool: Mutex::new(vec![state]),
        })
    }

    /// The sampling rate.
    pub fn rate(&self) -> FrameRate {
        self.rate
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Picture size (width, height).
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// Sample time `k / rate` in stream ticks relative to the start, floored (pts are integers, so
    /// `pts ≤ t_k` ⇔ `pts ≤ floor(t_k)`).
    fn target_ticks(&self, id: u64) -> i64 {
        let num = i128::from(id) * i128::from(self.rate.den) * i128::from(self.tb_den);
        let den = i128::from(self.rate.num) * i128::from(self.tb_num);
        (num / den).min(i128::from(i64::MAX / 2)) as i64
    }

    fn ticks_to_ns(&self, ticks: i64) -> u64 {
        let num = i128::from(ticks) * i128::from(self.tb_num) * 1_000_000_000;
        let den = i128::from(self.tb_den);
        ((num * 2 + den) / (2 * den)).max(0) as u64
    }

    fn ticks_to_s(&self, ticks: i64) -> f64 {
        ticks as f64 * self.tb_num as f64 / self.tb_den as f64
    }

    fn frame_err(&self, id: u64, reason: String) -> PerceptionError {
        PerceptionError::Video { frame: Some(id), path: self.path.clone(), reason }
    }

    /// A decoder state for target `t` (absolute ticks): a cached one positioned shortly before `t`, or a
    /// cached / new one sought to the keyframe before `t`.
    fn take_state(&self, id: u64, t: i64) -> Result<DecoderState, PerceptionError> {
        let limit = (FORWARD_DECODE_LIMIT_S * self.tb_den as f64 / self.tb_num as f64) as i64;
        let mut pool = self.pool.lock().unwrap_or_else(|p| p.into_inner());
        let best = pool
            .iter()
            .enumerate()
            .filter(|(_, s)| s.position != i64::MIN && s.position <= t && t - s.position <= limit)
            .max_by_key(|(_, s)| s.position)
            .map(|(i, _)| i);
        if let Some(i) = best {
            return Ok(pool.swap_remove(i));
        }
        let reused = pool.pop();
        drop(pool);
        let mut state = match reused {
            Some(s) => s,
            None => self.new_state().map_err(|e| self.frame_err(id, e))?,
        };
        self.seek(&mut state, t).map_err(|e| self.frame_err(id, e))?;
        Ok(state)
    }

    fn new_state(&self) -> Result<DecoderState, String> {
        let input = ff::format::input(&self.path).map_err(|e| format!("FFmpeg cannot reopen it: {e}"))?;
        let stream = input.stream(self.stream_index).ok_or("the video stream disappeared")?;
        let decoder = open_decoder(&stream).map_err(|e| format!("cannot open the decoder: {e}"))?;
        Ok(DecoderState::new(input, decoder))
    }

    /// Seeks to the last keyframe at or before `t` (absolute ticks); `t = i64::MIN` rewinds to the start.
    fn seek(&self, state: &mut DecoderState, t: i64) -> Result<(), String> {
        // avformat_seek_file with stream −1 takes AV_TIME_BASE (µs); flooring keeps the keyframe ≤ t.
        let sought = if t == i64::MIN {
            state.input.seek(i64::MIN, ..)
        } else {
            let us = (i128::from(t) * i128::from(self.tb_num) * 1_000_000).div_euclid(i128::from(self.tb_den)) as i64;
            // `..us`: the largest acceptable keyframe time is `us` (inclusive in avformat_seek_file).
            state.input.seek(us, ..us)
        };
        sought.map_err(|e| format!("seek failed: {e}"))?;
        state.decoder.flush();
        state.prev = None;
        state.next = None;
        state.position = i64::MIN;
        state.eof = false;
        state.damaged = None;
        state.sent.clear();
        state.from_start = t == i64::MIN || t <= self.start;
        Ok(())
    }

    /// Decodes forward until the picture on screen at `t` (absolute ticks) is known: `prev` is the last
    /// decoded picture with pts ≤ t, `next` the first one after (or nothing at the end of the stream).
    fn advance(&self, state: &mut DecoderState, t: i64) -> Result<(), String> {
        let mut packet = ff::Packet::empty();
        loop {
            if let Some((pts, _)) = &state.next {
                if *pts <= t {
                    state.prev = state.next.take();
                    continue;
                }
                break;
            }
            let mut picture = ff::frame::Video::empty();
            match state.decoder.receive_frame(&mut picture) {
                Ok(()) => {
                    let Some(pts) = picture.pts().or_else(|| picture.timestamp()) else {
                        // A picture without any timestamp cannot be placed in time.
                        state.damaged.get_or_insert_with(|| "a decoded picture carries no timestamp".into());
                        continue;
                    };
                    if picture.is_corrupt() || picture.has_decode_errors() {
                        state.damaged.get_or_insert_with(|| "the decoder flagged a damaged picture (concealed errors)".into());
                    }
                    if let Some((prev_pts, _)) = &state.prev
                        && pts <= *prev_pts
                    {
                        // Out-of-order or duplicate pts (broken stream): keep the earlier picture.
                        continue;
                    }
                    state.next = Some((pts, picture));
                }
                Err(ff::Error::Other { errno }) if errno == libc_eagain() => {
                    if state.eof {
                        break;
                    }
                    match packet.read(&mut state.input) {
                        Ok(()) => {
                            if packet.stream() != self.stream_index {
                                continue;
                            }
                            let key = packet.is_key();
                            if let Some(pts) = packet.pts() {
                                state.sent.insert(pts);
                            }
                            match state.decoder.send_packet(&packet) {
                                Ok(()) => {
                                    if key {
                                        state.damaged = None;
                                    }
                                }
                                Err(e) => {
                                    state.damaged = Some(format!("the decoder rejected a packet: {e}"));
                                }
                            }
                        }
                        Err(ff::Error::Eof) => {
                            state.eof = true;
                            state.decoder.send_eof().map_err(|e| format!("decoder: {e}"))?;
                        }
                        Err(ff::Error::InvalidData) => {
                            state.damaged = Some("the demuxer found invalid data".into());
                        }
                        Err(e) => return Err(format!("reading the file failed: {e}")),
                    }
                }
                Err(ff::Error::Eof) => break,
                Err(e) => {
                    state.damaged = Some(format!("decoding failed: {e}"));
                    // The decoder is in an unknown state: start again from the next request's keyframe.
                    return Err(format!("decoding failed: {e}"));
                }
            }
        }
        state.position = t;
        Ok(())
    }

    /// Decodes the picture of frame `id`: (pts relative to the start, RGB24 bytes).
    fn decode(&self, id: u64) -> Result<(i64, Vec<u8>), PerceptionError> {
        if id >= self.len {
            return Err(PerceptionError::FrameOutOfRange { id, len: self.len });
        }
        let rel = self.target_ticks(id);
        let t = self.start.saturating_add(rel);
        let time = self.ticks_to_s(rel);
        let per_s = self.tb_den as f64 / self.tb_num as f64;
        let mut state = self.take_state(id, t)?;
        let mut attempt = 0;
        let pts = loop {
            self.advance(&mut state, t).map_err(|e| self.frame_err(id, e))?;
            // The picture due at t: the last sent pts ≤ t, or the stream's first picture when t precedes it.
            let due = state.sent.range(..=t).next_back().copied();
            let got = state.prev.as_ref().map(|(p, _)| *p);
            let first = state.next.as_ref().map(|(p, _)| *p);
            let ok = match due {
                Some(d) => got == Some(d),
                None => state.from_start && got.is_none() && first.is_some(),
            };
            if ok {
                break got.or(first);
            }
            let Some(back) = SEEK_BACKOFF_S.get(attempt) else {
                let what = match due {
                    Some(d) => format!("the picture at t = {:.3} s did not decode", self.ticks_to_s(d - self.start)),
                    None => "no picture at or before it decoded".to_string(),
                };
                return Err(self.frame_err(id, format!("t = {time:.3} s: {what} (missing references or corrupt data)")));
            };
            attempt += 1;
            let earlier = t.saturating_sub((back * per_s) as i64);
            let target = if earlier <= self.start { i64::MIN } else { earlier };
            let from_start_already = state.from_start;
            self.seek(&mut state, target).map_err(|e| self.frame_err(id, e))?;
            if from_start_already && target == i64::MIN {
                // Already decoded from the very start: a second time changes nothing.
                attempt = SEEK_BACKOFF_S.len();
            }
        };
        let Some(pts) = pts else {
            return Err(self.frame_err(id, format!("no picture could be decoded up to t = {time:.3} s (truncated or corrupt file)")));
        };
        // Pictures before the returned one are no longer due.
        state.sent = state.sent.split_off(&pts);
        if let Some(reason) = &state.damaged {
            let reason = format!("picture at t = {time:.3} s is damaged: {reason}");
            self.give_back(state);
            return Err(self.frame_err(id, reason));
        }
        let (last_pts, picture) = match (&state.prev, &state.next) {
            (Some((p, f)), _) | (None, Some((p, f))) => (*p, f),
            (None, None) => return Err(self.frame_err(id, "no picture".into())),
        };
        if state.eof && state.next.is_none() {
            // Past the last picture: the sample time must still fall inside that picture's display interval.
            let dur = picture.packet().duration;
            let period = if dur > 0 { dur } else { (per_s / self.rate.as_f64()).ceil() as i64 };
            if t >= last_pts.saturating_add(period) {
                let end = self.ticks_to_s(last_pts - self.start);
                let reason = format!(
                    "t = {time:.3} s is past the last decodable picture (t = {end:.3} s) although the header says the \
                     video lasts {:.3} s: truncated file?",
                    self.ticks_to_s(self.duration)
                );
                self.give_back(state);
                return Err(self.frame_err(id, reason));
            }
        }
        let rgb = to_rgb(picture, self.width, self.height).map_err(|e| self.frame_err(id, e));
        self.give_back(state);
        Ok((pts - self.start, rgb?))
    }

    fn give_back(&self, state: DecoderState) {
        let mut pool = self.pool.lock().unwrap_or_else(|p| p.into_inner());
        if pool.len() < MAX_CACHED_DECODERS {
            pool.push(state);
        }
    }
}

/// FFmpeg reports "send more input" as `AVERROR(EAGAIN)`, i.e. `Error::Other { errno: EAGAIN }`.
fn libc_eagain() -> i32 {
    ff::error::EAGAIN
}

fn open_decoder(stream: &ff::format::stream::Stream) -> Result<ff::decoder::Video, ff::Error> {
    let mut ctx = ff::codec::context::Context::from_parameters(stream.parameters())?;
    // One thread per decoder: rayon parallelises over frames, and frame threading would add latency.
    ctx.set_threading(ff::threading::Config { kind: ff::threading::Type::None, count: 1, ..Default::default() });
    ctx.decoder().video()
}

/// Converts a decoded picture to tightly packed RGB24 of the stream's size.
fn to_rgb(picture: &ff::frame::Video, width: u32, height: u32) -> Result<Vec<u8>, String> {
    let flags = scaling::Flags::BILINEAR | scaling::Flags::ACCURATE_RND | scaling::Flags::BITEXACT;
    let mut scaler = scaling::Context::get(picture.format(), picture.width(), picture.height(), Pixel::RGB24, width, height, flags)
        .map_err(|e| format!("no conversion from {:?} to RGB24: {e}", picture.format()))?;
    let mut out = ff::frame::Video::empty();
    scaler.run(picture, &mut out).map_err(|e| format!("colour conversion failed: {e}"))?;
    let stride = out.stride(0);
    let row = width as usize * 3;
    let data = out.data(0);
    let mut rgb = Vec::with_capacity(row * height as usize);
    for y in 0..height as usize {
        let line = data.get(y * stride..y * stride + row).ok_or("converted picture is smaller than expected")?;
        rgb.extend_from_slice(line);
    }
    Ok(rgb)
}

impl FrameSource for VideoSource {
    fn describe(&self) -> SourceInfo {
        SourceInfo {
            spec: self.spec(),
            kind: "video".into(),
            description: format!(
                "video {:?}: {}x{} {}, {:.3} s sampled at {} fps ({} frames); RGB only, no depth",
                self.path.display().to_string(),
                self.width,
                self.height,
                self.codec,
                self.ticks_to_s(self.duration),
                self.rate,
                self.len
            ),
            models: Vec::new(),
        }
    }

    fn len(&self) -> Option<u64> {
        Some(self.len)
    }

    fn has_geometry(&self) -> bool {
        false
    }

    fn frame(&self, id: u64) -> Result<Frame, PerceptionError> {
        if id >= self.len {
            return Err(PerceptionError::FrameOutOfRange { id, len: self.len });
        }
        Err(PerceptionError::NoGeometry { frame: id, spec: self.spec() })
    }

    fn image(&self, id: u64) -> Result<ImageFrame, PerceptionError> {
        let (pts, rgb) = self.decode(id)?;
        Ok(ImageFrame {
            id,
            timestamp_ns: self.ticks_to_ns(pts),
            width: self.width,
            height: self.height,
            rgb,
            intrinsics: None,
        })
    }
}

impl VideoSource {
    fn spec(&self) -> String {
        if self.rate_given {
            format!("video:{}@{}", self.path.display(), self.rate)
        } else {
            format!("video:{}", self.path.display())
        }
    }
}

/// Codec for [`write_video`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VideoCodec {
    /// H.264 through libx264 (`preset=veryfast`, `crf=18`).
    H264,
    /// MPEG-4 part 2 (FFmpeg's own encoder, always present), at [`MPEG4_BITS_PER_PIXEL_SECOND`].
    Mpeg4,
}

/// Bit rate of [`VideoCodec::Mpeg4`] per pixel of the picture (bits per second): near-lossless for tests.
pub const MPEG4_BITS_PER_PIXEL_SECOND: usize = 60;

/// Options of [`write_video`].
#[derive(Clone, Copy, Debug)]
pub struct VideoWriteOptions {
    pub codec: VideoCodec,
    /// Pictures per group (keyframe interval).
    pub gop: u32,
    /// B-frames between references (0 = none).
    pub max_b_frames: usize,
    /// Move the MP4 index to the front (`movflags=+faststart`).
    pub faststart: bool,
}

impl Default for VideoWriteOptions {
    fn default() -> Self {
        Self { codec: VideoCodec::H264, gop: 12, max_b_frames: 2, faststart: false }
    }
}

/// Encodes RGB24 pictures into a video file (container from the extension, e.g. `.mp4`): `frames` are
/// `(pts, rgb)` with pts in units of `1 / time_base_hz` seconds, strictly increasing; `rgb` is H×W×3.
/// Width and height must be even (4:2:0 chroma). For exporting sources as video and for tests.
pub fn write_video(
    path: &Path,
    width: u32,
    height: u32,
    time_base_hz: i32,
    frames: &[(i64, &[u8])],
    options: &VideoWriteOptions,
) -> Result<(), PerceptionError> {
    init_ffmpeg();
    let err = |reason: String| PerceptionError::Video { frame: None, path: path.to_path_buf(), reason };
    if width == 0 || height == 0 || width % 2 != 0 || height % 2 != 0 {
        return Err(err(format!("{width}x{height}: width and height must be even and non-zero")));
    }
    if time_base_hz <= 0 {
        return Err(err(format!("time base {time_base_hz} Hz must be > 0")));
    }
    let n = width as usize * height as usize * 3;
    for (k, (pts, rgb)) in frames.iter().enumerate() {
        if rgb.len() != n {
            return Err(err(format!("picture {k} holds {} bytes, expected {n}", rgb.len())));
        }
        if k > 0 && *pts <= frames[k - 1].0 {
            return Err(err(format!("picture {k}: pts {pts} does not increase")));
        }
    }
    let tb = ff::Rational(1, time_base_hz);
    let mut octx = ff::format::output(path).map_err(|e| err(format!("cannot create: {e}")))?;
    let global_header = octx.format().flags().contains(ff::format::Flags::GLOBAL_HEADER);
    let codec = match options.codec {
        VideoCodec::H264 => ff::encoder::find_by_name("libx264"),
        VideoCodec::Mpeg4 => ff::encoder::find(ff::codec::Id::MPEG4),
    }
    .ok_or_else(|| err(format!("this FFmpeg build has no {:?} encoder", options.codec)))?;
    let mut enc = ff::codec::context::Context::new_with_codec(codec)
        .encoder()
        .video()
        .map_err(|e| err(format!("encoder: {e}")))?;
    enc.set_width(width);
    enc.set_height(height);
    enc.set_format(Pixel::YUV420P);
    enc.set_time_base(tb);
    enc.set_gop(options.gop.max(1));
    enc.set_max_b_frames(options.max_b_frames);
    if global_header {
        enc.set_flags(ff::codec::Flags::GLOBAL_HEADER);
    }
    let mut opts = ff::Dictionary::new();
    match options.codec {
        VideoCodec::H264 => {
            opts.set("preset", "veryfast");
            opts.set("crf", "18");
            opts.set("threads", "1");
        }
        VideoCodec::Mpeg4 => enc.set_bit_rate(MPEG4_BITS_PER_PIXEL_SECOND * width as usize * height as usize),
    }
    let mut encoder = enc.open_with(opts).map_err(|e| err(format!("cannot open the encoder: {e}")))?;
    {
        let mut ost = octx.add_stream(codec).map_err(|e| err(format!("add stream: {e}")))?;
        ost.set_parameters(&encoder);
        ost.set_time_base(tb);
    }
    let mut header = ff::Dictionary::new();
    if options.faststart {
        header.set("movflags", "+faststart");
    }
    octx.write_header_with(header).map_err(|e| err(format!("write header: {e}")))?;
    let ost_tb = octx.stream(0).map(|s| s.time_base()).unwrap_or(tb);

    let mut scaler = scaling::Context::get(Pixel::RGB24, width, height, Pixel::YUV420P, width, height, scaling::Flags::BILINEAR | scaling::Flags::ACCURATE_RND | scaling::Flags::BITEXACT)
        .map_err(|e| err(format!("scaler: {e}")))?;
    let mut rgb_frame = ff::frame::Video::new(Pixel::RGB24, width, height);
    let mut yuv = ff::frame::Video::empty();
    // Each picture lasts until the next one (the last as long as the one before), so the stream's duration
    // covers the last picture's display interval.
    let durations: std::collections::BTreeMap<i64, i64> = frames
        .iter()
        .enumerate()
        .map(|(k, (pts, _))| {
            let d = match (frames.get(k + 1), k.checked_sub(1).and_then(|j| frames.get(j))) {
                (Some((next, _)), _) => next - pts,
                (None, Some((prev, _))) => pts - prev,
                (None, None) => 1,
            };
            (*pts, d)
        })
        .collect();
    let mut packet = ff::Packet::empty();
    let mut drain = |encoder: &mut ff::encoder::Video, octx: &mut ff::format::context::Output| -> Result<(), PerceptionError> {
        while encoder.receive_packet(&mut packet).is_ok() {
            if let Some(d) = packet.pts().and_then(|p| durations.get(&p)) {
                packet.set_duration(*d);
            }
            packet.set_stream(0);
            packet.rescale_ts(tb, ost_tb);
            packet.write_interleaved(octx).map_err(|e| err(format!("write: {e}")))?;
        }
        Ok(())
    };
    let row = width as usize * 3;
    for (pts, rgb) in frames {
        let stride = rgb_frame.stride(0);
        let data = rgb_frame.data_mut(0);
        for (y, line) in rgb.chunks_exact(row).enumerate() {
            data[y * stride..y * stride + row].copy_from_slice(line);
        }
        scaler.run(&rgb_frame, &mut yuv).map_err(|e| err(format!("colour conversion: {e}")))?;
        yuv.set_pts(Some(*pts));
        encoder.send_frame(&yuv).map_err(|e| err(format!("encode: {e}")))?;
        drain(&mut encoder, &mut octx)?;
    }
    encoder.send_eof().map_err(|e| err(format!("encode: {e}")))?;
    drain(&mut encoder, &mut octx)?;
    octx.write_trailer().map_err(|e| err(format!("write trailer: {e}")))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rayon::prelude::*;

    const W: u32 = 96;
    const H: u32 = 48;
    const BITS: usize = 6;

    fn tempdir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("vega-video-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    /// Picture `k`: `BITS` vertical stripes, white for a one bit of `k` (MSB left), dark for a zero.
    fn picture(k: usize) -> Vec<u8> {
        let stripe = W as usize / BITS;
        let mut rgb = vec![0u8; (W * H * 3) as usize];
        for y in 0..H as usize {
            for x in 0..W as usize {
                let bit = (k >> (BITS - 1 - (x / stripe).min(BITS - 1))) & 1;
                let v = if bit == 1 { 235 } else { 16 };
                let i = (y * W as usize + x) * 3;
                rgb[i..i + 3].copy_from_slice(&[v, v, v]);
            }
        }
        rgb
    }

    /// Reads the number back from the stripe centres (robust to lossy coding).
    fn number(rgb: &[u8]) -> usize {
        let stripe = W as usize / BITS;
        let y = H as usize / 2;
        (0..BITS).fold(0, |acc, b| {
            let x = b * stripe + stripe / 2;
            let i = (y * W as usize + x) * 3;
            (acc << 1) | usize::from(rgb[i] > 128)
        })
    }

    fn write_clip(path: &Path, pts: &[i64], hz: i32, options: &VideoWriteOptions) {
        let pics: Vec<Vec<u8>> = (0..pts.len()).map(picture).collect();
        let frames: Vec<(i64, &[u8])> = pts.iter().zip(&pics).map(|(&p, f)| (p, f.as_slice())).collect();
        write_video(path, W, H, hz, &frames, options).unwrap();
    }

    fn ns(pts: i64, hz: i64) -> u64 {
        ((pts as i128 * 1_000_000_000 * 2 + hz as i128) / (2 * hz as i128)) as u64
    }

    #[test]
    fn frame_rates_parse_exactly() {
        assert_eq!(FrameRate::parse("5"), Some(FrameRate { num: 5, den: 1 }));
        assert_eq!(FrameRate::parse("2.5"), Some(FrameRate { num: 25, den: 10 }));
        assert_eq!(FrameRate::parse("30000/1001"), Some(FrameRate { num: 30000, den: 1001 }));
        for bad in ["0", "", ".", "-1", "1/0", "x", "1.2.3", "0.0"] {
            assert_eq!(FrameRate::parse(bad), None, "{bad:?}");
        }
        assert_eq!(split_video_spec("a/b.mp4@10").unwrap(), ("a/b.mp4", Some(FrameRate { num: 10, den: 1 })));
        assert_eq!(split_video_spec("me@host/clip.mp4").unwrap(), ("me@host/clip.mp4", None));
        assert_eq!(split_video_spec("clip.mp4").unwrap(), ("clip.mp4", None));
        assert!(split_video_spec("clip.mp4@0").is_err());
        assert!(split_video_spec("@5").is_err());
    }

    #[test]
    fn h264_mp4_sampled_at_a_lower_rate_gives_the_right_pictures_and_their_pts() {
        let dir = tempdir("h264");
        let path = dir.join("clip.mp4");
        // 30 pictures at 30 fps in a 90 kHz time base: 1 s.
        let pts: Vec<i64> = (0..30).map(|k| k * 3000).collect();
        write_clip(&path, &pts, 90_000, &VideoWriteOptions::default());

        let native = VideoSource::open(&path, None).unwrap();
        assert_eq!(native.rate(), FrameRate { num: 30, den: 1 });
        assert_eq!(native.len(), Some(30));
        assert!(!native.has_geometry());
        for k in 0..30u64 {
            let img = native.image(k).unwrap();
            assert_eq!(number(&img.rgb), k as usize, "native frame {k}");
            assert_eq!((img.width, img.height, img.rgb.len()), (W, H, (W * H * 3) as usize));
        }

        let src = open_source_at(&path, "10");
        assert_eq!(src.len(), Some(10), "ceil(1 s · 10 fps)");
        for j in 0..10u64 {
            let img = src.image(j).unwrap();
            assert_eq!(number(&img.rgb), 3 * j as usize, "frame {j} at 10 fps is picture {}", 3 * j);
            // Read back in the file's time base, so the expected value is the pts the muxer kept.
            assert_eq!(img.timestamp_ns, j * 100_000_000, "frame {j}");
            assert_eq!(img.id, j);
        }
        // 7 fps does not divide 30: frame j is the last picture with pts ≤ j / 7 s, stamped with its own pts.
        let src = open_source_at(&path, "7");
        assert_eq!(src.len(), Some(7));
        for j in 0..7u64 {
            let k = (j * 30 / 7) as usize;
            let img = src.image(j).unwrap();
            assert_eq!(number(&img.rgb), k, "frame {j} at 7 fps");
            assert_eq!(img.timestamp_ns, ns(k as i64 * 3000, 90_000), "frame {j} carries picture {k}'s pts");
        }
        // Faster than the video: pictures repeat under consecutive ids.
        let src = open_source_at(&path, "60");
        assert_eq!(src.len(), Some(60));
        assert_eq!(number(&src.image(41).unwrap().rgb), 20);
        assert!(matches!(src.image(60), Err(PerceptionError::FrameOutOfRange { id: 60, len: 60 })));
        assert!(matches!(src.frame(3), Err(PerceptionError::NoGeometry { frame: 3, .. })));
        let msg = src.frame(3).unwrap_err().to_string();
        assert!(msg.contains("frame 3") && msg.contains("python:") && msg.contains("precomputed:"), "{msg}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    fn open_source_at(path: &Path, rate: &str) -> Box<dyn FrameSource> {
        crate::open_source(&format!("video:{}@{rate}", path.display())).unwrap()
    }

    #[test]
    fn random_and_parallel_access_give_the_bytes_of_sequential_access() {
        let dir = tempdir("random");
        let path = dir.join("clip.mp4");
        let pts: Vec<i64> = (0..30).map(|k| k * 3000).collect();
        // Long GOP with B-frames: random access must seek to a keyframe and decode forward.
        write_clip(&path, &pts, 90_000, &VideoWriteOptions { gop: 10, max_b_frames: 3, ..Default::default() });
        let sequential: Vec<ImageFrame> = {
            let src = VideoSource::open(&path, None).unwrap();
            (0..30).map(|k| src.image(k).unwrap()).collect()
        };
        let src = VideoSource::open(&path, None).unwrap();
        // A fixed permutation: backwards jumps, forward jumps across GOPs, repeats.
        let order = [29u64, 0, 17, 3, 3, 28, 10, 9, 11, 1, 20, 19, 5, 25, 2];
        for &k in &order {
            assert_eq!(src.image(k).unwrap(), sequential[k as usize], "frame {k} after random access");
        }
        let parallel: Vec<ImageFrame> = (0..30u64).into_par_iter().map(|k| src.image(k).unwrap()).collect();
        assert_eq!(parallel, sequential);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn variable_frame_rate_timestamps_come_from_the_pts() {
        let dir = tempdir("vfr");
        let path = dir.join("vfr.mp4");
        // Milliseconds: irregular gaps, as a phone camera records.
        let pts: Vec<i64> = vec![0, 40, 80, 200, 240, 500, 540, 580, 700, 760, 900, 950];
        // No B-frames, as phones record: MP4 durations come from decode-order deltas.
        write_clip(&path, &pts, 1000, &VideoWriteOptions { max_b_frames: 0, ..Default::default() });
        let src = open_source_at(&path, "10");
        let len = src.len().unwrap();
        assert!(len >= 10, "≈ 0.95 s + last picture at 10 fps: {len} ({})", src.describe().description);
        for j in 0..10u64 {
            let t = j as i64 * 100;
            let k = pts.iter().rposition(|&p| p <= t).unwrap();
            let img = src.image(j).unwrap();
            assert_eq!(number(&img.rgb), k, "frame {j} (t = {t} ms) shows picture {k}");
            assert_eq!(img.timestamp_ns, pts[k] as u64 * 1_000_000, "frame {j}: picture {k}'s pts, not j / fps");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn mpeg4_in_matroska_decodes_too() {
        let dir = tempdir("mkv");
        let path = dir.join("clip.mkv");
        let pts: Vec<i64> = (0..12).map(|k| k * 40).collect();
        write_clip(&path, &pts, 1000, &VideoWriteOptions { codec: VideoCodec::Mpeg4, gop: 4, max_b_frames: 0, faststart: false });
        let src = VideoSource::open(&path, Some(FrameRate { num: 25, den: 1 })).unwrap();
        assert!(src.describe().description.contains("mpeg4"), "{}", src.describe().description);
        for k in [0u64, 5, 11, 2] {
            let img = src.image(k).unwrap();
            assert_eq!(number(&img.rgb), k as usize);
            assert_eq!(img.timestamp_ns, k * 40_000_000);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Deterministic bytes for corrupting files.
    fn noise(n: usize, seed: u64) -> Vec<u8> {
        let mut x = seed;
        (0..n)
            .map(|_| {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                (x >> 56) as u8
            })
            .collect()
    }

    #[test]
    fn corrupt_and_truncated_files_give_typed_errors_never_a_panic() {
        let dir = tempdir("corrupt");
        let good = dir.join("good.mp4");
        let pts: Vec<i64> = (0..60).map(|k| k * 3000).collect();
        let opts = VideoWriteOptions { gop: 6, faststart: true, ..Default::default() };
        write_clip(&good, &pts, 90_000, &opts);
        let bytes = std::fs::read(&good).unwrap();

        // Random bytes in the middle of the (front-indexed) file: the header opens; every frame is either
        // right or an error naming it; the pictures before the damage are right.
        let bad = dir.join("corrupt.mp4");
        let mut damaged = bytes.clone();
        let (a, b) = (bytes.len() / 2, bytes.len() / 2 + bytes.len() / 8);
        damaged[a..b].copy_from_slice(&noise(b - a, 7));
        std::fs::write(&bad, &damaged).unwrap();
        let src = VideoSource::open(&bad, None).unwrap();
        let mut errors = 0;
        let mut right = 0;
        for k in 0..60u64 {
            match src.image(k) {
                Ok(img) => right += usize::from(number(&img.rgb) == k as usize),
                Err(e) => {
                    errors += 1;
                    assert!(matches!(e, PerceptionError::Video { frame: Some(f), .. } if f == k), "{e}");
                    assert!(e.to_string().contains(&format!("frame {k}")), "{e}");
                }
            }
        }
        assert!(errors > 0, "random bytes over an eighth of the stream went unnoticed");
        assert!(right >= 12, "the first GOPs precede the damage: {right} right");
        // Decoding recovers: sequential and random access agree after the damage.
        let again = VideoSource::open(&bad, None).unwrap();
        for k in [59u64, 0, 40] {
            assert_eq!(again.image(k).ok(), src.image(k).ok(), "frame {k}");
        }

        // Truncated with the index in front: early frames decode, late ones are per-frame errors.
        let cut = dir.join("cut.mp4");
        std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
        let src = VideoSource::open(&cut, None).unwrap();
        assert_eq!(number(&src.image(0).unwrap().rgb), 0);
        let e = src.image(59).unwrap_err();
        assert!(matches!(e, PerceptionError::Video { frame: Some(59), .. }), "{e}");

        // Truncated with the index at the end (FFmpeg's default): the file does not open.
        let tail = dir.join("tail.mp4");
        write_clip(&tail, &pts, 90_000, &VideoWriteOptions { faststart: false, ..opts });
        let t = std::fs::read(&tail).unwrap();
        std::fs::write(&tail, &t[..t.len() / 2]).unwrap();
        let e = VideoSource::open(&tail, None).unwrap_err();
        assert!(matches!(e, PerceptionError::Video { frame: None, .. }), "{e}");

        // Not a video at all, and a missing file.
        let junk = dir.join("junk.mp4");
        std::fs::write(&junk, noise(4096, 3)).unwrap();
        assert!(matches!(VideoSource::open(&junk, None), Err(PerceptionError::Video { frame: None, .. })));
        assert!(matches!(VideoSource::open(dir.join("missing.mp4"), None), Err(PerceptionError::Io { .. })));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_precomputed_folder_takes_rgb_and_timestamps_from_its_video() {
        use crate::{PrecomputedSource, SyntheticParams, SyntheticSource, write_precomputed_frame};
        let dir = tempdir("precomputed");
        let pts: Vec<i64> = (0..30).map(|k| k * 3000).collect();
        write_clip(&dir.join("clip.mp4"), &pts, 90_000, &VideoWriteOptions::default());
        let synth = SyntheticSource::new(5, SyntheticParams { width: W, height: H, ..SyntheticParams::default() }).unwrap();
        for k in 0..4u64 {
            let f = synth.frame(k).unwrap();
            write_precomputed_frame(&dir, &format!("f{k:03}"), &f).unwrap();
            std::fs::remove_file(dir.join(format!("f{k:03}.png"))).unwrap();
        }
        std::fs::write(dir.join("meta.json"), r#"{"models": ["MoGe-2"], "rgb": "video:clip.mp4@10"}"#).unwrap();
        let src = crate::open_source(&format!("precomputed:{}", dir.display())).unwrap();
        assert_eq!(src.len(), Some(4));
        assert!(src.describe().description.contains("video:clip.mp4@10"));
        for k in 0..4u64 {
            let f = src.frame(k).unwrap();
            assert_eq!(number(&f.rgb), 3 * k as usize, "frame {k}: RGB of the video's frame {k} at 10 fps");
            assert_eq!(f.timestamp_ns, k * 100_000_000);
            assert_eq!(f.points.len(), (W * H) as usize);
            assert_eq!(f.mask, synth.frame(k).unwrap().mask);
        }
        // Both an image and a video, a frame rate and a video, or a non-video rgb: manifest errors.
        std::fs::write(dir.join("f000.png"), b"").unwrap();
        assert!(matches!(PrecomputedSource::open(&dir), Err(PerceptionError::Manifest { .. })));
        std::fs::remove_file(dir.join("f000.png")).unwrap();
        std::fs::write(dir.join("meta.json"), r#"{"frame_rate": 10, "rgb": "video:clip.mp4"}"#).unwrap();
        assert!(matches!(PrecomputedSource::open(&dir), Err(PerceptionError::Manifest { .. })));
        std::fs::write(dir.join("meta.json"), r#"{"rgb": "synthetic:0"}"#).unwrap();
        assert!(matches!(PrecomputedSource::open(&dir), Err(PerceptionError::Manifest { .. })));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
