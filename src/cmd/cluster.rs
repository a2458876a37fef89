//! Cluster commands: `vega up`, `submit`, `status`, `pull`, `cancel`, `coordinator`, `worker`, and
//! `vega bench cluster`.
//!
//! `vega up` is the one-laptop path: it runs a coordinator in this process (Zenoh router on a free loopback
//! port, state in `OUT/.vega-coordinator/`), spawns N `vega worker` processes of this same binary that
//! share the cores, submits the job, shows progress, pulls the shards into OUT and writes `OUT/job.json`.
//! Every other command talks to a coordinator at `--connect` (explicit endpoint, no scouting).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use vega_coordinator::net::{DEFAULT_ENDPOINT, Mode, NetConfig};
use vega_coordinator::protocol::{DEFAULT_CLUSTER, JobState, JobStatus, ShardState, StatusReply};
use vega_coordinator::{Client, Coordinator, CoordinatorConfig, PullOutcome};
use vega_proto::spec::JobSpec;

/// Where a client finds the coordinator.
#[derive(clap::Args, Clone, Debug)]
pub struct ConnectArgs {
    /// Zenoh endpoint of the coordinator (or of the router in front of it).
    #[arg(long, default_value = DEFAULT_ENDPOINT)]
    pub connect: String,
    /// Cluster name (key prefix `vega/<cluster>/`).
    #[arg(long, default_value = DEFAULT_CLUSTER)]
    pub cluster: String,
    /// Zenoh JSON5 config file to start from (TLS, access control).
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// Seconds to wait for the coordinator to answer.
    #[arg(long, default_value_t = 10.0)]
    pub wait: f64,
}

impl ConnectArgs {
    fn net(&self) -> NetConfig {
        NetConfig {
            mode: Mode::Client { connect: vec![self.connect.clone()] },
            transport_lease_ms: None,
            config_file: self.zenoh_config.clone(),
        }
    }
}

pub(crate) fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().context("starting the async runtime")
}

async fn connect(args: &ConnectArgs) -> anyhow::Result<Client> {
    Client::connect_ready(&args.net(), &args.cluster, Duration::from_secs_f64(args.wait.max(0.1)))
        .await
        .with_context(|| format!("connecting to the coordinator at {}", args.connect))
}

// ---------------------------------------------------------------------------------------------------------
// vega coordinator

#[derive(clap::Args, Debug)]
pub struct CoordinatorArgs {
    /// Endpoint to listen on as the Zenoh router (workers and the CLI connect here).
    #[arg(long, default_value = DEFAULT_ENDPOINT)]
    pub listen: String,
    /// Instead of being the router: connect as a client to this router (a stand-alone `zenohd`).
    #[arg(long, conflicts_with = "listen")]
    pub router: Option<String>,
    /// State directory (`state.redb`, `shards/`, `uploads/`).
    #[arg(long)]
    pub state: PathBuf,
    #[arg(long, default_value = DEFAULT_CLUSTER)]
    pub cluster: String,
    /// Lease duration in ms (workers renew every third of it) [env: VEGA_LEASE_MS].
    #[arg(long)]
    pub lease_ms: Option<u64>,
    /// Attempts per shard before it fails with its last error [env: VEGA_MAX_ATTEMPTS].
    #[arg(long)]
    pub max_attempts: Option<u32>,
    /// Zenoh transport lease in ms (how fast a stopped worker is noticed) [env: VEGA_TRANSPORT_LEASE_MS].
    #[arg(long)]
    pub transport_lease_ms: Option<u64>,
    /// Zenoh JSON5 config file to start from (TLS, access control).
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
}

fn coordinator_config(args: &CoordinatorArgs) -> anyhow::Result<CoordinatorConfig> {
    let mut cfg = CoordinatorConfig::new(&args.listen, &args.state)?;
    if let Some(r) = &args.router {
        cfg.net.mode = Mode::Client { connect: vec![r.clone()] };
    }
    cfg.cluster = args.cluster.clone();
    if let Some(v) = args.lease_ms {
        cfg.lease_ms = v;
    }
    if let Some(v) = args.max_attempts {
        cfg.max_attempts = v;
    }
    if args.transport_lease_ms.is_some() {
        cfg.net.transport_lease_ms = args.transport_lease_ms;
    }
    cfg.net.config_file = args.zenoh_config.clone();
    Ok(cfg)
}

pub(crate) async fn stop_signal() {
    use tokio::signal::unix::{SignalKind, signal};
    match (signal(SignalKind::terminate()), signal(SignalKind::interrupt())) {
        (Ok(mut t), Ok(mut i)) => {
            tokio::select! {
                _ = t.recv() => {}
                _ = i.recv() => {}
            }
        }
        _ => std::future::pending::<()>().await,
    }
}

pub fn run_coordinator(args: CoordinatorArgs) -> anyhow::Result<()> {
    let cfg = coordinator_config(&args)?;
    runtime()?.block_on(async move {
        let where_ = match &cfg.net.mode {
            Mode::Router { listen } => format!("router on {}", listen.join(", ")),
            Mode::Client { connect } => format!("client of {}", connect.join(", ")),
        };
        let coord = Coordinator::start(cfg.clone()).await.context("starting the coordinator")?;
        eprintln!(
            "vega coordinator: {where_}, cluster `{}`, state {}, lease {} ms, {} attempts",
            cfg.cluster,
            cfg.state_dir.display(),
            cfg.lease_ms,
            cfg.max_attempts
        );
        coord.serve_until(stop_signal()).await?;
        eprintln!("vega coordinator: stopped");
        Ok(())
    })
}

// ---------------------------------------------------------------------------------------------------------
// vega submit / cancel

#[derive(clap::Args, Debug)]
pub struct SubmitArgs {
    /// The job spec (TOML; `vega generate --print-default-config` shows every field).
    pub spec: PathBuf,
    #[command(flatten)]
    pub net: ConnectArgs,
    /// Print `{"job": ID, "shards": N, "frames": N}`.
    #[arg(long)]
    pub json: bool,
}

/// Reads and validates a spec here, so a bad one fails before any network (the coordinator checks again).
fn read_spec(path: &Path) -> anyhow::Result<JobSpec> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let spec = JobSpec::from_toml_str(&text).with_context(|| format!("in {}", path.display()))?;
    // The kernels' own range checks too (the coordinator cannot run them: it knows no kernels).
    vega_worker::convert::KernelParams::from_spec(&spec).with_context(|| format!("in {}", path.display()))?;
    Ok(spec)
}

