//! The iceoryx2 request-response service that hands frames from one perception process to many planners.
//!
//! Protocol (one service per perception instance, `vega/shm/<instance>/vega.PerceptionFrame.v2`):
//! * The perception process is the only **server** (`max_servers = 1`); every planner is a **client**.
//! * A planner keeps `prefetch` requests outstanding. Each request asks for one frame and may carry the
//!   ack of a frame it finished **with that frame's result** (opaque bytes in the request's payload, in
//!   the planner's own shared-memory segment; the producer copies them out once, into
//!   [`FrameProducer::take_result`]). An ack names the frame id and the frame's context digest, so a late
//!   result of another job's frame with the same id is ignored. The ack *is* the result: a frame is done
//!   exactly when its result has arrived, so there is no window in which one exists without the other.
//!   The server answers each request with exactly one response: a frame, or
//!   `End` once every frame of the run is acknowledged. **Load balancing** is work pulling: a frame goes
//!   to the oldest waiting request, so a planner gets frames exactly as fast as it finishes them.
//! * **Backpressure**: the server holds at most `queue_depth` unsent frames; `FrameProducer::send` blocks
//!   (pumping requests, acks and liveness) until a planner asks, so a slow planner slows perception and no
//!   frame is dropped. Frames in flight are bounded by `max_planners × prefetch`.
//! * **Redelivery**: the server keeps every sent, unacknowledged frame with the id of the client it went
//!   to. Every `liveness_period` it runs iceoryx2's dead-node cleanup (`Node::try_cleanup_dead_nodes`,
//!   which removes a SIGKILLed process's ports from the service) and lists the service's clients; frames
//!   held by a client that is gone (dead, or closed without acking) go back to the front of the queue with
//!   `delivery_attempt + 1` (optionally also frames a live planner held longer than `ack_timeout`).
//!   After `max_attempts` deliveries a frame is given up and reported in
//!   [`ProducerStats::failed`] (never silently).
//! * A run need not end: the worker's perception process serves shard after shard on one producer
//!   (`enqueue`/`poll`/`take_result`, `abandon` when a lease is lost) and calls `finish` only on exit.
//! * A planner leaves with `close()`: a goodbye request that the server answers after it has processed
//!   every earlier ack (requests of one client arrive in order), so no acked frame is redelivered.
//! * Both sides run the dead-node cleanup when they start, so a restarted process never meets a dead
//!   peer's stale ports; a planner notices a dead producer the same way (no server left on the service).
//!
//! The response payload is a `[FrameWord]` slice (u64 words, type name `vega.PerceptionFrame.v2`) with
//! 64-byte payload alignment, holding the [`crate::layout`] bytes. A request is a [`FrameRequest`] user
//! header and a `[ResultWord]` payload (`vega.FrameResult.v1`, at least one word) whose first
//! `result_len` bytes are the result; the client's segment starts at `initial_result_bytes` per request
//! and grows (power of two) for larger results. The server's data segment is sized to
//! the in-flight bound (not iceoryx2's default over-provisioning): `(max_planners × prefetch + 1)` chunks
//! of `max_payload_bytes`.
#![allow(unsafe_code)]

use std::collections::{BTreeMap, VecDeque};
use std::mem::MaybeUninit;
use std::time::{Duration, Instant};

use iceoryx2::active_request::ActiveRequest;
use iceoryx2::pending_response::PendingResponse;
use iceoryx2::port::client::Client;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;
use iceoryx2::response::Response;
use iceoryx2::service::port_factory::PortFactory as _;
use iceoryx2::service::port_factory::request_response::PortFactory;
use iceoryx2::identifiers::UniqueClientId;
use iceoryx2::service::builder::request_response::{
    RequestResponseCreateError, RequestResponseOpenError, RequestResponseOpenOrCreateError,
};

use crate::ShmError;
use crate::frame::ShmFrame;
use crate::layout::{self, FRAME_TYPE_NAME, FrameView, PayloadKind};

/// One 8-byte word of a frame payload. The iceoryx2 type name carries the layout version, so a port of
/// another version fails to open the service instead of misreading it.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend)]
#[type_name("vega.PerceptionFrame.v2")]
pub struct FrameWord {
    pub bits: u64,
}

/// One 8-byte word of a request payload (the result an ack carries).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend)]
#[type_name("vega.FrameResult.v1")]
pub struct ResultWord {
    pub bits: u64,
}

/// Planner → perception (the request's user header): "send me a frame", optionally acknowledging a
/// finished one whose result is the request's payload.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, ZeroCopySend)]
#[type_name("vega.FrameRequest.v2")]
pub struct FrameRequest {
    /// The frame this request acknowledges (valid with `REQ_ACK`).
    pub ack_frame_id: u64,
    /// The acknowledged frame's context digest (as it was delivered).
    pub ack_context_digest: u64,
    /// Meaningful bytes of the payload (the result); 0 for none.
    pub result_len: u64,
    /// `REQ_*` bits.
    pub flags: u32,
    pub reserved: u32,
}

/// The request acknowledges `ack_frame_id`.
pub const REQ_ACK: u32 = 1;
/// The request wants a frame in response.
pub const REQ_WANT: u32 = 2;
/// The planner is leaving; answer with `Ack`.
pub const REQ_BYE: u32 = 4;

