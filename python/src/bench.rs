//! `_Bench` (one shard or a directory of shards) and evaluation.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};
use vega_shard::evaluate::{EvalReport, evaluate as rust_evaluate};
use vega_shard::{Bench, ModalityRecord, Prediction, StraightParams};

use crate::convert::{DecodedFrame, ImageMode, frame_dict};
use crate::errors::{shard_err, value_err};
use crate::pipeline::Pipeline;
use crate::tuples::{ChunkBudget, FrameTuples, ImageDecoder, TupleSpec, build_many, check_image_size, modality_id, to_planar, tuples_dict};

/// An open VEGA-Bench (the Rust `vega_shard::Bench`): one shard file or every `shard-*.mcap` of a
/// directory. Thread-safe; not picklable (open one per process).
#[pyclass(frozen, name = "_Bench", module = "vega_bench._vega_bench")]
pub struct PyBench {
    inner: Arc<Bench>,
    /// The decompressed-chunk cache of `frame_tuples` across the shards.
    budget: Arc<ChunkBudget>,
}

/// `items()`'s arrays: frame ids, goal indices, modality ids.
type ItemArrays<'py> = (Bound<'py, PyArray1<u64>>, Bound<'py, PyArray1<u32>>, Bound<'py, PyArray1<u8>>);

/// A read-ahead pipeline over a bench (`_Bench.pipeline(...)`, see `crate::pipeline`): worker threads
/// building the tuples of the frames scheduled next while Python consumes the current ones. Not
/// picklable; a forked child must make its own.
#[pyclass(frozen, weakref, name = "_Pipeline", module = "vega_bench._vega_bench")]
pub struct PyPipeline {
    bench: Arc<Bench>,
    inner: Pipeline,
    /// Threads a caller-built batch (frames no worker had started) is decoded on.
    threads: usize,
}

#[pymethods]
impl PyPipeline {
    /// The frames expected next, in order (replaces the previous plan; built frames not listed are
    /// dropped).
    fn schedule(&self, frame_ids: Vec<u64>) {
        self.inner.schedule(&frame_ids);
    }

    /// The tuples of `frame_ids` as `_Bench.frame_tuples` gives them (a list of dicts, `None` for a frame
    /// the bench does not hold), waiting without the GIL for frames being built and building the others;
    /// raises the error of the first failing frame.
    fn take<'py>(&self, py: Python<'py>, frame_ids: Vec<u64>) -> PyResult<Bound<'py, PyList>> {
        let built = py.detach(|| self.inner.take_many(&frame_ids, self.threads));
        let mut ok = Vec::with_capacity(built.len());
        for (b, &id) in built.into_iter().zip(&frame_ids) {
            let ctx = self.bench.shard_of(id).map_or(self.bench.path(), |s| s.path()).to_path_buf();
            ok.push(b.map_err(|e| shard_err(py, e, Some(&ctx)))?);
        }
        tuples_list(py, ok)
    }

    /// Waits (without the GIL) until no worker is building, and keeps them from starting frames until
    /// `resume()` (called before a fork).
    fn pause(&self, py: Python<'_>) {
        py.detach(|| self.inner.pause());
    }

    fn resume(&self) {
        self.inner.resume();
    }

    /// Worker threads.
    #[getter]
    fn threads(&self) -> usize {
        self.inner.threads()
    }

    /// Counters: `built_ahead`, `taken_ready`, `waited`, `built_by_caller`, `discarded`, and `ready` (built,
    /// not taken yet).
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.inner.stats();
        let d = PyDict::new(py);
        d.set_item("built_ahead", s.built_ahead)?;
        d.set_item("taken_ready", s.taken_ready)?;
        d.set_item("waited", s.waited)?;
        d.set_item("built_by_caller", s.built_by_caller)?;
        d.set_item("discarded", s.discarded)?;
        d.set_item("ready", s.ready)?;
        Ok(d)
    }
}