pub fn run_submit(args: SubmitArgs) -> anyhow::Result<()> {
    let spec = read_spec(&args.spec)?;
    runtime()?.block_on(async move {
        let c = connect(&args.net).await?;
        let r = c.submit(&spec.to_toml_string()).await.context("submitting the job")?;
        if args.json {
            println!("{}", serde_json::json!({"job": r.job_id, "shards": r.n_shards, "frames": r.n_frames}));
        } else {
            println!("{}", r.job_id);
            eprintln!("job {}: {} frames in {} shards", r.job_id, r.n_frames, r.n_shards);
        }
        c.close().await;
        Ok(())
    })
}

#[derive(clap::Args, Debug)]
pub struct CancelArgs {
    pub job: u64,
    #[command(flatten)]
    pub net: ConnectArgs,
}

pub fn run_cancel(args: CancelArgs) -> anyhow::Result<()> {
    runtime()?.block_on(async move {
        let c = connect(&args.net).await?;
        let r = c.cancel(args.job).await?;
        if r.cancelled {
            eprintln!("job {}: cancelled", args.job);
        } else {
            eprintln!("job {}: already {}", args.job, r.state.as_str());
        }
        c.close().await;
        Ok(())
    })
}

// ---------------------------------------------------------------------------------------------------------
// vega status

#[derive(clap::Args, Debug)]
pub struct StatusArgs {
    /// One job (default: all). With a job, leased shards get a row each.
    pub job: Option<u64>,
    /// Redraw until the job(s) end: progress bars on a terminal, one line per change otherwise. Exits 0
    /// when every watched job is done, non-zero when one failed or was cancelled.
    #[arg(long)]
    pub watch: bool,
    /// Print the coordinator's status reply as JSON (with `--watch`: one JSON line per update).
    #[arg(long)]
    pub json: bool,
    /// A row for every shard (not only the leased ones).
    #[arg(long)]
    pub shards: bool,
    /// Redraw interval in seconds for `--watch`.
    #[arg(long, default_value_t = 1.0)]
    pub interval: f64,
    #[command(flatten)]
    pub net: ConnectArgs,
}

fn bar(frac: f64, width: usize) -> String {
    let n = ((frac.clamp(0.0, 1.0)) * width as f64).round() as usize;
    format!("[{}{}]", "#".repeat(n), "-".repeat(width - n))
}

fn fmt_eta(secs: f64) -> String {
    if !secs.is_finite() || secs < 0.0 {
        return "--".into();
    }
    let s = secs.round() as u64;
    format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
}

/// Seconds left at `rate` frames/s (NaN when unknown).
fn eta_s(j: &JobStatus, rate: f64) -> f64 {
    if rate > 0.0 { j.frames_total.saturating_sub(j.frames_done) as f64 / rate } else { f64::NAN }
}

fn rejects_line(j: &JobStatus) -> String {
    j.rejects_by_reason.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", ")
}

/// One line per job: state, progress, rate, ETA, shard counts, rejects.
fn job_line(j: &JobStatus, rate: f64) -> String {
    let frac = if j.frames_total > 0 { j.frames_done as f64 / j.frames_total as f64 } else { 1.0 };
    format!(
        "job {} [{}] {:5.1}%  {}/{} frames  {:.2} frames/s  ETA {}  shards {} done {} leased {} pending {} failed of {}  rejects {}",
        j.id,
        j.state.as_str(),
        100.0 * frac,
        j.frames_done,
        j.frames_total,
        rate,
        if j.state == JobState::Running { fmt_eta(eta_s(j, rate)) } else { "-".into() },
        j.shards_done,
        j.shards_leased,
        j.shards_pending,
        j.shards_failed,
        j.n_shards,
        j.rejects
    )
}

fn shard_row(s: &vega_coordinator::protocol::ShardStatus) -> String {
    let n = (s.frame_end - s.frame_start).max(1);
    let mut row = format!(
        "    shard {:5} {:9} {} {:3}/{:<3} frames {:.2} f/s attempt {}",
        s.index,
        s.state.as_str(),
        bar(s.frames_done as f64 / n as f64, 20),
        s.frames_done,
        n,
        s.frames_per_s,
        s.attempts
    );
    if let Some(w) = s.worker.as_deref().filter(|_| s.state == ShardState::Leased) {
        row.push_str(&format!(" on {w}"));
    }
    if let Some(e) = s.last_error.as_deref().filter(|_| s.state == ShardState::Failed) {
        row.push_str(&format!(": {e}"));
    }
    row
}

/// Human-readable status: workers, then per job its progress, shard counts, rejects by reason, the rows of
/// leased shards (every shard with `all_shards`) and the error of each failed shard.
pub fn render_status(st: &StatusReply, all_shards: bool) -> String {
    use std::fmt::Write;
    let mut o = String::new();
    let alive = st.workers.iter().filter(|w| w.alive).count();
    let _ = writeln!(o, "workers: {alive} alive, {} known; lease {} ms", st.workers.len(), st.lease_ms);
    for j in &st.jobs {
        let frac = if j.frames_total > 0 { j.frames_done as f64 / j.frames_total as f64 } else { 1.0 };
        let _ = writeln!(
            o,
            "job {} [{}] prio {} {} seed {}: {} {:5.1}%  {}/{} frames  {:.2} frames/s  ETA {}",
            j.id,
            j.state.as_str(),
            j.priority,
            j.source,
            j.seed,
            bar(frac, 30),
            100.0 * frac,
            j.frames_done,
            j.frames_total,
            j.frames_per_s,
            if j.state == JobState::Running { fmt_eta(eta_s(j, j.frames_per_s)) } else { "-".into() },
        );
        let _ = writeln!(
            o,
            "  shards: {} done, {} leased, {} pending, {} failed of {}; {} frames kept, {} rejected",
            j.shards_done, j.shards_leased, j.shards_pending, j.shards_failed, j.n_shards, j.frames_kept, j.rejects
        );
        if !j.rejects_by_reason.is_empty() {
            let _ = writeln!(o, "  rejects by reason: {}", rejects_line(j));
        }
        for s in j.shards.iter().filter(|s| all_shards || s.state == ShardState::Leased) {
            let _ = writeln!(o, "{}", shard_row(s));
        }
        for (i, e) in &j.failed {
            let _ = writeln!(o, "  FAILED shard {i}: {e}");
        }
    }
    o
}

/// Frames/s of each job measured by the watcher between status replies (the coordinator's own figure, the
/// sum of the leased shards' rates, drops to zero between leases).
#[derive(Default)]
struct Rates {
    first: BTreeMap<u64, (Instant, u64)>,
}

impl Rates {
    fn rate(&mut self, j: &JobStatus, now: Instant) -> f64 {
        let (t0, f0) = *self.first.entry(j.id).or_insert((now, j.frames_done));
        let dt = now.duration_since(t0).as_secs_f64();
        if dt >= 2.0 && j.frames_done > f0 { (j.frames_done - f0) as f64 / dt } else { j.frames_per_s }
    }
}