type Svc = ipc_threadsafe::Service;
type Words = [FrameWord];
type ReqWords = [ResultWord];
type Factory = PortFactory<Svc, ReqWords, FrameRequest, Words, ()>;
type Active = ActiveRequest<Svc, ReqWords, FrameRequest, Words, ()>;
type Pending = PendingResponse<Svc, ReqWords, FrameRequest, Words, ()>;
type Resp = Response<Svc, Words, ()>;

/// Defaults (one place).
pub const DEFAULT_MAX_WIDTH: u32 = 640;
pub const DEFAULT_MAX_HEIGHT: u32 = 480;
pub const DEFAULT_MAX_PLANNERS: usize = 4;
pub const DEFAULT_PREFETCH: usize = 2;
pub const DEFAULT_QUEUE_DEPTH: usize = 1;
pub const DEFAULT_MAX_ATTEMPTS: u32 = 3;
pub const DEFAULT_LIVENESS_PERIOD: Duration = Duration::from_millis(25);
/// Largest `prefetch` a planner may use (the service is sized for it, whoever creates it).
pub const MAX_PREFETCH: usize = 32;
/// Default context capacity of a frame (the job spec TOML is a few KB).
pub const DEFAULT_MAX_CONTEXT_BYTES: usize = 64 << 10;
/// A planner's request chunks start this large and grow for larger results.
pub const DEFAULT_INITIAL_RESULT_BYTES: usize = 1 << 20;
/// Longest sleep between polls while waiting (waits start with 20 µs and double up to this).
pub const MAX_POLL_SLEEP: Duration = Duration::from_micros(500);

/// Sizing and behaviour of one perception instance's service; producer and planners must agree on
/// everything but `prefetch` / timeouts.
#[derive(Clone, Debug, PartialEq)]
pub struct ShmConfig {
    /// Distinguishes perception processes on one host (`vega/shm/<instance>/…`).
    pub instance: String,
    pub max_width: u32,
    pub max_height: u32,
    /// Largest colour payload (JPEG or raw RGB). Default: raw RGB of the largest frame.
    pub max_rgb_bytes: usize,
    /// Most planners connected at once.
    pub max_planners: usize,
    /// Requests a planner keeps outstanding (frames it may hold at once, including the one it works on).
    pub prefetch: usize,
    /// Frames the producer may queue before `send` blocks.
    pub queue_depth: usize,
    /// Deliveries of one frame before it is given up (a frame that kills every planner).
    pub max_attempts: u32,
    /// How often dead peers are looked for.
    pub liveness_period: Duration,
    /// Redeliver a frame that a *live* planner has held this long without acking (a hung or SIGSTOPped
    /// planner). `None` (the default): only a planner's death or departure triggers redelivery, since a
    /// slow planner is not a dead one. With a timeout, delivery is at-least-once: a late ack of the first
    /// holder is still accepted and the frame may be computed twice (identically, by determinism).
    pub ack_timeout: Option<Duration>,
    /// Largest context section of a frame.
    pub max_context_bytes: usize,
    /// Frames the producer may have in flight at once (response chunks − 1); `None`:
    /// `max_planners × prefetch`. Planners asking for more simply wait for a chunk (backpressure).
    pub max_in_flight: Option<usize>,
    /// Initial size of a planner's request chunks (the result an ack carries; they grow when needed).
    pub initial_result_bytes: usize,
    /// Let iceoryx2 handle SIGINT/SIGTERM (waits then fail with [`ShmError::Interrupted`]). Turn off
    /// when the process handles the signals itself (the worker's perception role, under tokio).
    pub handle_signals: bool,
}

impl Default for ShmConfig {
    fn default() -> Self {
        Self {
            instance: "default".into(),
            max_width: DEFAULT_MAX_WIDTH,
            max_height: DEFAULT_MAX_HEIGHT,
            max_rgb_bytes: DEFAULT_MAX_WIDTH as usize * DEFAULT_MAX_HEIGHT as usize * 3,
            max_planners: DEFAULT_MAX_PLANNERS,
            prefetch: DEFAULT_PREFETCH,
            queue_depth: DEFAULT_QUEUE_DEPTH,
            max_attempts: DEFAULT_MAX_ATTEMPTS,
            liveness_period: DEFAULT_LIVENESS_PERIOD,
            ack_timeout: None,
            max_context_bytes: DEFAULT_MAX_CONTEXT_BYTES,
            max_in_flight: None,
            initial_result_bytes: DEFAULT_INITIAL_RESULT_BYTES,
            handle_signals: true,
        }
    }
}

impl ShmConfig {
    /// A default-sized config for `instance`.
    pub fn for_instance(instance: &str) -> Self {
        Self { instance: instance.to_string(), ..Self::default() }
    }

    /// `vega/shm/<instance>/vega.PerceptionFrame.v1`.
    pub fn service_name(&self) -> String {
        format!("vega/shm/{}/{FRAME_TYPE_NAME}", self.instance)
    }

    /// Bytes of the largest payload.
    pub fn max_payload_bytes(&self) -> usize {
        layout::max_payload_bytes(self.max_width, self.max_height, self.max_rgb_bytes, self.max_context_bytes)
    }

