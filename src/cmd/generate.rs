//! `vega generate`: the whole pipeline in one process, on all cores, into MCAP shards + `job.json`.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use vega_proto::spec::{DEFAULT_JOB_TOML, JobSpec};
use vega_worker::pipeline::{ShardProgress, StageClock};

#[derive(clap::Args)]
pub struct GenerateArgs {
    /// Frame source (overrides the config's `source`): `synthetic[:SEED]`, `rgbd:MANIFEST.toml`.
    #[arg(long)]
    source: Option<String>,
    /// Number of frames, starting at the config's `frame_start` (overrides `frame_end`).
    #[arg(long)]
    frames: Option<u64>,
    /// Job seed (overrides the config's `seed`).
    #[arg(long)]
    seed: Option<u64>,
    /// Frames per shard (overrides the config's `frames_per_shard`).
    #[arg(long)]
    frames_per_shard: Option<u32>,
    /// Output directory for `shard-NNNNN.mcap` and `job.json`.
    #[arg(long, required_unless_present = "print_default_config")]
    out: Option<PathBuf>,
    /// TOML job spec (see `--print-default-config`).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Print the documented default job spec and exit.
    #[arg(long)]
    print_default_config: bool,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

/// Reads `--config` (or the default) and applies the command-line overrides.
pub fn job_spec(
    config: Option<&std::path::Path>,
    source: Option<String>,
    frames: Option<u64>,
    seed: Option<u64>,
    frames_per_shard: Option<u32>,
) -> anyhow::Result<JobSpec> {
    let mut spec = match config {
        Some(path) => JobSpec::from_toml_str(
            &std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?,
        )
        .with_context(|| format!("in {}", path.display()))?,
        None => JobSpec::default(),
    };
    if let Some(s) = source {
        spec.source = s;
    }
    if let Some(n) = frames {
        spec.frame_end = spec.frame_start + n;
    }
    if let Some(s) = seed {
        spec.seed = s;
    }
    if let Some(f) = frames_per_shard {
        spec.frames_per_shard = f;
    }
    spec.validate()?;
    Ok(spec)
}

pub fn run(args: GenerateArgs) -> anyhow::Result<()> {
    if args.print_default_config {
        print!("{DEFAULT_JOB_TOML}");
        return Ok(());
    }
    let out = args.out.clone().expect("clap requires --out");
    let spec = job_spec(args.config.as_deref(), args.source, args.frames, args.seed, args.frames_per_shard)?;
    vega_worker::pipeline::check_source(&spec)?;
    let source = vega_worker::pipeline::open_source(&spec)?;
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(args.threads.unwrap_or(0)).build()?;

    let total = spec.n_frames();
    let bar = if args.quiet { ProgressBar::hidden() } else { ProgressBar::new(total) };
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} frames  {per_sec}  ETA {eta}  {msg}",
        )
        .unwrap(),
    );
    bar.enable_steady_tick(Duration::from_millis(200));
    let clock = StageClock::default();
    let cancel = AtomicBool::new(false);
    let done_before = AtomicU64::new(0);
    let rejects_before = AtomicU64::new(0);
    let started = Instant::now();
    let mut shards = Vec::new();
    let mut rejects_by_reason: BTreeMap<String, u64> = BTreeMap::new();
    let (mut n_frames, mut n_rejects, mut bytes) = (0u64, 0u64, 0u64);
    for shard in spec.plan_shards() {
        let progress = |p: ShardProgress| {
            bar.set_position(done_before.load(Ordering::Relaxed) + p.frames_done);
            bar.set_message(format!("rejects {}", rejects_before.load(Ordering::Relaxed) + p.rejects));
        };
        let output = pool
            .install(|| {
                vega_worker::pipeline::run_shard_with(&spec, source.as_ref(), &shard, &out, &progress, &cancel, &clock)
            })
            .with_context(|| format!("shard {} (frames {}..{})", shard.index, shard.frame_start, shard.frame_end))?;
        done_before.fetch_add(shard.n_frames(), Ordering::Relaxed);
        rejects_before.fetch_add(output.n_rejects, Ordering::Relaxed);
        n_frames += output.n_frames;
        n_rejects += output.n_rejects;
        bytes += output.bytes;
        for (k, v) in &output.rejects_by_reason {
            *rejects_by_reason.entry(k.clone()).or_insert(0) += v;
        }
        shards.push(serde_json::json!({
            "index": shard.index,
            "file": shard.file_name(),
            "frame_start": shard.frame_start,
            "frame_end": shard.frame_end,
            "frames": output.n_frames,
            "rejects": output.n_rejects,
            "bytes": output.bytes,
            "blake3": output.digest_hex,
        }));
    }
    bar.finish_and_clear();
    let elapsed = started.elapsed().as_secs_f64();
    let goals = clock.goals_planned.load(Ordering::Relaxed);
    let summary = serde_json::json!({
        "spec": spec,
        "frames_requested": total,
        "frames_written": n_frames,
        "frames_rejected": n_rejects,
        "rejects_by_reason": rejects_by_reason,
        "goals_planned": goals,
        "shards": shards,
        "bytes": bytes,
        "bytes_per_frame": if n_frames > 0 { bytes / n_frames } else { 0 },
        "elapsed_s": elapsed,
        "frames_per_s": total as f64 / elapsed,
        "threads": pool.current_num_threads(),
        "stage_seconds": clock.snapshot(),
    });
    let job_path = out.join("job.json");
    std::fs::write(&job_path, serde_json::to_string_pretty(&summary)? + "\n")
        .with_context(|| format!("writing {}", job_path.display()))?;
    if !args.quiet {
        eprintln!(
            "{total} frames ({n_frames} written, {n_rejects} rejected, {goals} goals) in {elapsed:.1} s = {:.2} frames/s; {} shards, {:.0} KB/frame -> {}",
            total as f64 / elapsed,
            spec.plan_shards().len(),
            if n_frames > 0 { bytes as f64 / n_frames as f64 / 1024.0 } else { 0.0 },
            out.display()
        );
    }
    Ok(())
}