/// The end of a watch: every job done is success; a failed or cancelled one is an error naming it.
fn watch_verdict(st: &StatusReply) -> anyhow::Result<()> {
    let mut bad = Vec::new();
    for j in &st.jobs {
        match j.state {
            JobState::Done | JobState::Running => {}
            JobState::Failed => {
                let errs: Vec<String> = j.failed.iter().map(|(i, e)| format!("shard {i}: {e}")).collect();
                bad.push(format!("job {} failed ({})", j.id, errs.join("; ")));
            }
            JobState::Cancelled => bad.push(format!("job {} was cancelled", j.id)),
        }
    }
    if bad.is_empty() { Ok(()) } else { bail!("{}", bad.join("\n")) }
}

/// `--watch` on a terminal: one indicatif bar per job, and one per leased shard with a job or `--shards`.
struct WatchBars {
    multi: indicatif::MultiProgress,
    jobs: BTreeMap<u64, ProgressBar>,
    shards: BTreeMap<(u64, u32), ProgressBar>,
    workers: ProgressBar,
}

impl WatchBars {
    fn new() -> Self {
        let multi = indicatif::MultiProgress::new();
        let workers = multi.add(ProgressBar::new_spinner());
        workers.set_style(ProgressStyle::with_template("{spinner} {msg}").unwrap_or_else(|_| ProgressStyle::default_spinner()));
        WatchBars { multi, jobs: BTreeMap::new(), shards: BTreeMap::new(), workers }
    }