    /// Response chunks the producer preallocates: the frames in flight plus one loan.
    pub fn response_chunks(&self) -> usize {
        self.max_in_flight.unwrap_or(self.max_planners * self.prefetch).max(1) + 1
    }

    /// Approximate shared memory the producer maps for frames (the data segment).
    pub fn segment_bytes(&self) -> usize {
        self.response_chunks() * self.max_payload_bytes()
    }

    fn validate(&self) -> Result<(), ShmError> {
        if self.instance.is_empty() || !self.instance.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)) {
            return Err(ShmError::Config(format!("instance {:?}: use [A-Za-z0-9._-]+", self.instance)));
        }
        if self.max_planners == 0 || self.prefetch == 0 || self.queue_depth == 0 || self.max_attempts == 0 {
            return Err(ShmError::Config("max_planners, prefetch, queue_depth and max_attempts must be ≥ 1".into()));
        }
        if self.prefetch > MAX_PREFETCH {
            return Err(ShmError::Config(format!("prefetch {} exceeds {MAX_PREFETCH}", self.prefetch)));
        }
        if self.max_context_bytes > layout::MAX_CONTEXT_BYTES {
            return Err(ShmError::Config(format!("max_context_bytes exceeds {}", layout::MAX_CONTEXT_BYTES)));
        }
        if self.max_width == 0 || self.max_height == 0 {
            return Err(ShmError::Config("max_width and max_height must be ≥ 1".into()));
        }
        Ok(())
    }
}

fn create_node(role: &str, handle_signals: bool) -> Result<Node<Svc>, ShmError> {
    // iceoryx2 warns on stderr that it runs without a config file; keep its log to errors unless the
    // user asks for more with IOX2_LOG_LEVEL.
    static QUIET: std::sync::Once = std::sync::Once::new();
    QUIET.call_once(|| set_log_level_from_env_or(LogLevel::Error));
    let name = NodeName::new(role).map_err(|e| ShmError::ipc("node name", e))?;
    let mode = if handle_signals { SignalHandlingMode::HandleTerminationRequests } else { SignalHandlingMode::Disabled };
    NodeBuilder::new()
        .name(&name)
        .signal_handling_mode(mode)
        .create::<Svc>()
        .map_err(|e| ShmError::ipc("node create", e))
}

fn open_service(node: &Node<Svc>, cfg: &ShmConfig) -> Result<Factory, ShmError> {
    let name = ServiceName::new(&cfg.service_name()).map_err(|e| ShmError::ipc("service name", e))?;
    let align = Alignment::new(layout::SECTION_ALIGN).ok_or_else(|| ShmError::Config("alignment".into()))?;
    node.service_builder(&name)
        .request_response::<ReqWords, Words>()
        .request_user_header::<FrameRequest>()
        .response_payload_alignment(align)
        .enable_safe_overflow_for_requests(false)
        .enable_safe_overflow_for_responses(false)
        .enable_fire_and_forget_requests(false)
        .max_active_requests_per_client(MAX_PREFETCH + 1)
        .max_loaned_requests(2)
        .max_response_buffer_size(2)
        .max_borrowed_responses_per_pending_response(1)
        .max_servers(1)
        .max_clients(cfg.max_planners)
        .max_nodes(cfg.max_planners + 2)
        .open_or_create()
        .map_err(|e| match e {
            // iceoryx2 waits (nanosleep) while another process creates the service; a signal that ends the
            // wait is SIGTERM/SIGINT (the only signals our processes handle), i.e. a request to stop, not
            // a failure: the caller stops cleanly as it does when a poll wait is interrupted.
            RequestResponseOpenOrCreateError::RequestResponseOpenError(RequestResponseOpenError::Interrupt)
            | RequestResponseOpenOrCreateError::RequestResponseCreateError(RequestResponseCreateError::Interrupt) => {
                ShmError::Interrupted
            }
            e => ShmError::ipc("service open_or_create", e),
        })
}

/// Sleeps between polls, doubling from 20 µs to [`MAX_POLL_SLEEP`]; handles SIGINT/SIGTERM.
struct Backoff(Duration);

impl Backoff {
    fn new() -> Self {
        Self(Duration::from_micros(20))
    }
    fn reset(&mut self) {
        self.0 = Duration::from_micros(20);
    }
    fn wait(&mut self, node: &Node<Svc>) -> Result<(), ShmError> {
        node.wait(self.0).map_err(|_| ShmError::Interrupted)?;
        self.0 = (self.0 * 2).min(MAX_POLL_SLEEP);
        Ok(())
    }
}

fn as_bytes_uninit<W: bytemuck::Pod>(words: &mut [MaybeUninit<W>]) -> &mut [MaybeUninit<u8>] {
    let len = std::mem::size_of_val(words);
    // SAFETY: same memory region, `MaybeUninit<u8>` has alignment 1 and no validity requirement, and the
    // returned slice borrows `words` mutably for its whole life, so there is no aliasing.
    unsafe { std::slice::from_raw_parts_mut(words.as_mut_ptr().cast::<MaybeUninit<u8>>(), len) }
}

