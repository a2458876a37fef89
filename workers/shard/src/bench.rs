//! VEGA-Bench over shards: frame lookup across a directory of shards, the predictions format, baselines.
//!
//! Predictions are JSON Lines, one trajectory per line, in the robot frame with `p0` = the robot's start:
//!
//! ```text
//! {"frame_id": 12, "goal_index": 3, "modality": "wp", "points": [[0.0, 0.0], [0.01, 0.0], ...]}
//! ```
//!
//! `modality` is `"text"`, `"box"` or `"wp"` and may be left out (then `"wp"`). Other keys are ignored.

use std::collections::BTreeMap;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

use crate::reader::ShardReader;
use crate::records::{FrameRecord, ModalityRecord};
use crate::{Result, ShardError, io_err};

/// One predicted trajectory for one goal in one modality.
#[derive(Clone, Debug, PartialEq)]
pub struct Prediction {
    pub frame_id: u64,
    pub goal_index: u32,
    pub modality: ModalityRecord,
    /// `(x, y)` in metres, robot frame, start first.
    pub points: Vec<[f64; 2]>,
}

/// One shard, or every `shard-*.mcap` of a directory, as one benchmark.
#[derive(Debug)]
pub struct Bench {
    path: PathBuf,
    shards: Vec<ShardReader>,
    /// frame id → shard position.
    frames: BTreeMap<u64, usize>,
    /// The shard read last: moving to another shard drops its chunk cache, so a bench holds at most one
    /// shard's cached chunks whatever the number of shards.
    last: std::sync::Mutex<Option<usize>>,
}

impl Bench {
    /// Opens a shard file, or every `shard-*.mcap` in a directory (sorted by name). Fails when a frame id
    /// appears in two shards or a directory holds no shard.
    pub fn open(path: impl AsRef<Path>) -> Result<Bench> {
        let path = path.as_ref().to_path_buf();
        let meta = std::fs::metadata(&path).map_err(io_err(&path))?;
        let files = if meta.is_dir() {
            let mut v = Vec::new();
            for e in std::fs::read_dir(&path).map_err(io_err(&path))? {
                let e = e.map_err(io_err(&path))?;
                let name = e.file_name();
                let name = name.to_string_lossy();
                if name.starts_with("shard-") && name.ends_with(".mcap") && e.path().is_file() {
                    v.push(e.path());
                }
            }
            v.sort();
            if v.is_empty() {
                return Err(ShardError::NoShards { path });
            }
            v
        } else {
            vec![path.clone()]
        };
        let mut shards = Vec::with_capacity(files.len());
        let mut frames = BTreeMap::new();
        for f in files {
            let r = ShardReader::open(&f)?;
            let pos = shards.len();
            for id in r.frame_ids() {
                if let Some(prev) = frames.insert(id, pos) {
                    let first: &ShardReader = &shards[prev];
                    return Err(ShardError::DuplicateFrame { frame_id: id, first: first.path().to_path_buf(), second: f });
                }
            }
            shards.push(r);
        }
        Ok(Bench { path, shards, frames, last: std::sync::Mutex::new(None) })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn shards(&self) -> &[ShardReader] {
        &self.shards
    }

    /// Accepted frame ids across all shards, ascending.
    pub fn frame_ids(&self) -> Vec<u64> {
        self.frames.keys().copied().collect()
    }

    pub fn n_frames(&self) -> usize {
        self.frames.len()
    }

    /// The accepted frame `frame_id`, from whichever shard holds it.
    pub fn read_frame(&self, frame_id: u64) -> Result<Option<FrameRecord>> {
        let Some(&k) = self.frames.get(&frame_id) else {
            return Ok(None);
        };
        {
            let mut last = self.last.lock().unwrap_or_else(|p| p.into_inner());
            if let Some(prev) = *last
                && prev != k
            {
                self.shards[prev].clear_cache();
            }
            *last = Some(k);
        }
        self.shards[k].read_frame(frame_id)
    }

    /// Every accepted frame's goals and their modalities, ascending frame id, over all shards (see
    /// [`ShardReader::goal_modalities`]: no chunk is decompressed for shards with a `vega.items` record).
    pub fn goal_modalities(&self) -> Result<Vec<crate::FrameModalities>> {
        let mut out = Vec::with_capacity(self.frames.len());
        for s in &self.shards {
            out.extend(s.goal_modalities()?);
        }
        out.sort_by_key(|f| f.frame_id);
        Ok(out)
    }

    /// The shard holding accepted frame `frame_id`.
    pub fn shard_of(&self, frame_id: u64) -> Option<&ShardReader> {
        self.frames.get(&frame_id).map(|&k| &self.shards[k])
    }
}

/// Parameters of the straight-line baseline.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StraightParams {
    /// Constant speed toward the goal (m/s).
    pub speed: f64,
    /// Sample period (s).
    pub dt: f64,
    /// Horizon (s); the path has `round(horizon / dt) + 1` points.
    pub horizon: f64,
}

