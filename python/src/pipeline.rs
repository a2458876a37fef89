//! The dataset's read-ahead pipeline: persistent threads that read and build the tuples of the frames
//! `VegaDataset` expects next while Python consumes the current ones.
//!
//! The dataset tells the pipeline, after each frame it had to wait for, which frames come next
//! ([`Pipeline::schedule`]: the next ones in order, or those a `FrameGroupedSampler` announced); the
//! workers build them in that order, at most `window` built or building at a time, and the dataset takes
//! them ([`Pipeline::take_many`]) as it reaches them. A frame asked for that no worker has started is
//! built by the caller itself (on `threads` threads when there are several), so the caller never waits
//! behind a full window and random access works as without the pipeline. Each worker, as it starts a
//! frame, decompresses the chunk of the last frame planned ahead of time ([`ChunkBudget::prefetch`]),
//! so that no thread stalls at a chunk boundary while another decompresses.
//!
//! Invariants:
//! - A frame is built by one thread at a time (`building`), and its result is handed out once.
//! - Results do not depend on which thread built them or when: the same `build_one` as the
//!   synchronous path, byte for byte.
//! - Fork safety: `pause` (called before `os.fork`, see `vega_bench.torch`) waits until no worker is
//!   building, so the forked child inherits no lock held by a worker; a pipeline dropped in a child
//!   process (whose workers do not exist there) touches none of its locks and joins nothing.

use std::collections::{HashMap, HashSet, VecDeque};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};

use vega_shard::{Bench, ShardError};

use crate::tuples::{ChunkBudget, FrameTuples, ImageDecoder, TupleSpec, build_each, build_one};

/// One frame's outcome: its tuples, `None` when the bench does not hold it, or its error.
pub type Built = Result<Option<FrameTuples>, ShardError>;

/// Counters of a pipeline (for tests and tuning).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PipelineStats {
    /// Frames the workers built.
    pub built_ahead: u64,
    /// Frames handed out already built.
    pub taken_ready: u64,
    /// Frames a worker was building when the caller asked for them (it waited for them).
    pub waited: u64,
    /// Frames the caller built itself (not started by a worker).
    pub built_by_caller: u64,
    /// Built frames dropped because the plan changed before they were taken.
    pub discarded: u64,
    /// Built frames not taken yet (now).
    pub ready: u64,
}

#[derive(Default)]
struct State {
    /// Frames to build, in order (none of them built or building).
    plan: VecDeque<u64>,
    /// Frames being built (by a worker or by a caller).
    building: Vec<u64>,
    ready: HashMap<u64, Built>,
    paused: bool,
    shutdown: bool,
    stats: PipelineStats,
}

struct Shared {
    bench: Arc<Bench>,
    budget: Arc<ChunkBudget>,
    spec: TupleSpec,
    /// At most this many frames built (not yet taken) or building by the workers.
    window: usize,
    state: Mutex<State>,
    /// Workers wait here for a plan, for room in the window, or for `resume`.
    work: Condvar,
    /// Callers wait here for a frame being built; `pause` for the workers to go idle.
    done: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn wait<'a>(&self, cv: &Condvar, st: MutexGuard<'a, State>) -> MutexGuard<'a, State> {
        cv.wait(st).unwrap_or_else(|p| p.into_inner())
    }
}

/// Builds one frame, a panic turned into that frame's error (and a fresh decoder).
fn build_guarded(dec: &mut ImageDecoder, sh: &Shared, frame_id: u64) -> Built {
    catch_unwind(AssertUnwindSafe(|| build_one(dec, &sh.bench, &sh.budget, frame_id, &sh.spec))).unwrap_or_else(|_| {
        *dec = ImageDecoder::default();
        Err(ShardError::Image { frame_id, why: "the decoding thread panicked".into() })
    })
}