/// A frame's result as its planner acknowledged it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FrameResult {
    pub frame_id: u64,
    pub context_digest: u64,
    /// The result bytes (copied out of the planner's request).
    pub bytes: Vec<u8>,
}

/// Counters of a producer's run.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ProducerStats {
    /// Deliveries made (first deliveries and redeliveries).
    pub deliveries: u64,
    pub acked: u64,
    pub redelivered: u64,
    /// Frames given up after `max_attempts` deliveries, in frame-id order.
    pub failed: Vec<u64>,
    /// Dead iceoryx2 nodes this producer cleaned up (at start and while running).
    pub dead_nodes_cleaned: u64,
    /// Acks whose result length exceeded their payload (the frame was delivered again).
    pub corrupt_acks: u64,
    /// Acks of frames no longer queued or in flight (abandoned, or another job's), ignored.
    pub stale_acks: u64,
}

struct InFlight {
    client: UniqueClientId,
    frame: ShmFrame,
    attempt: u32,
    sent_at: Instant,
}

/// The perception side: serves frames to planners with backpressure and redelivery.
pub struct FrameProducer {
    cfg: ShmConfig,
    node: Node<Svc>,
    service: Factory,
    server: Server<Svc, ReqWords, FrameRequest, Words, ()>,
    waiting: VecDeque<Active>,
    control: VecDeque<(Active, PayloadKind)>,
    queue: VecDeque<(ShmFrame, u32)>,
    in_flight: BTreeMap<u64, InFlight>,
    recycled: Vec<ShmFrame>,
    results: VecDeque<FrameResult>,
    ended: bool,
    last_liveness: Instant,
    stats: ProducerStats,
    live_clients: Vec<UniqueClientId>,
}

impl FrameProducer {
    /// Cleans up dead nodes, opens (or creates) the instance's service and becomes its only server.
    pub fn create(cfg: &ShmConfig) -> Result<Self, ShmError> {
        cfg.validate()?;
        let node = create_node("vega-perception", cfg.handle_signals)?;
        let cleaned = node.try_cleanup_dead_nodes();
        let service = open_service(&node, cfg)?;
        if service.dynamic_config().number_of_servers() > 0 {
            return Err(ShmError::ProducerExists { instance: cfg.instance.clone() });
        }
        let words = cfg.max_payload_bytes().div_ceil(8);
        let chunks = cfg.response_chunks();
        let server = service
            .server_builder()
            .initial_max_slice_len(words)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_responses_per_request(1)
            .override_response_preallocation(move |_| chunks)
            .create()
            .map_err(|e| match e {
                iceoryx2::service::port_factory::server::ServerCreateError::ExceedsMaxSupportedServers => {
                    ShmError::ProducerExists { instance: cfg.instance.clone() }
                }
                e => ShmError::ipc("server create", e),
            })?;
        Ok(Self {
            cfg: cfg.clone(),
            node,
            service,
            server,
            waiting: VecDeque::new(),
            control: VecDeque::new(),
            queue: VecDeque::new(),
            in_flight: BTreeMap::new(),
            recycled: Vec::new(),
            results: VecDeque::new(),
            ended: false,
            last_liveness: Instant::now(),
            stats: ProducerStats { dead_nodes_cleaned: cleaned.cleanups, ..Default::default() },
            live_clients: Vec::new(),
        })
    }

    pub fn config(&self) -> &ShmConfig {
        &self.cfg
    }

    pub fn stats(&self) -> &ProducerStats {
        &self.stats
    }

    /// Planners connected now.
    pub fn planners(&self) -> usize {
        self.service.dynamic_config().number_of_clients()
    }

    /// Frames sent and not yet acknowledged.
    pub fn in_flight(&self) -> usize {
        self.in_flight.len()
    }

    /// Frames queued and not yet sent.
    pub fn queued(&self) -> usize {
        self.queue.len()
    }

    /// A frame whose delivery was acknowledged, to refill instead of allocating a new one.
    pub fn recycle(&mut self) -> Option<ShmFrame> {
        self.recycled.pop()
    }

    /// Queues `frame` and blocks (pumping) while more than `queue_depth` frames wait for a planner.
    /// On `Timeout` the frame stays queued: nothing is lost, call `send`/`finish` again.
    pub fn send(&mut self, frame: ShmFrame, timeout: Duration) -> Result<(), ShmError> {
        self.enqueue(frame)?;
        self.pump_until(timeout, "a planner to take a frame", |p| p.queue.len() <= p.cfg.queue_depth)
    }

    /// Frames queued or in flight (not yet acknowledged).
    pub fn pending(&self) -> usize {
        self.queue.len() + self.in_flight.len()
    }

    /// The next acknowledged frame's result, in arrival order.
    pub fn take_result(&mut self) -> Option<FrameResult> {
        self.results.pop_front()
    }

    /// Forgets every queued and in-flight frame and every untaken result (a lost lease); returns how many
    /// frames were dropped. Planners still working on them finish, and their acks are ignored.
    pub fn abandon(&mut self) -> usize {
        let n = self.pending();
        self.queue.clear();
        self.in_flight.clear();
        self.results.clear();
        n
    }