    fn update(&mut self, st: &StatusReply, rates: &mut Rates, per_shard: bool, now: Instant) {
        let alive = st.workers.iter().filter(|w| w.alive).count();
        self.workers.set_message(format!("workers: {alive} alive, {} known", st.workers.len()));
        self.workers.tick();
        let job_style = ProgressStyle::with_template("job {prefix} {bar:40} {pos}/{len} frames  {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar());
        let shard_style = ProgressStyle::with_template("  shard {prefix} {bar:20} {pos}/{len}  {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar());
        let mut live = std::collections::BTreeSet::new();
        for j in &st.jobs {
            let rate = rates.rate(j, now);
            let pb = self.jobs.entry(j.id).or_insert_with(|| {
                let pb = self.multi.add(ProgressBar::new(j.frames_total));
                pb.set_style(job_style.clone());
                pb.set_prefix(j.id.to_string());
                pb
            });
            pb.set_length(j.frames_total);
            pb.set_position(j.frames_done.min(j.frames_total));
            let mut msg = format!(
                "[{}] {rate:.2} frames/s  ETA {}  shards {}/{} ({} leased, {} failed)  rejects {}",
                j.state.as_str(),
                if j.state == JobState::Running { fmt_eta(eta_s(j, rate)) } else { "-".into() },
                j.shards_done,
                j.n_shards,
                j.shards_leased,
                j.shards_failed,
                j.rejects
            );
            if !j.rejects_by_reason.is_empty() {
                msg.push_str(&format!(" ({})", rejects_line(j)));
            }
            for (i, e) in &j.failed {
                msg.push_str(&format!("  FAILED shard {i}: {e}"));
            }
            pb.set_message(msg);
            if !per_shard {
                continue;
            }
            for s in j.shards.iter().filter(|s| s.state == ShardState::Leased) {
                live.insert((j.id, s.index));
                let n = s.frame_end - s.frame_start;
                let sb = self.shards.entry((j.id, s.index)).or_insert_with(|| {
                    let sb = self.multi.insert_after(pb, ProgressBar::new(n));
                    sb.set_style(shard_style.clone());
                    sb.set_prefix(s.index.to_string());
                    sb
                });
                sb.set_position(s.frames_done.min(n));
                sb.set_message(format!("{:.2} f/s  attempt {}  on {}", s.frames_per_s, s.attempts, s.worker.as_deref().unwrap_or("?")));
            }
        }
        let gone: Vec<(u64, u32)> = self.shards.keys().filter(|k| !live.contains(k)).copied().collect();
        for k in gone {
            if let Some(sb) = self.shards.remove(&k) {
                sb.finish_and_clear();
                self.multi.remove(&sb);
            }
        }
    }

    fn finish(self) {
        for (_, sb) in self.shards {
            sb.finish_and_clear();
        }
        for (_, pb) in self.jobs {
            pb.abandon();
        }
        self.workers.finish_and_clear();
    }
}

pub fn run_status(args: StatusArgs) -> anyhow::Result<()> {
    use std::io::IsTerminal;
    let per_shard = args.shards || args.job.is_some();
    runtime()?.block_on(async move {
        let c = connect(&args.net).await?;
        if !args.watch {
            let st = c.status(args.job, true).await?;
            c.close().await;
            if args.json {
                println!("{}", serde_json::to_string(&st)?);
            } else {
                print!("{}", render_status(&st, args.shards));
            }
            return Ok(());
        }
        let interval = Duration::from_secs_f64(args.interval.max(0.05));
        let mut bars = (!args.json && std::io::stderr().is_terminal()).then(WatchBars::new);
        let mut rates = Rates::default();
        let mut last_lines: BTreeMap<u64, String> = BTreeMap::new();
        let stop = stop_signal();
        tokio::pin!(stop);
        let end = loop {
            let st = match c.status(args.job, per_shard).await {
                Ok(st) => st,
                Err(e) => {
                    if let Some(b) = bars.take() {
                        b.finish();
                    }
                    c.close().await;
                    return Err(e).context("asking the coordinator for status");
                }
            };
            let now = Instant::now();
            if args.json {
                println!("{}", serde_json::to_string(&st)?);
            } else if let Some(b) = bars.as_mut() {
                b.update(&st, &mut rates, per_shard, now);
            } else {
                // Not a terminal: one line per job whose line changed.
                for j in &st.jobs {
                    let line = job_line(j, rates.rate(j, now));
                    if last_lines.get(&j.id) != Some(&line) {
                        println!("{line}");
                        last_lines.insert(j.id, line);
                    }
                }
            }
            if st.jobs.iter().all(|j| j.state.is_terminal()) {
                break Some(st);
            }
            tokio::select! {
                _ = tokio::time::sleep(interval) => {}
                _ = &mut stop => break None,
            }
        };
        if let Some(b) = bars.take() {
            b.finish();
        }
        c.close().await;
        let Some(st) = end else { bail!("interrupted") };
        if !args.json {
            print!("{}", render_status(&st, args.shards));
        }
        watch_verdict(&st)
    })
}

// ---------------------------------------------------------------------------------------------------------
// vega pull

#[derive(clap::Args, Debug)]
pub struct PullArgs {
    pub job: u64,
    /// Destination directory.
    #[arg(long)]
    pub to: PathBuf,
    /// Keep pulling until the job finishes.
    #[arg(long)]
    pub follow: bool,
    #[command(flatten)]
    pub net: ConnectArgs,
}

pub fn run_pull(args: PullArgs) -> anyhow::Result<()> {
    runtime()?.block_on(async move {
        let c = connect(&args.net).await?;
        let mut total = vega_coordinator::client::PullSummary::default();
        loop {
            let state = c.status(Some(args.job), false).await?.jobs.remove(0).state;
            let s = c
                .pull_job(args.job, &args.to, |i, o| match o {
                    PullOutcome::Fetched { bytes, resumed_from, .. } if *resumed_from > 0 => {
                        eprintln!("shard {i}: {bytes} bytes (resumed at {resumed_from})")
                    }
                    PullOutcome::Fetched { bytes, .. } => eprintln!("shard {i}: {bytes} bytes"),
                    PullOutcome::Skipped { .. } => {}
                })
                .await?;
            total.fetched += s.fetched;
            total.bytes += s.bytes;
            total.skipped = s.skipped;
            total.not_ready = s.not_ready;
            total.failed = s.failed;
            if !args.follow || state.is_terminal() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
        eprintln!(
            "job {}: {} shard(s) fetched ({} bytes), {} already here, {} not done yet, {} failed -> {}",
            args.job,
            total.fetched,
            total.bytes,
            total.skipped,
            total.not_ready,
            total.failed,
            args.to.display()
        );
        c.close().await;
        Ok(())
    })
}

// ---------------------------------------------------------------------------------------------------------
// vega up

/// How `vega up` lays out its worker processes.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum UpRoles {
    /// `split` when the source runs a model in the worker (`python:...`, where one perception process
    /// should keep the model loaded and busy), `all` otherwise: for sources that are cheap to read
    /// (synthetic, RGB-D, precomputed), whole-pipeline workers need no handoff and do not idle at shard
    /// boundaries while the perception worker leases the next shard.
    Auto,
    /// N workers that each run the whole pipeline (`vega worker --role all`).
    All,
    /// One `--role perception` worker (it leases the shards) and N `--role planner` workers, meeting on a
    /// shared-memory instance of their own.
    Split,
}

impl UpRoles {
    /// `Auto` decided for a job's source spec (`All` or `Split`; the others as they are).
    pub fn resolve(self, source: &str) -> UpRoles {
        match self {
            UpRoles::Auto if source.starts_with("python:") => UpRoles::Split,
            UpRoles::Auto => UpRoles::All,
            r => r,
        }
    }
}

#[derive(clap::Args, Debug)]
pub struct UpArgs {
    /// Worker processes (planners with `--roles split`).
    #[arg(long, default_value_t = 2)]
    pub workers: usize,
    /// Worker layout: `split` puts the iceoryx2 perception/planner seam into the run; `auto` (default)
    /// is `split` for `python:` (model) sources and `all` for the others.
    #[arg(long, value_enum, default_value_t = UpRoles::Auto)]
    pub roles: UpRoles,
    /// Frame source (overrides the config's `source`).
    #[arg(long)]
    pub source: Option<String>,
    /// Number of frames (overrides `frame_end`).
    #[arg(long)]
    pub frames: Option<u64>,
    /// Job seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Frames per shard.
    #[arg(long)]
    pub frames_per_shard: Option<u32>,
    /// TOML job spec.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Output directory (shards, `job.json`; worker logs in `OUT/logs/`; coordinator state in
    /// `OUT/.vega-coordinator/`).
    #[arg(long)]
    pub out: PathBuf,
    /// Threads in total, split between the workers (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Lease duration in ms.
    #[arg(long)]
    pub lease_ms: Option<u64>,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
}

struct Children(Vec<Child>);

impl Children {
    fn alive(&mut self) -> usize {
        self.0.iter_mut().map(|c| c.try_wait()).filter(|w| matches!(w, Ok(None))).count()
    }

    /// SIGTERM to every child still running (they hand over a finished shard and leave).
    fn terminate(&mut self) {
        for c in &mut self.0 {
            if matches!(c.try_wait(), Ok(None)) {
                let _ = Command::new("kill").arg("-TERM").arg(c.id().to_string()).stderr(Stdio::null()).status();
            }
        }
    }

    /// SIGTERM, then SIGKILL after `grace`.
    fn stop(&mut self, grace: Duration) {
        self.terminate();
        let t0 = Instant::now();
        while self.alive() > 0 && t0.elapsed() < grace {
            std::thread::sleep(Duration::from_millis(20));
        }
        for c in &mut self.0 {
            if matches!(c.try_wait(), Ok(None)) {
                let _ = c.kill();
            }
            let _ = c.wait();
        }
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        self.stop(Duration::from_secs(5));
    }
}

fn free_loopback_endpoint() -> anyhow::Result<String> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free loopback port")?;
    Ok(format!("tcp/127.0.0.1:{}", l.local_addr()?.port()))
}

/// One worker process of `vega up`: its log name and its `vega` arguments.
#[derive(Clone, Debug, PartialEq, Eq)]
struct WorkerLaunch {
    name: String,
    args: Vec<String>,
}

/// The worker processes of `vega up` (the `vega worker` CLI contract: `--role all|perception|planner`,
/// perception and planners of one host meeting on `--shm-instance NAME`, planners without `--connect`).
fn worker_launches(roles: UpRoles, workers: usize, endpoint: &str, threads_each: usize, out: &Path, pid: u32) -> Vec<WorkerLaunch> {
    let work = |name: &str| out.join(".vega-work").join(name).to_string_lossy().into_owned();
    // `--role all` is `vega worker`'s default: left out, so all-role workers need nothing new.
    let connected = |name: &str, role: Option<&str>| -> Vec<String> {
        let mut a: Vec<String> = vec!["worker".into()];
        if let Some(role) = role {
            a.extend(["--role".into(), role.into()]);
        }
        a.extend(["--connect".into(), endpoint.into(), "--cluster".into(), "up".into()]);
        a.extend(["--threads".into(), threads_each.to_string(), "--work-dir".into(), work(name)]);
        a.extend(["--id".into(), format!("up-{name}-{pid}")]);
        a
    };
    match roles {
        UpRoles::Auto | UpRoles::All => (0..workers)
            .map(|i| {
                let name = format!("w{i}");
                WorkerLaunch { args: connected(&name, None), name }
            })
            .collect(),
        UpRoles::Split => {
            let shm = format!("up-{pid}");
            let mut p = connected("perception", Some("perception"));
            p.extend(["--shm-instance".into(), shm.clone()]);
            let mut v = vec![WorkerLaunch { name: "perception".into(), args: p }];
            for i in 0..workers {
                let name = format!("planner{i}");
                let mut a: Vec<String> = vec!["worker".into(), "--role".into(), "planner".into(), "--shm-instance".into(), shm.clone()];
                a.extend(["--threads".into(), threads_each.to_string(), "--work-dir".into(), work(&name)]);
                a.extend(["--id".into(), format!("up-{name}-{pid}")]);
                v.push(WorkerLaunch { name, args: a });
            }
            v
        }
    }
}

/// Where `vega up` spent its time (seconds since it started), written into `job.json`.
#[derive(Clone, Copy, Debug, Default)]
struct UpTiming {
    /// The coordinator answers and the job is submitted.
    submitted_s: f64,
    /// The first frame was reported done.
    first_frame_s: Option<f64>,
    /// The job reached a terminal state.
    finished_s: f64,
}

/// Writes `DIR/job.json` from a final status (same layout as `vega generate`'s, plus cluster fields).
fn write_job_json(dir: &Path, spec: &JobSpec, j: &JobStatus, elapsed_s: f64, workers: usize, timing: UpTiming) -> anyhow::Result<()> {
    let shards: Vec<serde_json::Value> = j
        .shards
        .iter()
        .map(|s| {
            serde_json::json!({
                "index": s.index,
                "file": format!("shard-{:05}.mcap", s.index),
                "frame_start": s.frame_start,
                "frame_end": s.frame_end,
                "state": s.state.as_str(),
                "attempts": s.attempts,
                "frames": (s.frame_end - s.frame_start).saturating_sub(s.rejects),
                "rejects": s.rejects,
                "bytes": s.bytes,
                "blake3": s.digest_hex,
                "error": s.last_error.as_ref().filter(|_| s.state == ShardState::Failed),
            })
        })
        .collect();
    let bytes: u64 = j.shards.iter().map(|s| s.bytes).sum();
    let summary = serde_json::json!({
        "spec": spec,
        "job": j.id,
        "state": j.state.as_str(),
        "frames_requested": j.frames_total,
        "frames_written": j.frames_kept,
        "frames_rejected": j.rejects,
        "rejects_by_reason": j.rejects_by_reason,
        "shards": shards,
        "shards_failed": j.failed.iter().map(|(i, e)| serde_json::json!({"index": i, "error": e})).collect::<Vec<_>>(),
        "bytes": bytes,
        "elapsed_s": elapsed_s,
        "frames_per_s": j.frames_total as f64 / elapsed_s.max(1e-9),
        "workers": workers,
        "timing": {
            "submitted_s": timing.submitted_s,
            "first_frame_s": timing.first_frame_s,
            "finished_s": timing.finished_s,
        },
    });
    let path = dir.join("job.json");
    let tmp = dir.join(".job.json.tmp");
    std::fs::write(&tmp, serde_json::to_string_pretty(&summary)? + "\n").with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &path).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Resume: a previous `vega up` into the same OUT with the same spec left its job in the state directory;
/// reuse it (finished shards stay finished). Other unfinished jobs there are cancelled. A new job's
/// workers write straight into OUT (same host: no upload, no pull).
async fn submit_or_resume(args: &UpArgs, c: &Client, spec: &JobSpec, out: &Path) -> anyhow::Result<vega_coordinator::protocol::SubmitReply> {
    let toml = spec.to_toml_string();
    let previous = c.status(None, false).await?.jobs;
    let mut reuse = None;
    for j in &previous {
        if j.state == JobState::Running && j.spec_toml == toml && reuse.is_none() {
            reuse = Some(j.clone());
        } else if j.state == JobState::Running {
            c.cancel(j.id).await?;
        }
    }
    Ok(match reuse {
        Some(j) => {
            if !args.quiet {
                eprintln!("vega up: resuming job {} ({} of {} shards already done)", j.id, j.shards_done, j.n_shards);
            }
            vega_coordinator::protocol::SubmitReply { job_id: j.id, n_shards: j.n_shards, n_frames: j.frames_total }
        }
        None => c.submit_to(&toml, out).await.context("submitting the job")?,
    })
}

pub fn run_up(args: UpArgs) -> anyhow::Result<()> {
    if args.workers == 0 {
        bail!("--workers must be at least 1");
    }
    let started = Instant::now();
    let spec = super::generate::job_spec(args.config.as_deref(), args.source.clone(), args.frames, args.seed, args.frames_per_shard)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let out = std::fs::canonicalize(&args.out)?;
    let logs = out.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let total_threads = args.threads.unwrap_or(cores).max(1);
    let per_worker = (total_threads / args.workers).max(1);
    let exe = std::env::current_exe().context("locating the vega binary")?;
    let rt = runtime()?;
    rt.block_on(async move {
        let state_dir = out.join(".vega-coordinator");
        let mut coord = None;
        let mut endpoint = String::new();
        for _ in 0..5 {
            endpoint = free_loopback_endpoint()?;
            let mut cfg = CoordinatorConfig::new(&endpoint, &state_dir)?;
            cfg.cluster = "up".into();
            if let Some(l) = args.lease_ms {
                cfg.lease_ms = l;
            }
            match Coordinator::start(cfg).await {
                Ok(c) => {
                    coord = Some(c);
                    break;
                }
                Err(e) => eprintln!("vega up: coordinator on {endpoint}: {e}; trying another port"),
            }
        }
        let coord = coord.context("could not start the coordinator")?;
        let result = async {
            // The coordinator's own session serves this process's queries (no second session to open).
            // Submit before the workers exist, so their first lease request already finds work.
            let c = Client::with_session(coord.session().clone(), "up");
            c.wait_ready(Duration::from_secs(20)).await.context("the coordinator did not answer")?;
            let sub = submit_or_resume(&args, &c, &spec, &out).await?;
            let submitted_s = started.elapsed().as_secs_f64();
            let mut children = Children(Vec::new());
            for w in worker_launches(args.roles.resolve(&spec.source), args.workers, &endpoint, per_worker, &out, std::process::id()) {
                let log_path = logs.join(format!("{}.log", w.name));
                let log = std::fs::File::create(&log_path).with_context(|| format!("creating {}", log_path.display()))?;
                let child = Command::new(&exe)
                    .args(&w.args)
                    .stdin(Stdio::null())
                    .stdout(log.try_clone().context("log file")?)
                    .stderr(log)
                    .spawn()
                    .with_context(|| format!("spawning worker {} ({})", w.name, exe.display()))?;
                children.0.push(child);
            }
            let r = drive_up(&args, &c, sub, &spec, &out, &mut children, started, submitted_s).await;
            // Not `close`: the session is the coordinator's.
            drop(c);
            children.stop(Duration::from_secs(10));
            r
        }
        .await;
        let _ = coord.stop().await;
        result
    })
}

#[allow(clippy::too_many_arguments)]
async fn drive_up(
    args: &UpArgs,
    c: &Client,
    sub: vega_coordinator::protocol::SubmitReply,
    spec: &JobSpec,
    out: &Path,
    children: &mut Children,
    started: Instant,
    submitted_s: f64,
) -> anyhow::Result<()> {
    let n_procs = children.0.len();
    if sub.n_shards < args.workers as u32 && !args.quiet {
        eprintln!("vega up: only {} shard(s) for {} workers; use --frames-per-shard to split finer", sub.n_shards, args.workers);
    }
    let bar = if args.quiet { ProgressBar::hidden() } else { ProgressBar::new(sub.n_frames) };
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} frames  {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.enable_steady_tick(Duration::from_millis(200));
    let interrupted = Arc::new(AtomicBool::new(false));
    let flag = interrupted.clone();
    tokio::spawn(async move {
        stop_signal().await;
        flag.store(true, Ordering::Relaxed);
    });
    let mut timing = UpTiming { submitted_s, ..UpTiming::default() };
    let mut pulled = 0u32;
    let mut last_pull = Instant::now();
    let job = loop {
        if interrupted.load(Ordering::Relaxed) {
            bar.abandon();
            bail!("interrupted; the job's state is kept in {}", out.join(".vega-coordinator").display());
        }
        let j = match c.status(Some(sub.job_id), false).await {
            Ok(mut st) => st.jobs.remove(0),
            Err(e) => {
                bar.abandon();
                return Err(e).context("asking the coordinator for progress");
            }
        };
        let elapsed = started.elapsed().as_secs_f64().max(1e-3);
        if timing.first_frame_s.is_none() && j.frames_done > 0 {
            timing.first_frame_s = Some(elapsed);
        }
        bar.set_position(j.frames_done.min(j.frames_total));
        bar.set_message(format!(
            "{:.2} frames/s  shards {}/{} ({} leased, {} failed)  rejects {}  workers {}",
            j.frames_done as f64 / elapsed,
            j.shards_done,
            j.n_shards,
            j.shards_leased,
            j.shards_failed,
            j.rejects,
            children.alive()
        ));
        if j.state.is_terminal() {
            timing.finished_s = elapsed;
            break j;
        }
        if children.alive() == 0 {
            bar.abandon();
            bail!("every worker process exited before the job finished (logs in {})", out.join("logs").display());
        }
        // A job that uploads (resumed from an older state directory): pull finished shards as they come,
        // so the end is quick. Jobs written straight into OUT need no pull.
        if j.output.is_none() && last_pull.elapsed() > Duration::from_secs(2) && j.shards_done > pulled {
            let s = c.pull_job(sub.job_id, out, |_, _| {}).await?;
            pulled = s.fetched + s.skipped;
            last_pull = Instant::now();
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    // The workers may leave now (they overlap their shutdown with the last pull and job.json).
    children.terminate();
    bar.finish_and_clear();
    // Fetches what is not in OUT yet; shards already there are only checked against their digest.
    c.pull_job(sub.job_id, out, |_, _| {}).await.context("pulling shards")?;
    let elapsed = started.elapsed().as_secs_f64();
    let final_status = c.status(Some(sub.job_id), true).await?.jobs.remove(0);
    write_job_json(out, spec, &final_status, elapsed, n_procs, timing)?;
    if !args.quiet {
        eprintln!(
            "{} frames ({} written, {} rejected) in {elapsed:.1} s = {:.2} frames/s with {} worker process(es); {} shards -> {}",
            job.frames_total,
            final_status.frames_kept,
            final_status.rejects,
            job.frames_total as f64 / elapsed.max(1e-9),
            n_procs,
            final_status.n_shards,
            out.display()
        );
    }
    match final_status.state {
        JobState::Done => Ok(()),
        JobState::Failed => {
            let lines: Vec<String> = final_status.failed.iter().map(|(i, e)| format!("shard {i}: {e}")).collect();
            bail!("{} shard(s) failed:\n  {}", lines.len(), lines.join("\n  "))
        }
        other => bail!("job ended {}", other.as_str()),
    }
}

// ---------------------------------------------------------------------------------------------------------
// vega bench cluster

#[derive(clap::Args, Debug)]
pub struct BenchClusterArgs {
    #[arg(long)]
    pub json: bool,
    /// Simulated workers for the lease/progress throughput test.
    #[arg(long, default_value_t = 64)]
    pub sim_workers: usize,
    /// Renewals per lease in the throughput test.
    #[arg(long, default_value_t = 20)]
    pub renews_per_lease: usize,
    /// Seconds of the throughput test.
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Frames of the big job whose coordinator RSS is measured.
    #[arg(long, default_value_t = 250_000)]
    pub rss_frames: u64,
    /// Frames of the end-to-end comparison (`vega up --workers 2` vs `vega generate`); 0 skips it.
    #[arg(long, default_value_t = 16)]
    pub e2e_frames: u64,
    /// Frames per shard in the end-to-end comparison.
    #[arg(long, default_value_t = 2)]
    pub e2e_frames_per_shard: u32,
    /// Runs of each side in the end-to-end comparison, alternated (generate, up, generate, up...); the
    /// medians are compared.
    #[arg(long, default_value_t = 3)]
    pub e2e_runs: usize,
    /// Only the end-to-end comparison (no throughput or RSS tests).
    #[arg(long)]
    pub e2e_only: bool,
    /// Job spec for the end-to-end comparison.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

fn rss_kb(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines().find(|l| l.starts_with("VmRSS:"))?.split_whitespace().nth(1)?.parse().ok()
}

fn bench_tmp(name: &str) -> anyhow::Result<PathBuf> {
    let d = std::env::temp_dir().join(format!("vega-bench-cluster-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d)?;
    Ok(d)
}

/// Simulated workers hammering a coordinator with lease + renew + complete (shared output, tiny files).
async fn bench_throughput(args: &BenchClusterArgs) -> anyhow::Result<serde_json::Value> {
    use vega_coordinator::protocol::*;
    let dir = bench_tmp("throughput")?;
    let ep = free_loopback_endpoint()?;
    let mut cfg = CoordinatorConfig::new(&ep, &dir.join("state"))?;
    cfg.cluster = "bench".into();
    cfg.lease_ms = 60_000;
    let coord = Coordinator::start(cfg).await?;
    let shared = dir.join("shared");
    std::fs::create_dir_all(&shared)?;
    let sessions = 4usize;
    let mut clients = Vec::new();
    for _ in 0..sessions {
        clients.push(Arc::new(Client::connect_ready(&NetConfig::client(&ep), "bench", Duration::from_secs(20)).await?));
    }
    let spec = format!(
        "source = \"synthetic\"\nframe_start = 0\nframe_end = 200000\nframes_per_shard = 1\noutput = \"{}\"\n",
        shared.display()
    );
    let sub = {
        let mut c0 = Client::connect_ready(&NetConfig::client(&ep), "bench", Duration::from_secs(20)).await?;
        c0.timeout = Duration::from_secs(120);
        let s = c0.submit(&spec).await?;
        c0.close().await;
        s
    };
    let deadline = Instant::now() + Duration::from_secs_f64(args.seconds.max(0.5));
    let counts = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let leases = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let started = Instant::now();
    let mut tasks = Vec::new();
    for w in 0..args.sim_workers {
        let c = clients[w % sessions].clone();
        let counts = counts.clone();
        let leases = leases.clone();
        let shared = shared.clone();
        let renews = args.renews_per_lease;
        tasks.push(tokio::spawn(async move {
            let worker = format!("sim{w}");
            while Instant::now() < deadline {
                let r: LeaseReply = c.rpc(method::LEASE, &LeaseRequest { worker: worker.clone(), protocol: PROTOCOL_VERSION }).await?;
                counts.fetch_add(1, Ordering::Relaxed);
                let Some(g) = r.grant else { continue };
                leases.fetch_add(1, Ordering::Relaxed);
                for k in 0..renews {
                    let req = RenewRequest {
                        worker: worker.clone(),
                        lease_id: g.lease_id,
                        job_id: g.job_id,
                        shard: g.shard.index,
                        frames_done: k as u64,
                        rejects: 0,
                        frames_total: 1,
                        frames_per_s: 1.0,
                    };
                    let _: RenewReply = c.rpc(method::RENEW, &req).await?;
                    counts.fetch_add(1, Ordering::Relaxed);
                }
                let path = shared.join(g.shard.file_name());
                let bytes = g.shard.index.to_le_bytes();
                std::fs::write(&path, bytes)?;
                let req = CompleteRequest {
                    worker: worker.clone(),
                    lease_id: g.lease_id,
                    job_id: g.job_id,
                    shard: g.shard.index,
                    digest_hex: blake3::hash(&bytes).to_hex().to_string(),
                    bytes: 4,
                    n_frames: 1,
                    n_rejects: 0,
                    rejects_by_reason: BTreeMap::new(),
                    shared_path: Some(path.to_string_lossy().into_owned()),
                };
                let r: CompleteReply = c.rpc(method::COMPLETE, &req).await?;
                anyhow::ensure!(r.outcome == CompleteOutcome::Accepted, "completion not accepted: {:?}", r.outcome);
                counts.fetch_add(1, Ordering::Relaxed);
            }
            anyhow::Ok(())
        }));
    }
    for t in tasks {
        t.await??;
    }
    let elapsed = started.elapsed().as_secs_f64();
    let n = counts.load(Ordering::Relaxed);
    let st = clients[0].status(Some(sub.job_id), false).await?;
    let done = st.jobs[0].shards_done;
    for c in clients {
        if let Ok(c) = Arc::try_unwrap(c) {
            c.close().await;
        }
    }
    coord.stop().await?;
    let _ = std::fs::remove_dir_all(&dir);
    Ok(serde_json::json!({
        "sim_workers": args.sim_workers,
        "messages": n,
        "seconds": elapsed,
        "messages_per_s": n as f64 / elapsed,
        "leases": leases.load(Ordering::Relaxed),
        "shards_completed": done,
        "goal_messages_per_s": 10_000,
    }))
}

/// RSS of a `vega coordinator` child holding a big job, after planning it and leasing some shards.
async fn bench_rss(args: &BenchClusterArgs, frames_per_shard: u32) -> anyhow::Result<serde_json::Value> {
    let dir = bench_tmp(&format!("rss{frames_per_shard}"))?;
    let ep = free_loopback_endpoint()?;
    let exe = std::env::current_exe()?;
    let mut child = Command::new(&exe)
        .arg("coordinator")
        .args(["--listen", &ep, "--cluster", "bench"])
        .arg("--state")
        .arg(dir.join("state"))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()?;
    let pid = child.id();
    let result = async {
        let mut c = Client::connect_ready(&NetConfig::client(&ep), "bench", Duration::from_secs(30)).await?;
        c.timeout = Duration::from_secs(120);
        let idle_kb = rss_kb(pid).unwrap_or(0);
        let spec = format!(
            "source = \"synthetic\"\nframe_start = 0\nframe_end = {}\nframes_per_shard = {frames_per_shard}\n",
            args.rss_frames
        );
        let t0 = Instant::now();
        let sub = c.submit(&spec).await?;
        let submit_s = t0.elapsed().as_secs_f64();
        use vega_coordinator::protocol::*;
        for i in 0..100 {
            let _: LeaseReply = c.rpc(method::LEASE, &LeaseRequest { worker: format!("r{i}"), protocol: PROTOCOL_VERSION }).await?;
        }
        let _ = c.status(Some(sub.job_id), false).await?;
        let kb = rss_kb(pid).unwrap_or(0);
        c.close().await;
        anyhow::Ok(serde_json::json!({
            "frames": args.rss_frames,
            "frames_per_shard": frames_per_shard,
            "shards": sub.n_shards,
            "submit_s": submit_s,
            "rss_idle_mb": idle_kb as f64 / 1024.0,
            "rss_mb": kb as f64 / 1024.0,
            "goal_rss_mb": 200,
        }))
    }
    .await;
    let _ = Command::new("kill").arg("-TERM").arg(pid.to_string()).stderr(Stdio::null()).status();
    let _ = child.wait();
    let _ = std::fs::remove_dir_all(&dir);
    result
}

fn bench_e2e(args: &BenchClusterArgs) -> anyhow::Result<serde_json::Value> {
    let exe = std::env::current_exe()?;
    let dir = bench_tmp("e2e")?;
    let mut common: Vec<String> = vec![
        "--frames".into(),
        args.e2e_frames.to_string(),
        "--frames-per-shard".into(),
        args.e2e_frames_per_shard.to_string(),
        "--quiet".into(),
    ];
    if let Some(c) = &args.config {
        common.push("--config".into());
        common.push(c.to_string_lossy().into_owned());
    }
    let time = |sub: &str, extra: &[&str], out: &Path| -> anyhow::Result<f64> {
        let t0 = Instant::now();
        let st = Command::new(&exe).arg(sub).args(&common).args(extra).arg("--out").arg(out).stdin(Stdio::null()).status()?;
        anyhow::ensure!(st.success(), "vega {sub} failed");
        Ok(t0.elapsed().as_secs_f64())
    };
    let digests = |p: &Path| -> anyhow::Result<Vec<String>> {
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(p.join("job.json"))?)?;
        Ok(v["shards"].as_array().map(|a| a.iter().map(|s| s["blake3"].as_str().unwrap_or("").to_string()).collect()).unwrap_or_default())
    };
    let median = |v: &mut Vec<f64>| -> f64 {
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
    };
    let (mut gen_runs, mut up_runs) = (Vec::new(), Vec::new());
    let mut same = true;
    for r in 0..args.e2e_runs.max(1) {
        let (g, u) = (dir.join(format!("generate-{r}")), dir.join(format!("up-{r}")));
        gen_runs.push(time("generate", &[], &g)?);
        up_runs.push(time("up", &["--workers", "2"], &u)?);
        same &= digests(&g)? == digests(&u)?;
        let _ = std::fs::remove_dir_all(&g);
        let _ = std::fs::remove_dir_all(&u);
    }
    let runs = serde_json::json!({"generate_s": gen_runs.clone(), "up_2_workers_s": up_runs.clone()});
    let gen_s = median(&mut gen_runs);
    let up_s = median(&mut up_runs);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(serde_json::json!({
        "frames": args.e2e_frames,
        "frames_per_shard": args.e2e_frames_per_shard,
        "runs": runs,
        "generate_s": gen_s,
        "up_2_workers_s": up_s,
        "generate_frames_per_s": args.e2e_frames as f64 / gen_s,
        "up_frames_per_s": args.e2e_frames as f64 / up_s,
        "ratio": gen_s / up_s,
        "digests_identical": same,
        "goal_ratio": 0.9,
    }))
}

pub fn run_bench_cluster(args: BenchClusterArgs) -> anyhow::Result<()> {
    let rt = runtime()?;
    let (throughput, rss) = if args.e2e_only {
        (serde_json::Value::Null, Vec::new())
    } else {
        let t = rt.block_on(bench_throughput(&args))?;
        let rss_default = rt.block_on(bench_rss(&args, JobSpec::default().frames_per_shard))?;
        let rss_one = rt.block_on(bench_rss(&args, 1))?;
        (t, vec![rss_default, rss_one])
    };
    let e2e = if args.e2e_frames > 0 { Some(bench_e2e(&args)?) } else { None };
    let report = serde_json::json!({
        "throughput": throughput,
        "rss": rss,
        "end_to_end": e2e,
    });
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        if !args.e2e_only {
            println!(
                "coordinator: {:.0} messages/s with {} simulated workers (goal 10000)",
                report["throughput"]["messages_per_s"].as_f64().unwrap_or(0.0),
                args.sim_workers
            );
        }
        for r in report["rss"].as_array().into_iter().flatten() {
            println!(
                "coordinator RSS with a {}-frame job in {} shards: {:.1} MB (goal 200)",
                r["frames"], r["shards"], r["rss_mb"].as_f64().unwrap_or(0.0)
            );
        }
        if let Some(e) = report["end_to_end"].as_object() {
            println!(
                "end to end (medians of {} alternated runs): vega up --workers 2 {:.2} frames/s vs vega generate {:.2} frames/s = {:.2}x (goal 0.9x); digests identical: {}",
                args.e2e_runs.max(1),
                e["up_frames_per_s"].as_f64().unwrap_or(0.0),
                e["generate_frames_per_s"].as_f64().unwrap_or(0.0),
                e["ratio"].as_f64().unwrap_or(0.0),
                e["digests_identical"]
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn up_worker_launches_follow_the_worker_cli_contract() {
        let out = Path::new("/o");
        let all = worker_launches(UpRoles::All, 2, "tcp/127.0.0.1:9", 1, out, 42);
        assert_eq!(all.len(), 2);
        assert_eq!(all[1].name, "w1");
        assert_eq!(
            all[1].args,
            ["worker", "--connect", "tcp/127.0.0.1:9", "--cluster", "up", "--threads", "1", "--work-dir", "/o/.vega-work/w1", "--id", "up-w1-42"]
        );
        assert_eq!(UpRoles::Auto.resolve("synthetic:3"), UpRoles::All);
        assert_eq!(UpRoles::Auto.resolve("rgbd:m.toml"), UpRoles::All);
        assert_eq!(UpRoles::Auto.resolve("python:vega_bench.adapters.combined:infer@video:a.mp4"), UpRoles::Split);
        assert_eq!(UpRoles::Split.resolve("synthetic"), UpRoles::Split);
        assert_eq!(UpRoles::All.resolve("python:m:f@synthetic"), UpRoles::All);
        let split = worker_launches(UpRoles::Split, 2, "tcp/127.0.0.1:9", 1, out, 42);
        let names: Vec<&str> = split.iter().map(|w| w.name.as_str()).collect();
        assert_eq!(names, ["perception", "planner0", "planner1"]);
        let p = &split[0].args;
        assert_eq!(&p[..3], ["worker", "--role", "perception"]);
        assert!(p.windows(2).any(|w| w == ["--connect", "tcp/127.0.0.1:9"]));
        assert!(p.windows(2).any(|w| w == ["--shm-instance", "up-42"]));
        for pl in &split[1..] {
            assert_eq!(&pl.args[..5], ["worker", "--role", "planner", "--shm-instance", "up-42"]);
            assert!(!pl.args.iter().any(|a| a == "--connect"), "planners need no --connect: {:?}", pl.args);
        }
    }

    fn job(state: JobState) -> JobStatus {
        JobStatus {
            id: 7,
            state,
            priority: 0,
            source: "synthetic".into(),
            seed: 1,
            frame_start: 0,
            frame_end: 10,
            n_shards: 2,
            shards_pending: 0,
            shards_leased: 1,
            shards_done: 1,
            shards_failed: 0,
            frames_total: 10,
            frames_done: 6,
            frames_kept: 4,
            rejects: 1,
            rejects_by_reason: [("no_floor".to_string(), 1)].into_iter().collect(),
            frames_per_s: 2.0,
            output: None,
            failed: Vec::new(),
            shards: Vec::new(),
            spec_toml: String::new(),
        }
    }

    #[test]
    fn status_lines_and_verdicts() {
        let j = job(JobState::Running);
        let line = job_line(&j, 2.0);
        assert!(line.contains("job 7 [running]") && line.contains("6/10 frames") && line.contains("ETA 0:00:02"), "{line}");
        let st = StatusReply { jobs: vec![j.clone()], workers: Vec::new(), lease_ms: 1000 };
        let text = render_status(&st, false);
        assert!(text.contains("rejects by reason: no_floor 1"), "{text}");
        assert!(watch_verdict(&st).is_ok());
        let mut f = job(JobState::Failed);
        f.failed = vec![(1, "boom".into())];
        let st = StatusReply { jobs: vec![f], workers: Vec::new(), lease_ms: 1000 };
        let e = watch_verdict(&st).unwrap_err().to_string();
        assert!(e.contains("job 7 failed") && e.contains("shard 1: boom"), "{e}");
        let st = StatusReply { jobs: vec![job(JobState::Cancelled)], workers: Vec::new(), lease_ms: 1000 };
        assert!(watch_verdict(&st).unwrap_err().to_string().contains("cancelled"));
    }
}