fn worker(sh: Arc<Shared>) {
    // The worker's own decoder, not one of the process pool's (whose lock a fork must not inherit).
    let mut dec = ImageDecoder::default();
    let mut st = sh.lock();
    loop {
        if st.shutdown {
            return;
        }
        let room = st.ready.len() + st.building.len() < sh.window;
        let Some(id) = (if st.paused || !room { None } else { st.plan.pop_front() }) else {
            st = sh.wait(&sh.work, st);
            continue;
        };
        let ahead = st.plan.back().copied();
        st.building.push(id);
        drop(st);
        if let Some(a) = ahead {
            // Errors surface when that frame is read.
            let _ = catch_unwind(AssertUnwindSafe(|| sh.budget.prefetch(&sh.bench, a, sh.spec.esdf)));
        }
        let built = build_guarded(&mut dec, &sh, id);
        st = sh.lock();
        st.building.retain(|&b| b != id);
        st.ready.insert(id, built);
        st.stats.built_ahead += 1;
        sh.done.notify_all();
    }
}

/// A running read-ahead pipeline (see the module docs). Dropping it stops its workers after their
/// current frame (they are not joined).
pub struct Pipeline {
    shared: Arc<Shared>,
    workers: Vec<std::thread::JoinHandle<()>>,
    /// The process that started the workers.
    pid: u32,
}

impl Pipeline {
    /// Starts `threads` workers (at least 1) building at most `window` frames ahead (at least 1).
    pub fn new(bench: Arc<Bench>, budget: Arc<ChunkBudget>, spec: TupleSpec, threads: usize, window: usize) -> std::io::Result<Pipeline> {
        let shared = Arc::new(Shared {
            bench,
            budget,
            spec,
            window: window.max(1),
            state: Mutex::new(State::default()),
            work: Condvar::new(),
            done: Condvar::new(),
        });
        let mut p = Pipeline { shared, workers: Vec::new(), pid: std::process::id() };
        for i in 0..threads.max(1) {
            let sh = p.shared.clone();
            let h = std::thread::Builder::new().name(format!("vega-ahead-{i}")).spawn(move || worker(sh));
            match h {
                Ok(h) => p.workers.push(h),
                // Dropping `p` stops the workers already started.
                Err(e) => return Err(e),
            }
        }
        Ok(p)
    }

    /// The frames expected next, in order: replaces the plan; built frames not among them are dropped.
    pub fn schedule(&self, frame_ids: &[u64]) {
        let mut st = self.shared.lock();
        let keep: HashSet<u64> = frame_ids.iter().copied().collect();
        let before = st.ready.len();
        st.ready.retain(|id, _| keep.contains(id));
        st.stats.discarded += (before - st.ready.len()) as u64;
        let mut seen = HashSet::with_capacity(frame_ids.len());
        let plan: VecDeque<u64> = frame_ids
            .iter()
            .copied()
            .filter(|id| seen.insert(*id) && !st.ready.contains_key(id) && !st.building.contains(id))
            .collect();
        st.plan = plan;
        drop(st);
        self.shared.work.notify_all();
    }