    /// Sleeps up to `d` (or until a signal, when the config handles them).
    pub fn wait(&self, d: Duration) -> Result<(), ShmError> {
        self.node.wait(d).map_err(|_| ShmError::Interrupted)
    }

    /// Queues `frame` without waiting (the caller pumps with [`Self::poll`]); the queue may grow past
    /// `queue_depth`, so bound it with [`Self::queued`].
    pub fn enqueue(&mut self, frame: ShmFrame) -> Result<(), ShmError> {
        if self.ended {
            return Err(ShmError::InvalidFrame { frame_id: frame.id, reason: "producer already finished".into() });
        }
        let layout = frame.parts().validate()?;
        if layout.total_len > self.cfg.max_payload_bytes() {
            return Err(ShmError::InvalidFrame {
                frame_id: frame.id,
                reason: format!("{} payload bytes exceed the service's {}", layout.total_len, self.cfg.max_payload_bytes()),
            });
        }
        if self.in_flight.contains_key(&frame.id) || self.queue.iter().any(|(f, _)| f.id == frame.id) {
            return Err(ShmError::DuplicateFrame(frame.id));
        }
        if frame.context.len() > self.cfg.max_context_bytes {
            return Err(ShmError::InvalidFrame {
                frame_id: frame.id,
                reason: format!("context of {} bytes exceeds the service's {}", frame.context.len(), self.cfg.max_context_bytes),
            });
        }
        self.queue.push_back((frame, 0));
        Ok(())
    }

    /// One non-blocking round: read requests and acks, look for dead planners, hand out queued frames.
    pub fn poll(&mut self) -> Result<bool, ShmError> {
        let mut progressed = self.receive_requests()?;
        if self.last_liveness.elapsed() >= self.cfg.liveness_period {
            progressed |= self.check_liveness();
        }
        progressed |= self.dispatch()?;
        Ok(progressed)
    }

    /// Blocks until every queued and in-flight frame is acknowledged (redelivering as planners die).
    pub fn wait_idle(&mut self, timeout: Duration) -> Result<(), ShmError> {
        self.pump_until(timeout, "acks of in-flight frames", |p| p.queue.is_empty() && p.in_flight.is_empty())
    }

    /// Finishes the run: waits until every frame is acknowledged, answers `End` to every planner, and
    /// waits (up to `timeout` in all) for the planners to leave. Returns the run's counters.
    pub fn finish(&mut self, timeout: Duration) -> Result<ProducerStats, ShmError> {
        let t0 = Instant::now();
        self.wait_idle(timeout)?;
        self.ended = true;
        let rest = timeout.saturating_sub(t0.elapsed());
        // Planners that saw End close and leave; keep answering until none is connected.
        match self.pump_until(rest, "planners to leave", |p| p.planners() == 0) {
            Ok(()) | Err(ShmError::Timeout { .. }) => Ok(self.stats.clone()),
            Err(e) => Err(e),
        }
    }

    fn pump_until(
        &mut self,
        timeout: Duration,
        what: &'static str,
        done: impl Fn(&Self) -> bool,
    ) -> Result<(), ShmError> {
        let t0 = Instant::now();
        let mut backoff = Backoff::new();
        loop {
            let progressed = self.poll()?;
            if done(self) {
                return Ok(());
            }
            if t0.elapsed() >= timeout {
                return Err(ShmError::Timeout { what, waited: t0.elapsed() });
            }
            if progressed {
                backoff.reset();
            } else {
                backoff.wait(&self.node)?;
            }
        }
    }

    fn receive_requests(&mut self) -> Result<bool, ShmError> {
        let mut any = false;
        while let Some(req) = self.server.receive().map_err(|e| ShmError::ipc("server receive", e))? {
            any = true;
            let r = *req.user_header();
            if r.flags & REQ_ACK != 0 {
                let (id, digest) = (r.ack_frame_id, r.ack_context_digest);
                let payload: &[u8] = bytemuck::cast_slice(req.payload());
                let result = usize::try_from(r.result_len).ok().and_then(|n| payload.get(..n));
                let ours = self.in_flight.get(&id).is_some_and(|f| f.frame.context_digest == digest);
                if result.is_none() && ours {
                    // A result that does not fit its own request: deliver the frame again.
                    self.stats.corrupt_acks += 1;
                    self.requeue_where(|f| f.frame.id == id);
                }
                let done = match result {
                    None => None,
                    Some(_) if ours => self.in_flight.remove(&id).map(|f| f.frame),
                    // A late ack of a frame already queued again after an ack timeout.
                    Some(_) => self
                        .queue
                        .iter()
                        .position(|(f, _)| f.id == id && f.context_digest == digest)
                        .and_then(|i| self.queue.remove(i))
                        .map(|q| q.0),
                };
                match (done, result) {
                    (Some(frame), Some(bytes)) => {
                        self.stats.acked += 1;
                        self.results.push_back(FrameResult { frame_id: id, context_digest: digest, bytes: bytes.to_vec() });
                        if self.recycled.len() < self.cfg.queue_depth + 1 {
                            self.recycled.push(frame);
                        }
                    }
                    _ => {
                        if result.is_some() {
                            self.stats.stale_acks += 1;
                        }
                    }
                }
            }
            if r.flags & REQ_BYE != 0 {
                let origin = req.origin();
                // The planner promises no further acks: its unacked frames go back to the queue now.
                self.requeue_where(|f| f.client == origin);
                self.waiting.retain(|w| w.origin() != origin);
                self.control.push_back((req, PayloadKind::Ack));
            } else if r.flags & REQ_WANT != 0 {
                self.waiting.push_back(req);
            } else {
                // Every request gets exactly one response, so the planner's request slots come back.
                self.control.push_back((req, PayloadKind::Ack));
            }
        }
        Ok(any)
    }

