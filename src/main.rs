//! `vega`: the one command-line tool of VEGA-Bench generation (see `README.md` and `ARCHITECTURE.md`).

/// `println!` that ends the process quietly when stdout is closed (`vega inspect | head`).
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        if let Err(e) = writeln!(std::io::stdout().lock(), $($arg)*) {
            if e.kind() == std::io::ErrorKind::BrokenPipe {
                std::process::exit(0);
            }
            eprintln!("error: writing to stdout: {e}");
            std::process::exit(1);
        }
    }};
}

mod cmd;
mod npy;
mod reference_map;
mod render;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "vega", version, about = "VEGA-Bench: egocentric frames -> ESDF -> goals -> MPPI trajectories -> MCAP shards")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the whole pipeline in this process and write MCAP shards.
    Generate(cmd::generate::GenerateArgs),
    /// Show what the geometry saw in one frame of a source.
    Frame(cmd::frame::FrameArgs),
    /// Plan one goal with the paper's MPPI on an ESDF (.npy, esdf[ix, iy]).
    Plan(cmd::plan::PlanArgs),
    /// List a shard's (or a directory's) frames, goals and trajectories.
    Inspect(cmd::inspect::InspectArgs),
    /// Score a policy's trajectories (or a baseline) against a bench's geometry.
    Eval(cmd::eval::EvalArgs),
    /// Draw one frame as the paper's Fig. 3 (RGB + boxes, BEV, ESDF + trajectories) into a PNG.
    Render(cmd::render::RenderArgs),
    /// Benchmarks: `geometry`, `mppi`, `handoff`, `cluster`.
    Bench(cmd::bench::BenchArgs),
    /// The embedded default: a coordinator and N workers on loopback, one job, shards pulled into DIR.
    Up(cmd::cluster::UpArgs),
    /// Submit a job spec (TOML) to a coordinator; prints the job id.
    Submit(cmd::cluster::SubmitArgs),
    /// Per-job and per-shard progress of a coordinator's jobs.
    Status(cmd::cluster::StatusArgs),
    /// Fetch a job's finished shards (verifying digests, skipping what is there, resuming).
    Pull(cmd::cluster::PullArgs),
    /// Cancel a job.
    Cancel(cmd::cluster::CancelArgs),
    /// Run a coordinator (durable job state, leases, shard store), optionally as the Zenoh router.
    Coordinator(cmd::cluster::CoordinatorArgs),
    /// Run a worker: lease shards from a coordinator, compute them, upload them.
    Worker(cmd::worker::WorkerArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Generate(a) => cmd::generate::run(a),
        Command::Frame(a) => cmd::frame::run(a),
        Command::Plan(a) => cmd::plan::run(a),
        Command::Inspect(a) => cmd::inspect::run(a),
        Command::Eval(a) => cmd::eval::run(a),
        Command::Render(a) => cmd::render::run(a),
        Command::Bench(a) => cmd::bench::run(a),
        Command::Up(a) => cmd::cluster::run_up(a),
        Command::Submit(a) => cmd::cluster::run_submit(a),
        Command::Status(a) => cmd::cluster::run_status(a),
        Command::Pull(a) => cmd::cluster::run_pull(a),
        Command::Cancel(a) => cmd::cluster::run_cancel(a),
        Command::Coordinator(a) => cmd::cluster::run_coordinator(a),
        Command::Worker(a) => cmd::worker::run_worker(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
