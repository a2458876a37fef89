//! `vega render`: one frame of a bench as the paper's Fig. 3, written as a PNG.

use std::path::PathBuf;

use anyhow::Context;
use vega_goals::GoalKind;
use vega_shard::{Bench, GoalKindRecord};

use crate::render::{RenderGoal, RenderInput, render_figure};

#[derive(clap::Args)]
pub struct RenderArgs {
    /// A shard file or a directory of shards.
    path: PathBuf,
    /// Frame id.
    #[arg(long)]
    frame: u64,
    /// Output PNG.
    #[arg(short = 'o', long = "out")]
    out: PathBuf,
}

pub fn run(args: RenderArgs) -> anyhow::Result<()> {
    let bench = Bench::open(&args.path).with_context(|| format!("opening {}", args.path.display()))?;
    let frame = bench
        .read_frame(args.frame)?
        .with_context(|| format!("frame {} is not an accepted frame of {}", args.frame, args.path.display()))?;
    let rgb = frame.decode_rgb()?;
    let goals: Vec<RenderGoal> = frame
        .goals
        .iter()
        .zip(&frame.trajectories)
        .map(|(g, t)| RenderGoal {
            index: g.index,
            kind: match g.kind {
                GoalKindRecord::Object => GoalKind::Object,
                GoalKindRecord::FreeSpace => GoalKind::FreeSpace,
            },
            label: g.label.as_deref(),
            bbox: g.bbox,
            waypoint: g.waypoint,
            path: &t.path_100hz,
            reached: t.reached,
            collision: !t.collision_free,
        })
        .collect();
    let dropped: Vec<(&str, [f32; 4])> = frame.dropped.iter().map(|d| (d.label.as_str(), d.bbox)).collect();
    let title = format!("frame {}", frame.frame_id);
    let image = render_figure(&RenderInput {
        rgb: &rgb,
        width: frame.width,
        height: frame.height,
        classes: &frame.classes,
        esdf: &frame.esdf,
        goals: &goals,
        dropped: &dropped,
        title: Some(&title),
    });
    image.save(&args.out).with_context(|| format!("writing {}", args.out.display()))?;
    eprintln!("wrote {} ({}×{})", args.out.display(), image.width(), image.height());
    Ok(())
}