    fn respond_control(&self, req: &Active, kind: PayloadKind) -> Result<(), ShmError> {
        let words = layout::HEADER_BYTES / 8;
        let mut resp = req.loan_slice_uninit(words).map_err(|e| ShmError::ipc("loan", e))?;
        layout::encode_control(as_bytes_uninit::<FrameWord>(resp.payload_mut()), kind)?;
        // SAFETY: `encode_control` wrote all HEADER_BYTES bytes, i.e. every word of the loan.
        let resp = unsafe { resp.assume_init() };
        resp.send().map_err(|e| ShmError::ipc("send", e))
    }

    fn requeue_where(&mut self, gone: impl Fn(&InFlight) -> bool) -> bool {
        let ids: Vec<u64> = self.in_flight.iter().filter(|(_, f)| gone(f)).map(|(&id, _)| id).collect();
        // Highest id first onto the front, so the queue front is in id order.
        for id in ids.iter().rev() {
            if let Some(f) = self.in_flight.remove(id) {
                if f.attempt + 1 >= self.cfg.max_attempts {
                    self.stats.failed.push(*id);
                    self.stats.failed.sort_unstable();
                } else {
                    self.stats.redelivered += 1;
                    self.queue.push_front((f.frame, f.attempt + 1));
                }
            }
        }
        !ids.is_empty()
    }

    fn check_liveness(&mut self) -> bool {
        self.last_liveness = Instant::now();
        let cleaned = self.node.try_cleanup_dead_nodes();
        self.stats.dead_nodes_cleaned += cleaned.cleanups;
        let mut live = std::mem::take(&mut self.live_clients);
        live.clear();
        self.service.dynamic_config().list_clients(|d| {
            live.push(d.client_id);
            CallbackProgression::Continue
        });
        let timeout = self.cfg.ack_timeout;
        let progressed =
            self.requeue_where(|f| !live.contains(&f.client) || timeout.is_some_and(|t| f.sent_at.elapsed() >= t));
        self.waiting.retain(|w| live.contains(&w.origin()) && w.is_connected());
        self.live_clients = live;
        progressed
    }

    fn dispatch(&mut self) -> Result<bool, ShmError> {
        let mut any = false;
        // Control answers first; one that cannot be loaned now (every chunk in use) is retried later,
        // never dropped, so no planner waits for an answer that will not come.
        while let Some((req, kind)) = self.control.pop_front() {
            if !req.is_connected() {
                continue;
            }
            if self.respond_control(&req, kind).is_err() {
                self.control.push_front((req, kind));
                return Ok(any);
            }
            any = true;
        }
        if self.ended {
            while let Some(req) = self.waiting.pop_front() {
                if req.is_connected() && self.respond_control(&req, PayloadKind::End).is_err() {
                    self.waiting.push_front(req);
                    break;
                }
                any = true;
            }
            return Ok(any);
        }
        while !self.queue.is_empty() {
            let Some(req) = self.waiting.pop_front() else { break };
            if !req.is_connected() {
                continue;
            }
            let Some((frame, attempt)) = self.queue.pop_front() else { break };
            let parts = frame.parts();
            let total = match parts.validate() {
                Ok(l) => l.total_len,
                Err(e) => {
                    self.queue.push_front((frame, attempt));
                    return Err(e);
                }
            };
            let mut resp = match req.loan_slice_uninit(total / 8) {
                Ok(r) => r,
                Err(_) => {
                    // Every chunk is held by planners: wait for one to come back (backpressure).
                    self.queue.push_front((frame, attempt));
                    self.waiting.push_front(req);
                    break;
                }
            };
            if let Err(e) = parts.encode_into(as_bytes_uninit::<FrameWord>(resp.payload_mut()), attempt) {
                // Cannot happen for a frame `send` validated against the service's size; keep it anyway.
                self.queue.push_front((frame, attempt));
                self.waiting.push_front(req);
                return Err(e);
            }
            // SAFETY: `encode_into` initialised bytes [0, total) and the loan is exactly total/8 words
            // (total is a multiple of 64), so every word is initialised.
            let resp = unsafe { resp.assume_init() };
            match resp.send() {
                Ok(()) => {
                    self.stats.deliveries += 1;
                    let sent_at = Instant::now();
                    self.in_flight.insert(frame.id, InFlight { client: req.origin(), frame, attempt, sent_at });
                    any = true;
                }
                Err(_) => {
                    // The planner vanished between receive and send: the frame stays first in line.
                    self.queue.push_front((frame, attempt));
                }
            }
        }
        Ok(any)
    }
}

const _: () = {
    const fn send<T: Send>() {}
    send::<FrameProducer>();
    send::<FrameConsumer>();
    send::<ReceivedFrame>();
};