impl StraightParams {
    pub const SPEED: f64 = 1.0;
    /// The supervision rate (100 Hz).
    pub const DT: f64 = 0.01;
    /// The MPPI horizon (5 s).
    pub const HORIZON: f64 = 5.0;
}

impl Default for StraightParams {
    fn default() -> Self {
        Self { speed: Self::SPEED, dt: Self::DT, horizon: Self::HORIZON }
    }
}

/// A constant-speed straight line from `(0, 0)` toward the goal, stopping at it.
pub fn straight_line(goal: [f64; 2], p: &StraightParams) -> Result<Vec<[f64; 2]>> {
    let ok = p.speed.is_finite() && p.speed >= 0.0 && p.dt.is_finite() && p.dt > 0.0 && p.horizon.is_finite() && p.horizon >= 0.0;
    let steps = (p.horizon / p.dt).round();
    if !ok || steps > 10_000_000.0 {
        return Err(ShardError::InvalidRecord {
            frame_id: None,
            why: format!("straight baseline needs speed ≥ 0, dt > 0, horizon ≥ 0 and at most 1e7 steps, got {p:?}"),
        });
    }
    let dist = (goal[0] * goal[0] + goal[1] * goal[1]).sqrt();
    let dir = if dist > 0.0 { [goal[0] / dist, goal[1] / dist] } else { [0.0, 0.0] };
    Ok((0..=steps as usize)
        .map(|k| {
            let s = (p.speed * k as f64 * p.dt).min(dist);
            if s >= dist { goal } else { [dir[0] * s, dir[1] * s] }
        })
        .collect())
}

/// The straight-line baseline for every goal of every frame, in each of the goal's modalities.
pub fn baseline_straight(bench: &Bench, params: &StraightParams) -> Result<Vec<Prediction>> {
    let mut out = Vec::new();
    for id in bench.frame_ids() {
        let Some(f) = bench.read_frame(id)? else { continue };
        for g in &f.goals {
            let points = straight_line([g.waypoint[0] as f64, g.waypoint[1] as f64], params)?;
            for m in g.modalities() {
                out.push(Prediction { frame_id: id, goal_index: g.index, modality: m, points: points.clone() });
            }
        }
    }
    Ok(out)
}

/// The shards' own MPPI reference paths (100 Hz) as predictions, for every goal and each of its modalities.
pub fn baseline_reference(bench: &Bench) -> Result<Vec<Prediction>> {
    let mut out = Vec::new();
    for id in bench.frame_ids() {
        let Some(f) = bench.read_frame(id)? else { continue };
        for (g, t) in f.goals.iter().zip(&f.trajectories) {
            let points: Vec<[f64; 2]> = t.path_100hz.iter().map(|p| [p[0] as f64, p[1] as f64]).collect();
            for m in g.modalities() {
                out.push(Prediction { frame_id: id, goal_index: g.index, modality: m, points: points.clone() });
            }
        }
    }
    Ok(out)
}