    /// The frames `frame_ids`, in order: built ones at once, ones being built when their worker is done,
    /// and the others built here on up to `threads` threads (taken off the plan). Blocks; call it without
    /// the GIL.
    pub fn take_many(&self, frame_ids: &[u64], threads: usize) -> Vec<Built> {
        let sh = &*self.shared;
        let mut out: Vec<Option<Built>> = frame_ids.iter().map(|_| None).collect();
        let mut st = sh.lock();
        let mut own: Vec<usize> = Vec::new();
        for (i, &id) in frame_ids.iter().enumerate() {
            if let Some(b) = st.ready.remove(&id) {
                st.stats.taken_ready += 1;
                out[i] = Some(b);
            } else if !st.building.contains(&id) && !own.iter().any(|&j| frame_ids[j] == id) {
                if let Some(p) = st.plan.iter().position(|&f| f == id) {
                    st.plan.remove(p);
                }
                own.push(i);
            }
        }
        let own_ids: Vec<u64> = own.iter().map(|&i| frame_ids[i]).collect();
        st.building.extend(&own_ids);
        st.stats.built_by_caller += own_ids.len() as u64;
        drop(st);
        sh.work.notify_all(); // taking frames made room in the window
        if !own_ids.is_empty() {
            let built = catch_unwind(AssertUnwindSafe(|| build_each(&sh.bench, &sh.budget, &own_ids, &sh.spec, threads)))
                .unwrap_or_else(|_| {
                    own_ids
                        .iter()
                        .map(|&frame_id| Err(ShardError::Image { frame_id, why: "a decoding thread panicked".into() }))
                        .collect()
                });
            let mut st = sh.lock();
            st.building.retain(|b| !own_ids.contains(b));
            drop(st);
            sh.done.notify_all();
            for (&i, b) in own.iter().zip(built) {
                out[i] = Some(b);
            }
        }
        // Frames a worker is building (or one listed twice, handed out above): wait for them.
        let mut st = sh.lock();
        for (i, &id) in frame_ids.iter().enumerate() {
            if out[i].is_some() {
                continue;
            }
            if let Some(j) = frame_ids[..i].iter().position(|&f| f == id) {
                out[i] = Some(clone_built(id, out[j].as_ref()));
                continue;
            }
            // It was being built when asked for.
            out[i] = Some(loop {
                if let Some(b) = st.ready.remove(&id) {
                    st.stats.waited += 1;
                    break b;
                }
                if !st.building.contains(&id) {
                    // Dropped by a concurrent `schedule` before it was taken: build it here.
                    drop(st);
                    let mut dec = ImageDecoder::pooled();
                    let b = build_guarded(&mut dec, sh, id);
                    dec.release();
                    st = sh.lock();
                    st.stats.built_by_caller += 1;
                    break b;
                }
                st = sh.wait(&sh.done, st);
            });
        }
        drop(st);
        sh.work.notify_all();
        out.into_iter().map(|b| b.unwrap_or(Ok(None))).collect()
    }

    /// Stops the workers from starting frames and waits until none is building (before a fork).
    pub fn pause(&self) {
        let mut st = self.shared.lock();
        st.paused = true;
        while !st.building.is_empty() {
            st = self.shared.wait(&self.shared.done, st);
        }
    }

    /// Lets the workers go on after [`Self::pause`].
    pub fn resume(&self) {
        self.shared.lock().paused = false;
        self.shared.work.notify_all();
    }

    pub fn stats(&self) -> PipelineStats {
        let st = self.shared.lock();
        PipelineStats { ready: st.ready.len() as u64, ..st.stats }
    }

    /// Worker threads.
    pub fn threads(&self) -> usize {
        self.workers.len()
    }
}

/// A frame listed twice in one `take_many`: the second gets the same outcome (built again from the
/// first's arrays, errors re-made from their message).
fn clone_built(frame_id: u64, b: Option<&Built>) -> Built {
    match b {
        None | Some(Ok(None)) => Ok(None),
        Some(Ok(Some(t))) => Ok(Some(t.clone())),
        Some(Err(e)) => Err(ShardError::Image { frame_id, why: e.to_string() }),
    }
}

impl Drop for Pipeline {
    fn drop(&mut self) {
        if std::process::id() != self.pid {
            // A forked child: the workers do not exist in this process. Their `Arc`s keep the shared
            // state alive (never freed here), and its lock is not touched.
            std::mem::forget(std::mem::take(&mut self.workers));
            return;
        }
        let mut st = self.shared.lock();
        st.shutdown = true;
        st.plan.clear();
        st.ready.clear();
        drop(st);
        self.shared.work.notify_all();
        // The workers exit after their current frame; they are detached, not joined (a drop must not
        // wait for a JPEG decode while holding the GIL).
        self.workers.clear();
    }
}
