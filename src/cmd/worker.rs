//! `vega worker`: the lease loop around the single-host pipeline (see `vega_worker::lease`), in one of three
//! roles: `all` (one process computes whole shards), or split on one host into one `perception` process
//! (leases shards, reads the source, writes shards) and any number of `planner` processes (no Zenoh; they
//! pull frames from the perception process through iceoryx2 shared memory, see `vega_worker::split`).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::Context;
use vega_coordinator::net::DEFAULT_ENDPOINT;
use vega_coordinator::protocol::DEFAULT_CLUSTER;
use vega_proto::spec::{JobSpec, ShardPlan};
use vega_worker::lease::{self, LeaseConfig, RunError, RunOutput, RunProgress, ShardRunner};
use vega_worker::pipeline::{ShardOutput, ShardProgress, StageClock};
use vega_worker::split::{self, PerceptionRunner, PlannerConfig};

use super::cluster::{runtime, stop_signal};

/// What a worker process does.
#[derive(clap::ValueEnum, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Role {
    /// Lease shards and compute them in this process.
    #[default]
    All,
    /// Lease shards, read their frames and hand them to this host's planners; write the shards.
    Perception,
    /// Plan the frames of this host's perception process (no coordinator connection).
    Planner,
}

#[derive(clap::Args, Debug)]
pub struct WorkerArgs {
    /// `all`: compute whole shards; `perception` + `planner`: split one host's work between one
    /// perception process and planner processes over shared memory.
    #[arg(long, value_enum, default_value_t = Role::All)]
    pub role: Role,
    /// iceoryx2 instance joining a host's perception and planner processes (default `vega-<cluster>`).
    #[arg(long)]
    pub shm_instance: Option<String>,
    /// Zenoh endpoint of the coordinator / router.
    #[arg(long, default_value = DEFAULT_ENDPOINT)]
    pub connect: String,
    /// Pipeline threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Where shards are written before upload.
    #[arg(long, default_value = ".vega-worker")]
    pub work_dir: PathBuf,
    #[arg(long, default_value = DEFAULT_CLUSTER)]
    pub cluster: String,
    /// Worker id (default: host-pid-random).
    #[arg(long)]
    pub id: Option<String>,
    /// Zenoh transport lease in ms [env: VEGA_TRANSPORT_LEASE_MS].
    #[arg(long)]
    pub transport_lease_ms: Option<u64>,
    /// Zenoh JSON5 config file to start from (TLS).
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// Exit after this many leases.
    #[arg(long)]
    pub max_shards: Option<u64>,
    /// Exit after this many seconds without work (a planner: without a perception process).
    #[arg(long)]
    pub exit_when_idle: Option<f64>,
}

fn to_run_output(o: ShardOutput) -> RunOutput {
    RunOutput {
        path: o.path,
        digest_hex: o.digest_hex,
        bytes: o.bytes,
        n_frames: o.n_frames,
        n_rejects: o.n_rejects,
        rejects_by_reason: o.rejects_by_reason,
    }
}

fn to_run_error(e: vega_worker::WorkerError) -> RunError {
    match e {
        vega_worker::WorkerError::Cancelled => RunError::Cancelled,
        e => RunError::Failed(e.to_string()),
    }
}

/// The perception role behind the lease loop: frames go to the planners, outcomes come back.
pub struct SplitRunner(pub PerceptionRunner);

impl ShardRunner for SplitRunner {
    fn check(&self, spec: &JobSpec) -> Result<(), String> {
        vega_worker::pipeline::check_source(spec).map_err(|e| e.to_string())
    }

    fn run(
        &self,
        spec: &JobSpec,
        shard: &ShardPlan,
        out_dir: &Path,
        progress: &(dyn Fn(RunProgress) + Sync),
        cancel: &AtomicBool,
    ) -> Result<RunOutput, RunError> {
        let p = |sp: ShardProgress| {
            progress(RunProgress { frames_done: sp.frames_done, rejects: sp.rejects, frames_total: sp.frames_total })
        };
        let (out, stats) = self.0.run_shard(spec, shard, out_dir, &p, cancel, &StageClock::default()).map_err(to_run_error)?;
        let ps = self.0.producer_stats().unwrap_or_default();
        eprintln!(
            "vega perception: shard {} done: {} frames from planners ({} handed over during the previous shard), {} computed here; totals: {} deliveries, {} redelivered, {} dead nodes cleaned",
            shard.index, stats.from_planners, stats.from_lookahead, stats.local, ps.deliveries, ps.redelivered, ps.dead_nodes_cleaned
        );
        Ok(to_run_output(out))
    }
}

/// The real pipeline behind the lease loop. Shards run inside `pool` (as `vega generate` runs them), so
/// the stages' `rayon::join`s start on a worker of the pool rather than waking it from the lease loop's
/// blocking thread.
pub struct PipelineRunner {
    pub pool: rayon::ThreadPool,
}