fn parse_prediction(v: &serde_json::Value) -> std::result::Result<Prediction, String> {
    let obj = v.as_object().ok_or("a line must be a JSON object")?;
    let frame_id = obj
        .get("frame_id")
        .ok_or("missing \"frame_id\"")?
        .as_u64()
        .ok_or("\"frame_id\" must be a non-negative integer")?;
    let goal_index = obj
        .get("goal_index")
        .ok_or("missing \"goal_index\"")?
        .as_u64()
        .and_then(|g| u32::try_from(g).ok())
        .ok_or("\"goal_index\" must be a non-negative integer below 2^32")?;
    let modality = match obj.get("modality") {
        None | Some(serde_json::Value::Null) => ModalityRecord::Waypoint,
        Some(m) => {
            let s = m.as_str().ok_or("\"modality\" must be a string")?;
            ModalityRecord::parse(s).ok_or_else(|| format!("unknown modality {s:?} (expected \"text\", \"box\" or \"wp\")"))?
        }
    };
    let pts = obj.get("points").ok_or("missing \"points\"")?.as_array().ok_or("\"points\" must be an array")?;
    if pts.is_empty() {
        return Err("\"points\" is empty".into());
    }
    let mut points = Vec::with_capacity(pts.len());
    for (i, p) in pts.iter().enumerate() {
        let xy = p.as_array().filter(|a| a.len() == 2).ok_or_else(|| format!("points[{i}] must be [x, y]"))?;
        let (x, y) = (xy[0].as_f64(), xy[1].as_f64());
        match (x, y) {
            (Some(x), Some(y)) if x.is_finite() && y.is_finite() => points.push([x, y]),
            _ => return Err(format!("points[{i}] must hold two finite numbers")),
        }
    }
    Ok(Prediction { frame_id, goal_index, modality, points })
}

/// Reads a predictions file (JSON Lines; blank lines are skipped). Errors name the line; a second
/// prediction for the same (frame, goal, modality) is an error.
pub fn read_predictions_jsonl(path: impl AsRef<Path>) -> Result<Vec<Prediction>> {
    let path = path.as_ref();
    let f = std::fs::File::open(path).map_err(io_err(path))?;
    let mut out = Vec::new();
    let mut seen: BTreeMap<(u64, u32, ModalityRecord), usize> = BTreeMap::new();
    for (i, line) in std::io::BufReader::new(f).lines().enumerate() {
        let n = i + 1;
        let err = |why: String| ShardError::Predictions { path: path.to_path_buf(), line: n, why };
        let line = line.map_err(|e| err(format!("cannot read the line: {e}")))?;
        if line.trim().is_empty() {
            continue;
        }
        let v: serde_json::Value = serde_json::from_str(&line).map_err(|e| err(format!("not JSON: {e}")))?;
        let p = parse_prediction(&v).map_err(err)?;
        if let Some(prev) = seen.insert((p.frame_id, p.goal_index, p.modality), n) {
            return Err(err(format!(
                "second prediction for frame {} goal {} modality {} (the first is on line {prev})",
                p.frame_id, p.goal_index, p.modality
            )));
        }
        out.push(p);
    }
    Ok(out)
}

/// Writes predictions as JSON Lines (the format [`read_predictions_jsonl`] reads).
pub fn write_predictions_jsonl(path: impl AsRef<Path>, predictions: &[Prediction]) -> Result<()> {
    let path = path.as_ref();
    let f = std::fs::File::create(path).map_err(io_err(path))?;
    let mut w = std::io::BufWriter::new(f);
    for p in predictions {
        let v = serde_json::json!({
            "frame_id": p.frame_id,
            "goal_index": p.goal_index,
            "modality": p.modality.as_str(),
            "points": p.points,
        });
        writeln!(w, "{v}").map_err(io_err(path))?;
    }
    w.flush().map_err(io_err(path))?;
    Ok(())
}