/// A frame a planner holds. The payload stays in shared memory until the frame is acked or dropped;
/// a dropped, unacked frame is redelivered to another planner once this one leaves.
pub struct ReceivedFrame {
    response: Resp,
    id: u64,
    context_digest: u64,
}

impl ReceivedFrame {
    pub fn id(&self) -> u64 {
        self.id
    }

    /// The frame's context digest (echoed in its ack).
    pub fn context_digest(&self) -> u64 {
        self.context_digest
    }

    /// The payload bytes, in the shared-memory segment.
    pub fn bytes(&self) -> &[u8] {
        bytemuck::cast_slice(self.response.payload())
    }

    /// A validated zero-copy view (point map, mask, RGB/JPEG, detections).
    pub fn view(&self) -> Result<FrameView<'_>, ShmError> {
        FrameView::parse(self.bytes())
    }
}

/// Counters of a planner's run.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ConsumerStats {
    pub received: u64,
    pub acked: u64,
    pub dead_nodes_cleaned: u64,
}

/// The planner side: pulls frames from one perception instance.
pub struct FrameConsumer {
    cfg: ShmConfig,
    node: Node<Svc>,
    service: Factory,
    client: Client<Svc, ReqWords, FrameRequest, Words, ()>,
    outstanding: Vec<Pending>,
    held: usize,
    ended: bool,
    last_check: Instant,
    stats: ConsumerStats,
}

/// What [`FrameConsumer::try_next`] found.
pub enum Next {
    /// A frame to work on.
    Frame(ReceivedFrame),
    /// Nothing yet.
    Empty,
    /// The producer finished: no frame will come.
    End,
}

impl FrameConsumer {
    /// Cleans up dead nodes, opens the instance's service and waits (up to `timeout`) for its producer.
    pub fn connect(cfg: &ShmConfig, timeout: Duration) -> Result<Self, ShmError> {
        cfg.validate()?;
        let node = create_node("vega-planner", cfg.handle_signals)?;
        let cleaned = node.try_cleanup_dead_nodes();
        let service = open_service(&node, cfg)?;
        let client = service
            .client_builder()
            .max_active_requests(cfg.prefetch + 1)
            .initial_max_slice_len(cfg.initial_result_bytes.div_ceil(8).max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| ShmError::ipc("client create", e))?;
        let mut me = Self {
            cfg: cfg.clone(),
            node,
            service,
            client,
            outstanding: Vec::new(),
            held: 0,
            ended: false,
            last_check: Instant::now(),
            stats: ConsumerStats { dead_nodes_cleaned: cleaned.cleanups, ..Default::default() },
        };
        let t0 = Instant::now();
        let mut backoff = Backoff::new();
        while me.service.dynamic_config().number_of_servers() == 0 {
            if t0.elapsed() >= timeout {
                return Err(ShmError::ProducerGone { instance: cfg.instance.clone() });
            }
            backoff.wait(&me.node)?;
        }
        for _ in 0..cfg.prefetch {
            me.request(FrameRequest { flags: REQ_WANT, ..Default::default() }, &[], timeout.saturating_sub(t0.elapsed()))?;
        }
        Ok(me)
    }

    pub fn stats(&self) -> &ConsumerStats {
        &self.stats
    }

    /// Whether the producer said `End`.
    pub fn ended(&self) -> bool {
        self.ended
    }

    /// After `End` no frame can arrive any more (the producer sends `End` only once every frame is
    /// acknowledged): forget requests that were answered or abandoned, so their slots come back.
    fn prune_after_end(&mut self) {
        if self.ended {
            self.outstanding.retain(|p| !p.has_response() && p.is_connected());
        }
    }

    /// Sends a request carrying `result`, retrying while the connection to the (just started) server is
    /// not yet there.
    fn request(&mut self, r: FrameRequest, result: &[u8], timeout: Duration) -> Result<(), ShmError> {
        let t0 = Instant::now();
        let mut backoff = Backoff::new();
        let words = result.len().div_ceil(8).max(1);
        loop {
            let mut req = self.client.loan_slice_uninit(words).map_err(|e| ShmError::ipc("request loan", e))?;
            *req.user_header_mut() = FrameRequest { result_len: result.len() as u64, ..r };
            let bytes = as_bytes_uninit::<ResultWord>(req.payload_mut());
            bytes[..result.len()].write_copy_of_slice(result);
            bytes[result.len()..].fill(MaybeUninit::new(0));
            // SAFETY: every byte of the loaned words was written just above (the result, then zeros).
            let req = unsafe { req.assume_init() };
            let pending = req.send().map_err(|e| ShmError::ipc("request send", e))?;
            if pending.number_of_server_connections() > 0 {
                self.outstanding.push(pending);
                return Ok(());
            }
            drop(pending);
            if self.producer_gone() || t0.elapsed() >= timeout {
                return Err(ShmError::ProducerGone { instance: self.cfg.instance.clone() });
            }
            backoff.wait(&self.node)?;
        }
    }

    fn producer_gone(&mut self) -> bool {
        let cleaned = self.node.try_cleanup_dead_nodes();
        self.stats.dead_nodes_cleaned += cleaned.cleanups;
        self.service.dynamic_config().number_of_servers() == 0
    }

