//! `vega eval`: the paper's Table 2 columns for a policy's trajectories (or a baseline).

use std::path::PathBuf;

use anyhow::{Context, bail};
use vega_shard::{Bench, StraightParams};

#[derive(clap::Args)]
pub struct EvalArgs {
    /// A shard file or a directory of shards.
    #[arg(long)]
    bench: PathBuf,
    /// Predictions, JSON Lines: {"frame_id": F, "goal_index": G, "modality": "wp"|"text"|"box", "points": [[x, y], ...]}
    /// in the robot frame (metres, the start first).
    #[arg(long, conflicts_with = "baseline")]
    predictions: Option<PathBuf>,
    /// A built-in baseline instead of predictions: `straight` (constant 1 m/s straight line to the goal) or
    /// `reference` (the shard's own MPPI trajectories).
    #[arg(long)]
    baseline: Option<String>,
    #[arg(long)]
    json: bool,
}

pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    let bench = Bench::open(&args.bench).with_context(|| format!("opening {}", args.bench.display()))?;
    let predictions = match (&args.predictions, args.baseline.as_deref()) {
        (Some(path), None) => vega_shard::read_predictions_jsonl(path)?,
        (None, Some("straight")) => vega_shard::baseline_straight(&bench, &StraightParams::default())?,
        (None, Some("reference")) => vega_shard::baseline_reference(&bench)?,
        (None, Some(other)) => bail!("unknown baseline `{other}` (expected `straight` or `reference`)"),
        (None, None) => bail!("give --predictions FILE or --baseline straight|reference"),
        (Some(_), Some(_)) => unreachable!("clap rejects both"),
    };
    let report = vega_shard::evaluate::evaluate(&bench, &predictions)?;
    if args.json {
        outln!("{}", serde_json::to_string(&report.to_json())?);
    } else {
        print!("{}", report.to_table());
        for e in report.errors.iter().take(10) {
            eprintln!("not scored (prediction {}): {}", e.position, e.message);
        }
    }
    Ok(())
}