fn tuples_list(py: Python<'_>, built: Vec<Option<FrameTuples>>) -> PyResult<Bound<'_, PyList>> {
    let out = PyList::empty(py);
    for t in built {
        match t {
            Some(t) => out.append(tuples_dict(py, t)?)?,
            None => out.append(py.None())?,
        }
    }
    Ok(out)
}

/// Checks the arguments of `frame_tuples` and makes its spec.
fn tuple_spec(modalities: &[String], image_size: Option<(u32, u32)>, traj_stride: usize, esdf: bool, image: bool) -> PyResult<TupleSpec> {
    check_image_size(image_size)?;
    if traj_stride == 0 {
        return Err(value_err("traj_stride must be >= 1, got 0"));
    }
    let modalities: Vec<ModalityRecord> = modalities.iter().map(|s| parse_modality(s)).collect::<PyResult<_>>()?;
    Ok(TupleSpec { modalities, image_size, traj_stride, image, esdf })
}

fn parse_modality(s: &str) -> PyResult<ModalityRecord> {
    ModalityRecord::parse(s)
        .ok_or_else(|| value_err(format!("unknown modality {s:?} (expected \"text\", \"box\" or \"wp\")")))
}

impl PyBench {
    /// The shard holding `frame_id` (for error messages), or the bench path.
    fn context(&self, frame_id: u64) -> &Path {
        self.inner.shard_of(frame_id).map_or(self.inner.path(), |s| s.path())
    }
}

#[pymethods]
impl PyBench {
    /// Opens a shard file or a directory of `shard-*.mcap` files (checks footers, summaries and indexes).
    #[new]
    fn new(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let inner = py.detach(|| Bench::open(&path)).map_err(|e| shard_err(py, e, Some(&path)))?;
        Ok(PyBench { inner: Arc::new(inner), budget: Arc::new(ChunkBudget::new(vega_shard::ShardReader::DEFAULT_CHUNK_CACHE_BYTES)) })
    }

    /// The path the bench was opened from.
    #[getter]
    fn path(&self) -> String {
        self.inner.path().to_string_lossy().into_owned()
    }

    /// Accepted frame ids, ascending.
    fn frame_ids(&self) -> Vec<u64> {
        self.inner.frame_ids()
    }

    fn __len__(&self) -> usize {
        self.inner.n_frames()
    }

    /// Whether the bench holds accepted frame `frame_id`.
    fn contains(&self, frame_id: u64) -> bool {
        self.inner.shard_of(frame_id).is_some()
    }

    /// The accepted frame `frame_id` as a dict, or `None` when the bench has no such frame.
    /// `image`: `"rgb"` (decoded, H×W×3 uint8), `"jpeg"` (the stored bytes) or `"none"`;
    /// `image_size = (height, width)` resizes the decoded image (bilinear, antialiased);
    /// `grids = False` skips the ESDF and class arrays; `chw = True` gives the decoded image planar,
    /// (3, H, W), the layout of a torch image tensor.
    #[pyo3(signature = (frame_id, image = "rgb", image_size = None, grids = true, chw = false))]
    fn read_frame<'py>(
        &self,
        py: Python<'py>,
        frame_id: u64,
        image: &str,
        image_size: Option<(u32, u32)>,
        grids: bool,
        chw: bool,
    ) -> PyResult<Option<Bound<'py, PyDict>>> {
        let mode = ImageMode::parse(image)?;
        check_image_size(image_size)?;
        let bench = &self.inner;
        let decoded = py.detach(|| -> Result<Option<DecodedFrame>, vega_shard::ShardError> {
            let Some(record) = bench.read_frame(frame_id)? else { return Ok(None) };
            let rgb = match mode {
                ImageMode::Rgb => Some(ImageDecoder::default().decode(&record, image_size)?),
                _ => None,
            };
            let rgb = if chw { rgb.map(|(px, h, w)| (to_planar(&px, h * w), h, w)) } else { rgb };
            Ok(Some(DecodedFrame { record, rgb, chw }))
        });
        match decoded.map_err(|e| shard_err(py, e, Some(self.context(frame_id))))? {
            Some(f) => Ok(Some(frame_dict(py, f, mode, grids)?)),
            None => Ok(None),
        }
    }

    /// The training items of the bench, one per (frame, goal, modality) for the given modalities, in frame
    /// id, goal index, modality order: `(frame_ids uint64, goal_indices uint32, modality_ids uint8)` with
    /// modality ids 0 = text, 1 = box, 2 = wp. From the shards' `vega.items` records (no chunk read);
    /// shards written before those existed are scanned frame by frame.
    fn items<'py>(
        &self,
        py: Python<'py>,
        modalities: Vec<String>,
    ) -> PyResult<ItemArrays<'py>> {
        let wanted: Vec<ModalityRecord> = modalities.iter().map(|s| parse_modality(s)).collect::<PyResult<_>>()?;
        let bench = &self.inner;
        let (f, g, m) = py
            .detach(|| -> Result<_, vega_shard::ShardError> {
                let (mut f, mut g, mut m) = (Vec::new(), Vec::new(), Vec::new());
                for fm in bench.goal_modalities()? {
                    for k in 0..fm.masks.len() {
                        for md in fm.modalities(k) {
                            if wanted.contains(&md) {
                                f.push(fm.frame_id);
                                g.push(fm.indices[k]);
                                m.push(modality_id(md));
                            }
                        }
                    }
                }
                Ok((f, g, m))
            })
            .map_err(|e| shard_err(py, e, Some(self.inner.path())))?;
        Ok((f.into_pyarray(py), g.into_pyarray(py), m.into_pyarray(py)))
    }

    /// The training tuples of whole frames, one dict per id of `frame_ids` (`None` for a frame the bench
    /// does not hold): `image` (3, H, W) uint8 (decoded once, resized to `image_size` when given, or
    /// `None` when `image` is false), and for the K (goal, modality) items of the frame, in the order of
    /// `items()`: `goal_index` (K,) int64, `modality` (K,) int64, `text` (K strings, "" unless a text
    /// item), `box` (K, 4) float32 in pixels of `image` (zeros unless a box item), `waypoint` (K, 2) float32
    /// (zeros unless a wp item), `goal_position` (K, 2), `trajectory` (K, T, 2) float32 (every
    /// `traj_stride`-th path point, padded to the longest with the last point), `trajectory_len` (K,)
    /// int64, `esdf` ((nx, ny) float32 or `None`), and `frame_id`, `width`, `height` (stored size).
    /// Frames are read and decoded on up to `threads` threads, all without the GIL (`pipeline()` builds
    /// them ahead of use on worker threads).
    #[pyo3(signature = (frame_ids, modalities, image_size = None, traj_stride = 1, esdf = false, threads = 1, image = true))]
    #[allow(clippy::too_many_arguments)]
    fn frame_tuples<'py>(
        &self,
        py: Python<'py>,
        frame_ids: Vec<u64>,
        modalities: Vec<String>,
        image_size: Option<(u32, u32)>,
        traj_stride: usize,
        esdf: bool,
        threads: usize,
        image: bool,
    ) -> PyResult<Bound<'py, PyList>> {
        let spec = tuple_spec(&modalities, image_size, traj_stride, esdf, image)?;
        let bench = &self.inner;
        let built = py
            .detach(|| build_many(bench, &self.budget, &frame_ids, &spec, threads))
            .map_err(|(id, e)| shard_err(py, e, Some(self.context(id))))?;
        tuples_list(py, built)
    }

    /// A read-ahead pipeline building `frame_tuples(ids, modalities, image_size, traj_stride, esdf)` of
    /// the frames it is told come next on `threads` worker threads, at most `window` frames ahead; frames
    /// asked for that no worker started are built by the caller on `threads` threads.
    #[pyo3(signature = (modalities, image_size = None, traj_stride = 1, esdf = false, threads = 2, window = 8))]
    fn pipeline(
        &self,
        modalities: Vec<String>,
        image_size: Option<(u32, u32)>,
        traj_stride: usize,
        esdf: bool,
        threads: usize,
        window: usize,
    ) -> PyResult<PyPipeline> {
        let spec = tuple_spec(&modalities, image_size, traj_stride, esdf, true)?;
        if threads == 0 || window == 0 {
            return Err(value_err(format!("threads and window must be >= 1, got {threads} and {window}")));
        }
        let inner = Pipeline::new(self.inner.clone(), self.budget.clone(), spec, threads, window)
            .map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(format!("cannot start a decoding thread: {e}")))?;
        Ok(PyPipeline { bench: self.inner.clone(), inner, threads })
    }

    /// The byte budget of decompressed chunks `frame_tuples` keeps across the bench's shards (default
    /// 64 MiB); the least recently read beyond it are dropped.
    #[getter]
    fn chunk_cache_bytes(&self) -> usize {
        self.budget.bytes()
    }

    #[setter]
    fn set_chunk_cache_bytes(&self, bytes: usize) {
        self.budget.set_bytes(bytes);
        for s in self.inner.shards() {
            s.set_chunk_cache_bytes(bytes);
        }
    }

    /// What the shard readers did since the bench was opened, summed over shards: `chunks_decompressed`,
    /// `chunk_cache_hits`, `bytes_read`, and `cached_bytes` (decompressed chunks held now).
    fn read_stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let (mut dec, mut hits, mut read, mut cached) = (0u64, 0u64, 0u64, 0usize);
        for s in self.inner.shards() {
            let st = s.stats();
            dec += st.chunks_decompressed;
            hits += st.chunk_cache_hits;
            read += st.bytes_read;
            cached += s.cached_bytes();
        }
        let d = PyDict::new(py);
        d.set_item("chunks_decompressed", dec)?;
        d.set_item("chunk_cache_hits", hits)?;
        d.set_item("bytes_read", read)?;
        d.set_item("cached_bytes", cached)?;
        Ok(d)
    }

    /// One dict per shard: path, shard_index, frame_start, frame_end (exclusive), n_frames, n_rejects,
    /// bytes, n_chunks, seed, source, software_version, models, job_spec_toml.
    fn shards<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let out = PyList::empty(py);
        for s in self.inner.shards() {
            let m = s.meta();
            let d = PyDict::new(py);
            d.set_item("path", s.path().to_string_lossy().into_owned())?;
            d.set_item("shard_index", m.shard_index)?;
            d.set_item("frame_start", m.frame_start)?;
            d.set_item("frame_end", m.frame_end)?;
            d.set_item("n_frames", s.n_frames())?;
            d.set_item("n_rejects", s.n_rejects())?;
            d.set_item("bytes", s.bytes())?;
            d.set_item("n_chunks", s.n_chunks())?;
            d.set_item("seed", m.seed)?;
            d.set_item("source", &m.source)?;
            d.set_item("software_version", &m.software_version)?;
            d.set_item("models", m.models.clone())?;
            d.set_item("job_spec_toml", &m.job_spec_toml)?;
            out.append(d)?;
        }
        Ok(out)
    }

    /// Every rejected frame, ascending by id: dicts with frame_id, timestamp_ns, stage, code, message.
    fn rejects<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let mut all = Vec::new();
        for s in self.inner.shards() {
            all.extend(py.detach(|| s.rejects()).map_err(|e| shard_err(py, e, Some(s.path())))?);
        }
        all.sort_by_key(|r| r.frame_id);
        let out = PyList::empty(py);
        for r in all {
            let d = PyDict::new(py);
            d.set_item("frame_id", r.frame_id)?;
            d.set_item("timestamp_ns", r.timestamp_ns)?;
            d.set_item("stage", r.stage)?;
            d.set_item("code", r.code)?;
            d.set_item("message", r.message)?;
            out.append(d)?;
        }
        Ok(out)
    }

    /// Full integrity check of every shard (data-section and chunk CRCs, every message decodes).
    fn verify(&self, py: Python<'_>) -> PyResult<()> {
        for s in self.inner.shards() {
            py.detach(|| s.verify()).map_err(|e| shard_err(py, e, Some(s.path())))?;
        }
        Ok(())
    }

    /// A built-in baseline as predictions `[(frame_id, goal_index, modality, points (N, 2) float64)]`:
    /// `"straight"` (constant `speed` toward the goal, `dt`, `horizon`) or `"reference"` (the shards' own
    /// MPPI paths), for every goal in each of its modalities — what `vega eval --baseline` scores.
    #[pyo3(signature = (kind, speed = StraightParams::SPEED, dt = StraightParams::DT, horizon = StraightParams::HORIZON))]
    fn baseline<'py>(&self, py: Python<'py>, kind: &str, speed: f64, dt: f64, horizon: f64) -> PyResult<Bound<'py, PyList>> {
        let bench = &self.inner;
        let preds = match kind {
            "straight" => {
                let p = StraightParams { speed, dt, horizon };
                py.detach(|| vega_shard::baseline_straight(bench, &p))
            }
            "reference" => py.detach(|| vega_shard::baseline_reference(bench)),
            other => return Err(value_err(format!("unknown baseline {other:?} (expected \"straight\" or \"reference\")"))),
        }
        .map_err(|e| shard_err(py, e, Some(bench.path())))?;
        predictions_list(py, preds)
    }
}