    /// The next frame, or `None` once the producer has sent every frame and all were acknowledged.
    /// `ProducerGone` when the producer exited or died; `Timeout` when nothing came within `timeout`.
    pub fn next(&mut self, timeout: Duration) -> Result<Option<ReceivedFrame>, ShmError> {
        let t0 = Instant::now();
        let mut backoff = Backoff::new();
        loop {
            match self.try_next()? {
                Next::Frame(f) => return Ok(Some(f)),
                Next::End => return Ok(None),
                Next::Empty => {}
            }
            if t0.elapsed() >= timeout {
                return Err(ShmError::Timeout { what: "a frame", waited: t0.elapsed() });
            }
            backoff.wait(&self.node)?;
        }
    }

    /// One non-blocking look for a frame (and, every `liveness_period`, for a dead producer).
    pub fn try_next(&mut self) -> Result<Next, ShmError> {
        if self.ended {
            return Ok(Next::End);
        }
        let mut i = 0;
        while i < self.outstanding.len() {
            if let Some(resp) = self.outstanding[i].receive().map_err(|e| ShmError::ipc("receive", e))? {
                self.outstanding.swap_remove(i);
                let bytes: &[u8] = bytemuck::cast_slice(resp.payload());
                let (header, kind) = layout::read_header(bytes)?;
                match kind {
                    PayloadKind::Frame => {
                        let (id, context_digest) = (header.frame_id, header.context_digest);
                        FrameView::parse(bytes)?;
                        self.held += 1;
                        self.stats.received += 1;
                        return Ok(Next::Frame(ReceivedFrame { response: resp, id, context_digest }));
                    }
                    PayloadKind::End => {
                        self.ended = true;
                        self.outstanding.clear();
                        return Ok(Next::End);
                    }
                    PayloadKind::Ack => continue,
                }
            }
            i += 1;
        }
        if self.last_check.elapsed() >= self.cfg.liveness_period {
            self.last_check = Instant::now();
            let dropped = self.outstanding.iter().any(|p| !p.is_connected() && !p.has_response());
            if self.producer_gone() || dropped {
                return Err(ShmError::ProducerGone { instance: self.cfg.instance.clone() });
            }
            if self.outstanding.is_empty() && self.held == 0 {
                let t = self.cfg.liveness_period * 40;
                self.request(FrameRequest { flags: REQ_WANT, ..Default::default() }, &[], t)?;
            }
        }
        Ok(Next::Empty)
    }

    /// Sleeps up to `d` (or until a signal, when the config handles them).
    pub fn wait(&self, d: Duration) -> Result<(), ShmError> {
        self.node.wait(d).map_err(|_| ShmError::Interrupted)
    }

    /// Frames received and not yet acknowledged.
    pub fn held(&self) -> usize {
        self.held
    }

    /// Releases the frame's shared memory and acknowledges it (with the request for the next frame).
    pub fn ack(&mut self, frame: ReceivedFrame, timeout: Duration) -> Result<(), ShmError> {
        self.ack_with(frame, &[], timeout)
    }

    /// Releases the frame's shared memory and acknowledges it with its `result` (copied into this
    /// planner's request; the producer hands it out through [`FrameProducer::take_result`]).
    pub fn ack_with(&mut self, frame: ReceivedFrame, result: &[u8], timeout: Duration) -> Result<(), ShmError> {
        let (id, digest) = (frame.id, frame.context_digest);
        drop(frame);
        self.held = self.held.saturating_sub(1);
        self.prune_after_end();
        let flags = if self.ended { REQ_ACK } else { REQ_ACK | REQ_WANT };
        let r = FrameRequest { ack_frame_id: id, ack_context_digest: digest, flags, ..Default::default() };
        self.request(r, result, timeout)?;
        self.stats.acked += 1;
        Ok(())
    }

    /// Leaves cleanly: the producer confirms it has seen every earlier ack. Frames still held (dropped
    /// without ack) are redelivered to other planners.
    pub fn close(mut self, timeout: Duration) -> Result<ConsumerStats, ShmError> {
        let t0 = Instant::now();
        self.prune_after_end();
        match self.request(FrameRequest { flags: REQ_BYE, ..Default::default() }, &[], timeout) {
            Ok(()) => {}
            Err(ShmError::ProducerGone { .. }) => return Ok(self.stats),
            Err(e) => return Err(e),
        }
        let Some(bye) = self.outstanding.pop() else { return Ok(self.stats) };
        let mut backoff = Backoff::new();
        loop {
            if let Some(resp) = bye.receive().map_err(|e| ShmError::ipc("receive", e))? {
                let bytes: &[u8] = bytemuck::cast_slice(resp.payload());
                if let Ok((_, PayloadKind::Ack)) = layout::read_header(bytes) {
                    return Ok(self.stats);
                }
            }
            if !bye.is_connected() && !bye.has_response() {
                return Ok(self.stats);
            }
            if t0.elapsed() >= timeout {
                return Err(ShmError::Timeout { what: "the producer's goodbye", waited: t0.elapsed() });
            }
            if self.producer_gone() {
                return Ok(self.stats);
            }
            backoff.wait(&self.node)?;
        }
    }
}
