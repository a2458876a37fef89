//! Real-input sources through the binary: `video:` (RGB only), and the `python:` model source over a video,
//! with the stand-in model `python/tests/adapters/synthetic_floor.py` (a flat floor 1.2 m below a camera
//! pitched down 20°, one box).

#![cfg(all(feature = "video", feature = "python-source"))]

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::cli::{run_ok, scratch, vega};

fn adapters() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("python/tests/adapters")
}

/// Ten 160×120 pictures at 10 fps, each a different grey.
fn clip(dir: &Path) -> PathBuf {
    let (w, h) = (160u32, 120u32);
    let pictures: Vec<Vec<u8>> = (0..10u8).map(|k| vec![20 + 20 * k; (w * h * 3) as usize]).collect();
    let frames: Vec<(i64, &[u8])> = pictures.iter().enumerate().map(|(k, p)| (k as i64 * 100, p.as_slice())).collect();
    let path = dir.join("clip.mp4");
    vega_perception::write_video(&path, w, h, 1000, &frames, &Default::default()).unwrap();
    path
}

fn frame_json(source: &str, frame: u64) -> Command {
    let mut cmd = vega();
    cmd.args(["frame", "--source", source, "--frame", &frame.to_string(), "--json"]).env("PYTHONPATH", adapters());
    cmd
}

fn fails_with(cmd: &mut Command, needles: &[&str]) {
    let out = cmd.output().expect("spawning vega");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{cmd:?}: expected a clean failure, got {}: {stderr}", out.status);
    assert!(!stderr.contains("panicked"), "{stderr}");
    for n in needles {
        assert!(stderr.contains(n), "{cmd:?}: stderr lacks {n:?}: {stderr}");
    }
}

#[test]
fn a_python_model_over_a_video_finds_the_floor() {
    let dir = scratch("sources-python-video");
    let clip = clip(&dir);
    let source = format!("python:synthetic_floor:floor@video:{}@5", clip.display());
    for frame in [0u64, 4] {
        let out = run_ok(&mut frame_json(&source, frame));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(v["status"], "ok", "{v}");
        assert_eq!(v["frame_id"], frame);
        assert_eq!((v["width"].as_u64(), v["height"].as_u64()), (Some(160), Some(120)));
        let height = v["camera_height_m"].as_f64().unwrap();
        let pitch = v["pitch_deg"].as_f64().unwrap();
        assert!((height - 1.2).abs() < 0.02, "camera height {height} (the stand-in's floor is 1.2 m below)");
        assert!((pitch.abs() - 20.0).abs() < 0.5, "pitch {pitch}° (the stand-in pitches 20° down)");
        assert!(v["inlier_ratio"].as_f64().unwrap() > 0.95, "{v}");
        assert_eq!(v["detections"], 1);
    }
    // The video lasts 1 s: at 5 fps it has 5 frames.
    fails_with(&mut frame_json(&source, 5), &["frame 5", "out of range"]);
}

#[test]
fn a_bare_video_is_refused_with_the_reason_and_the_remedy() {
    let dir = scratch("sources-bare-video");
    let clip = clip(&dir);
    fails_with(&mut frame_json(&format!("video:{}", clip.display()), 0), &["frame 0", "RGB only", "python:"]);
    fails_with(&mut frame_json(&format!("video:{}", dir.join("missing.mp4").display()), 0), &["missing.mp4"]);
}

#[test]
fn python_exceptions_and_import_errors_reach_the_user() {
    let dir = scratch("sources-python-errors");
    let clip = clip(&dir);
    fails_with(
        &mut frame_json(&format!("python:synthetic_floor:raises@video:{}", clip.display()), 2),
        &["frame 2", "Traceback", "ValueError: model exploded on purpose"],
    );
    fails_with(
        &mut frame_json(&format!("python:synthetic_floor:wrong_shape@video:{}", clip.display()), 0),
        &["\"points\"", "(H, W, 3)"],
    );
    fails_with(&mut frame_json(&format!("python:not_installed_anywhere:f@video:{}", clip.display()), 0), &["not_installed_anywhere", "ModuleNotFoundError"]);
}
