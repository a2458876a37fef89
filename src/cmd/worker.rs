//! `vega worker`: the lease loop around the single-host pipeline (see `vega_worker::lease`).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::Context;
use vega_coordinator::net::DEFAULT_ENDPOINT;
use vega_coordinator::protocol::DEFAULT_CLUSTER;
use vega_proto::spec::{JobSpec, ShardPlan};
use vega_worker::lease::{self, LeaseConfig, RunError, RunOutput, RunProgress, ShardRunner};

use super::cluster::{runtime, stop_signal};


#[derive(clap::Args, Debug)]
pub struct WorkerArgs {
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
    /// Exit after this many seconds without work.
    #[arg(long)]
    pub exit_when_idle: Option<f64>,
}

/// The real pipeline behind the lease loop.
pub struct PipelineRunner;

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
        match vega_worker::pipeline::run_shard(spec, shard, out_dir, &p, cancel) {
            Ok(o) => Ok(RunOutput {
                path: o.path,
                digest_hex: o.digest_hex,
                bytes: o.bytes,
                n_frames: o.n_frames,
                n_rejects: o.n_rejects,
                rejects_by_reason: o.rejects_by_reason,
            }),
            Err(vega_worker::WorkerError::Cancelled) => Err(RunError::Cancelled),
            Err(e) => Err(RunError::Failed(e.to_string())),
        }
    }
}

pub fn run_worker(args: WorkerArgs) -> anyhow::Result<()> {
    if let Some(n) = args.threads {
        rayon::ThreadPoolBuilder::new().num_threads(n).build_global().context("configuring worker threads")?;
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
        let stats = lease::run_lease_loop(cfg, Arc::new(PipelineRunner), rx).await?;
        eprintln!(
            "vega worker {id}: stopped after {} lease(s): {} accepted, {} duplicate, {} ignored, {} failed, {} abandoned",
            stats.leases, stats.accepted, stats.duplicates, stats.ignored, stats.failed, stats.abandoned
        );
        Ok(())
    })
}