impl ShardRunner for PipelineRunner {
    fn check(&self, spec: &JobSpec) -> Result<(), String> {
        vega_worker::pipeline::check_source(spec).map_err(|e| e.to_string())
    }

    fn run(
        &self,
        spec: &JobSpec,
        shard: &ShardPlan,
        out_dir: &Path,
        progress: &(dyn Fn(RunProgress) + Sync),
        cancel: &AtomicBool,
    ) -> Result<RunOutput, RunError> {
        std::fs::create_dir_all(out_dir).map_err(|e| RunError::Failed(format!("create {}: {e}", out_dir.display())))?;
        let p = |sp: vega_worker::pipeline::ShardProgress| {
            progress(RunProgress { frames_done: sp.frames_done, rejects: sp.rejects, frames_total: sp.frames_total })
        };
        self.pool
            .install(|| vega_worker::pipeline::run_shard(spec, shard, out_dir, &p, cancel))
            .map(to_run_output)
            .map_err(to_run_error)
    }
}

pub fn run_worker(args: WorkerArgs) -> anyhow::Result<()> {
    // whole-pipeline workers run shards in a pool of their own (`PipelineRunner`); the split's roles use
    // the global pool (a planner plans its frames there, a perception worker its fallback frames)
    let pipeline_pool = if args.role == Role::All {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(args.threads.unwrap_or(0));
        Some(pool.thread_name(|i| format!("vega-pipeline-{i}")).build().context("configuring worker threads")?)
    } else {
        if let Some(n) = args.threads {
            rayon::ThreadPoolBuilder::new().num_threads(n).build_global().context("configuring worker threads")?;
        }
        None
    };
    let instance = args.shm_instance.clone().unwrap_or_else(|| split::default_instance(&args.cluster));
    if args.role == Role::Planner {
        let mut cfg = PlannerConfig::new(split::shm_config(&instance));
        cfg.exit_when_idle = args.exit_when_idle.map(Duration::from_secs_f64);
        cfg.fault_ack_delay = fault_ms("VEGA_FAULT_PLANNER_ACK_DELAY_MS").map(Duration::from_millis);
        eprintln!("vega planner: serving instance {instance} with {} threads", rayon::current_num_threads());
        let stats = split::run_planner(&cfg)?;
        eprintln!(
            "vega planner: stopped after {} frames over {} connection(s) ({} producer(s) lost, {} spec(s))",
            stats.frames, stats.connections, stats.producers_lost, stats.specs_parsed
        );
        return Ok(());
    }
    let transport_lease_ms = match args.transport_lease_ms {
        Some(v) => Some(v),
        None => vega_coordinator::net::env_ms("VEGA_TRANSPORT_LEASE_MS")?,
    };
    let cfg = LeaseConfig {
        connect: vec![args.connect.clone()],
        cluster: args.cluster.clone(),
        worker_id: args.id.clone().unwrap_or_else(lease::default_worker_id),
        work_dir: args.work_dir.clone(),
        transport_lease_ms,
        zenoh_config: args.zenoh_config.clone(),
        max_shards: args.max_shards,
        exit_when_idle: args.exit_when_idle.map(Duration::from_secs_f64),
    };
    runtime()?.block_on(async move {
        let (tx, rx) = tokio::sync::watch::channel(false);
        tokio::spawn(async move {
            stop_signal().await;
            let _ = tx.send(true);
        });
        let id = cfg.worker_id.clone();
        eprintln!("vega worker {id}: connecting to {}", args.connect);
        let stats = match args.role {
            Role::Perception => {
                let runner = Arc::new(SplitRunner(PerceptionRunner::new(split::shm_config(&instance))));
                runner.0.start()?;
                eprintln!("vega worker {id}: perception for instance {instance}");
                let stats = lease::run_lease_loop(cfg, runner.clone(), rx).await?;
                // Planners see `End` and wait for the next perception process of this instance.
                let r = runner.clone();
                tokio::task::spawn_blocking(move || r.0.finish(Duration::from_secs(2))).await??;
                stats
            }
            Role::All | Role::Planner => {
                let pool = pipeline_pool.expect("a whole-pipeline worker has its pool (planners returned above)");
                lease::run_lease_loop(cfg, Arc::new(PipelineRunner { pool }), rx).await?
            }
        };
        eprintln!(
            "vega worker {id}: stopped after {} lease(s): {} accepted, {} duplicate, {} ignored, {} failed, {} abandoned",
            stats.leases, stats.accepted, stats.duplicates, stats.ignored, stats.failed, stats.abandoned
        );
        Ok(())
    })
}


/// Fault injection for tests (as `VEGA_FAULT_UPLOAD_PAUSE_MS`).
fn fault_ms(var: &str) -> Option<u64> {
    std::env::var(var).ok().and_then(|v| v.trim().parse().ok())
}
