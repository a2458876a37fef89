//! `vega inspect`: per frame of a shard (or a directory of shards), its status and what it holds.

use std::path::PathBuf;

use anyhow::Context;
use vega_shard::{Bench, FrameRecord, GoalKindRecord, RejectRecord};

#[derive(clap::Args)]
pub struct InspectArgs {
    /// A shard file or a directory of `shard-*.mcap`.
    path: PathBuf,
    /// Only this frame.
    #[arg(long)]
    frame: Option<u64>,
    /// One JSON document instead of text.
    #[arg(long)]
    json: bool,
}

fn frame_json(f: &FrameRecord) -> serde_json::Value {
    let (min, max) =
        f.esdf.data.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    serde_json::json!({
        "frame_id": f.frame_id,
        "status": "ok",
        "timestamp_ns": f.timestamp_ns,
        "image": [f.width, f.height],
        "plane_normal_camera": f.plane.normal,
        "camera_height_m": f.leveling.camera_height,
        "pitch_deg": f.leveling.pitch.to_degrees(),
        "roll_deg": f.leveling.roll.to_degrees(),
        "inlier_ratio": f.plane.inlier_ratio,
        "cells": {"free": f.counts.free, "occupied": f.counts.occupied, "unknown": f.counts.unknown},
        "esdf_range_m": [min, max],
        "goals": f.goals.iter().zip(&f.trajectories).map(|(g, t)| serde_json::json!({
            "index": g.index,
            "kind": match g.kind { GoalKindRecord::Object => "object", GoalKindRecord::FreeSpace => "free_space" },
            "modalities": g.modalities().iter().map(|m| m.as_str()).collect::<Vec<_>>(),
            "label": g.label,
            "box": g.bbox,
            "waypoint": g.waypoint,
            "reached": t.reached,
            "collision_free": t.collision_free,
            "min_clearance": t.min_clearance,
            "cost": t.cost,
            "final_dist": t.final_dist,
        })).collect::<Vec<_>>(),
        "dropped_goals": f.dropped.iter().map(|d| serde_json::json!({
            "label": d.label, "box": d.bbox, "code": d.code, "reason": d.message,
        })).collect::<Vec<_>>(),
    })
}

fn reject_json(r: &RejectRecord) -> serde_json::Value {
    serde_json::json!({
        "frame_id": r.frame_id, "status": "rejected", "stage": r.stage, "code": r.code, "reason": r.message,
    })
}

pub fn run(args: InspectArgs) -> anyhow::Result<()> {
    let bench = Bench::open(&args.path).with_context(|| format!("opening {}", args.path.display()))?;
    let mut entries: Vec<(u64, serde_json::Value)> = Vec::new();
    let mut shards = Vec::new();
    for shard in bench.shards() {
        let meta = shard.meta();
        shards.push(serde_json::json!({
            "path": shard.path(),
            "shard_index": meta.shard_index,
            "frames": [meta.frame_start, meta.frame_end],
            "accepted": shard.n_frames(),
            "rejected": shard.n_rejects(),
            "bytes": shard.bytes(),
            "seed": meta.seed,
            "source": meta.source,
            "software": meta.software_version,
        }));
        for id in shard.frame_ids() {
            if args.frame.is_some_and(|f| f != id) {
                continue;
            }
            let f = shard.read_frame(id)?.with_context(|| format!("frame {id} listed but unreadable"))?;
            entries.push((id, frame_json(&f)));
        }
        for r in shard.rejects()? {
            if args.frame.is_some_and(|f| f != r.frame_id) {
                continue;
            }
            entries.push((r.frame_id, reject_json(&r)));
        }
    }
    entries.sort_by_key(|(id, _)| *id);
    if let Some(f) = args.frame
        && entries.is_empty()
    {
        anyhow::bail!("frame {f} is not in {}", args.path.display());
    }
    if args.json {
        let doc = serde_json::json!({
            "shards": shards,
            "frames": entries.into_iter().map(|(_, v)| v).collect::<Vec<_>>(),
        });
        outln!("{}", serde_json::to_string_pretty(&doc)?);
        return Ok(());
    }
    for s in &shards {
        outln!(
            "{}: shard {} frames {}..{} ({} accepted, {} rejected, {} bytes, seed {}, {})",
            s["path"].as_str().unwrap_or("?"),
            s["shard_index"],
            s["frames"][0],
            s["frames"][1],
            s["accepted"],
            s["rejected"],
            s["bytes"],
            s["seed"],
            s["source"].as_str().unwrap_or("")
        );
    }
    for (id, v) in entries {
        if v["status"] == "rejected" {
            outln!("frame {id}: REJECTED at {}: {}", v["stage"].as_str().unwrap_or(""), v["reason"].as_str().unwrap_or(""));
            continue;
        }
        let n = &v["plane_normal_camera"];
        outln!(
            "frame {id}: plane n=({:.3}, {:.3}, {:.3}) camera height {:.3} m, pitch {:.1}°, roll {:.1}°; cells free {} occupied {} unknown {}",
            n[0].as_f64().unwrap_or(0.0),
            n[1].as_f64().unwrap_or(0.0),
            n[2].as_f64().unwrap_or(0.0),
            v["camera_height_m"].as_f64().unwrap_or(0.0),
            v["pitch_deg"].as_f64().unwrap_or(0.0),
            v["roll_deg"].as_f64().unwrap_or(0.0),
            v["cells"]["free"],
            v["cells"]["occupied"],
            v["cells"]["unknown"]
        );
        for g in v["goals"].as_array().into_iter().flatten() {
            outln!(
                "  goal {:>2} {:<10} {:<14} wp ({:6.2}, {:6.2})  reached {:5}  collision-free {:5}  min clearance {:6.3}  cost {:9.3}",
                g["index"],
                g["kind"].as_str().unwrap_or(""),
                g["label"].as_str().unwrap_or("-"),
                g["waypoint"][0].as_f64().unwrap_or(0.0),
                g["waypoint"][1].as_f64().unwrap_or(0.0),
                g["reached"],
                g["collision_free"],
                g["min_clearance"].as_f64().unwrap_or(0.0),
                g["cost"].as_f64().unwrap_or(0.0)
            );
        }
        for d in v["dropped_goals"].as_array().into_iter().flatten() {
            outln!("  dropped {:<14} {}", d["label"].as_str().unwrap_or(""), d["reason"].as_str().unwrap_or(""));
        }
    }
    Ok(())
}
