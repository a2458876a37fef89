//! `vega frame`: what the geometry saw in one frame of a source.

use anyhow::Context;
use vega_proto::spec::JobSpec;
use vega_worker::convert::KernelParams;

#[derive(clap::Args)]
pub struct FrameArgs {
    /// `synthetic[:SEED[:WxH]]`, `rgbd:MANIFEST.toml`, `precomputed:DIR`, `video:PATH[@FPS]` (RGB only) or
    /// `python:MODULE:FUNCTION@SOURCE` (a model over another source, e.g. `…@video:clip.mp4@5`).
    #[arg(long, default_value = "synthetic")]
    source: String,
    /// Frame id within the source.
    #[arg(long, default_value_t = 0)]
    frame: u64,
    /// Job spec whose `[geometry]` section to use (default: the documented defaults).
    #[arg(long)]
    config: Option<std::path::PathBuf>,
    /// Job seed (RANSAC subsample).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long)]
    json: bool,
}

pub fn run(args: FrameArgs) -> anyhow::Result<()> {
    let mut spec = match &args.config {
        Some(path) => JobSpec::from_toml_str(
            &std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?,
        )?,
        None => JobSpec::default(),
    };
    spec.source = args.source.clone();
    spec.seed = args.seed;
    let params = KernelParams::from_spec(&spec)?;
    let source = vega_worker::pipeline::open_source(&spec)?;
    let frame = source.frame(args.frame).with_context(|| format!("reading frame {}", args.frame))?;
    let pm = frame.point_map();
    let mut scratch = vega_geometry::GeometryScratch::default();
    let seed = vega_worker::pipeline::frame_seed(spec.seed, frame.id);
    let out = match vega_geometry::process_frame(&pm, &params.geometry, seed, &mut scratch) {
        Ok(g) => {
            let (min, max) = g.esdf.data.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
            serde_json::json!({
                "frame_id": frame.id,
                "source": spec.source,
                "status": "ok",
                "width": frame.width,
                "height": frame.height,
                "valid_points": g.n_valid,
                "plane_normal_camera": g.plane.normal,
                "plane_offset": g.plane.offset,
                "camera_height_m": g.leveling.camera_height,
                "pitch_deg": g.leveling.pitch.to_degrees(),
                "roll_deg": g.leveling.roll.to_degrees(),
                "inlier_ratio": g.plane.inlier_ratio,
                "rms_residual_m": g.plane.rms_residual,
                "obstacle_points": g.n_obstacle_points,
                "cells": {"free": g.counts.free, "occupied": g.counts.occupied, "unknown": g.counts.unknown},
                "esdf_min_m": min,
                "esdf_max_m": max,
                "detections": frame.detections.len(),
            })
        }
        Err(reason) => serde_json::json!({
            "frame_id": frame.id,
            "source": spec.source,
            "status": "rejected",
            "code": reason.code(),
            "reason": reason.to_string(),
        }),
    };
    if args.json {
        outln!("{}", serde_json::to_string(&out)?);
    } else {
        outln!("{}", serde_json::to_string_pretty(&out)?);
    }
    Ok(())
}