/// Predictions as a list of `(frame_id, goal_index, modality, points)` tuples.
fn predictions_list(py: Python<'_>, preds: Vec<Prediction>) -> PyResult<Bound<'_, PyList>> {
    let out = PyList::empty(py);
    for p in preds {
        let n = p.points.len();
        let pts = Array2::from_shape_vec((n, 2), p.points.into_flattened()).map_err(|e| value_err(e.to_string()))?;
        let t = PyTuple::new(
            py,
            [
                p.frame_id.into_pyobject(py)?.into_any(),
                p.goal_index.into_pyobject(py)?.into_any(),
                p.modality.as_str().into_pyobject(py)?.into_any(),
                pts.into_pyarray(py).into_any(),
            ],
        )?;
        out.append(t)?;
    }
    Ok(out)
}

fn report_strings(r: &EvalReport) -> PyResult<(String, String)> {
    let json = serde_json::to_string(&r.to_json()).map_err(|e| value_err(format!("report JSON: {e}")))?;
    Ok((json, r.to_table()))
}

/// Scores predictions given as parallel lists (frame ids, goal indices, modality names, `(N, 2)` float64
/// point arrays) with `vega_shard::evaluate::evaluate`. Returns `(report JSON, report table)`: the JSON is
/// byte for byte what `vega eval --json` prints for the same predictions.
#[pyfunction]
pub fn evaluate<'py>(
    py: Python<'py>,
    bench: &PyBench,
    frame_ids: Vec<u64>,
    goal_indices: Vec<u32>,
    modalities: Vec<String>,
    points: Vec<PyReadonlyArray2<'py, f64>>,
) -> PyResult<(String, String)> {
    let n = frame_ids.len();
    if goal_indices.len() != n || modalities.len() != n || points.len() != n {
        return Err(value_err(format!(
            "frame_ids, goal_indices, modalities and points must have the same length ({n}, {}, {}, {})",
            goal_indices.len(),
            modalities.len(),
            points.len()
        )));
    }
    let mut preds = Vec::with_capacity(n);
    for (i, pts) in points.iter().enumerate() {
        let a = pts.as_array();
        if a.ncols() != 2 {
            return Err(value_err(format!(
                "prediction {i} (frame {}, goal {}): points must have shape (N, 2), got {:?}",
                frame_ids[i],
                goal_indices[i],
                a.shape()
            )));
        }
        preds.push(Prediction {
            frame_id: frame_ids[i],
            goal_index: goal_indices[i],
            modality: parse_modality(&modalities[i])?,
            points: a.rows().into_iter().map(|r| [r[0], r[1]]).collect(),
        });
    }
    let b = &bench.inner;
    let report = py.detach(|| rust_evaluate(b, &preds)).map_err(|e| shard_err(py, e, Some(b.path())))?;
    report_strings(&report)
}

/// Scores a JSON Lines predictions file (the format `vega eval --predictions` reads) with the same parser
/// and scorer as the CLI. Returns `(report JSON, report table)`.
#[pyfunction]
pub fn evaluate_jsonl(py: Python<'_>, bench: &PyBench, path: PathBuf) -> PyResult<(String, String)> {
    let b = &bench.inner;
    let report = py
        .detach(|| vega_shard::read_predictions_jsonl(&path).and_then(|p| rust_evaluate(b, &p)))
        .map_err(|e| shard_err(py, e, Some(&path)))?;
    report_strings(&report)
}

/// Reads a JSON Lines predictions file with the CLI's parser: `[(frame_id, goal_index, modality, points)]`.
#[pyfunction]
pub fn read_predictions_jsonl(py: Python<'_>, path: PathBuf) -> PyResult<Bound<'_, PyList>> {
    let preds = py.detach(|| vega_shard::read_predictions_jsonl(&path)).map_err(|e| shard_err(py, e, Some(&path)))?;
    predictions_list(py, preds)
}
