//! The single-host pipeline end to end through the `vega` binary: generate, inspect, eval, render, frame.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

pub fn vega() -> Command {
    Command::new(env!("CARGO_BIN_EXE_vega"))
}

/// A fresh, empty scratch directory for one test.
pub fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("vega-tests").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

pub fn run_ok(cmd: &mut Command) -> Output {
    let out = cmd.output().expect("spawning vega");
    assert!(
        out.status.success(),
        "{:?} failed ({}):\nstdout: {}\nstderr: {}",
        cmd,
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Fails clearly (exit code 1, an `error:` line naming `needle`) without a panic.
fn run_fails_cleanly(cmd: &mut Command, needle: &str) -> String {
    let out = cmd.output().expect("spawning vega");
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(1), "{cmd:?}: expected a clean failure, got {}: {stderr}", out.status);
    assert!(!stderr.contains("panicked"), "{cmd:?} panicked: {stderr}");
    assert!(stderr.contains(needle), "{cmd:?}: stderr does not mention {needle:?}: {stderr}");
    stderr
}

pub fn shard_files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.file_name().unwrap().to_string_lossy().starts_with("shard-"))
        .collect();
    v.sort();
    v
}

/// The shared `../shared` folder, or `None` (skip) when absent outside CI.
fn shared() -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared");
    if dir.join("data/rgbd").is_dir() {
        return Some(dir);
    }
    assert_ne!(std::env::var("CI").as_deref(), Ok("true"), "../shared is absent under CI=true");
    eprintln!("skipping: ../shared is absent");
    None
}

fn generate(out: &Path, frames: u64, per_shard: u32, seed: u64, threads: usize) -> serde_json::Value {
    run_ok(vega().args(["generate", "--quiet", "--source", "synthetic"]).args([
        "--frames",
        &frames.to_string(),
        "--frames-per-shard",
        &per_shard.to_string(),
        "--seed",
        &seed.to_string(),
        "--threads",
        &threads.to_string(),
        "--out",
        out.to_str().unwrap(),
    ]));
    serde_json::from_str(&std::fs::read_to_string(out.join("job.json")).unwrap()).unwrap()
}

/// A small synthetic bench shared by the read-only tests (generated once per test binary).
pub fn small_bench() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = scratch("small-bench");
        generate(&dir, 6, 3, 11, 2);
        dir
    })
}

#[test]
fn default_config_prints_and_parses() {
    let out = run_ok(vega().args(["generate", "--print-default-config"]));
    let text = String::from_utf8(out.stdout).unwrap();
    let spec = vega_proto::spec::JobSpec::from_toml_str(&text).unwrap();
    assert_eq!(spec, vega_proto::spec::JobSpec::default());
}

#[test]
fn generate_is_byte_identical_across_runs_and_thread_counts() {
    let a = scratch("det-a");
    let b = scratch("det-b");
    let c = scratch("det-c");
    let ja = generate(&a, 5, 2, 3, 1);
    let jb = generate(&b, 5, 2, 3, 2);
    let jc = generate(&c, 5, 2, 3, 2);
    let (fa, fb, fc) = (shard_files(&a), shard_files(&b), shard_files(&c));
    assert_eq!(fa.len(), 3, "5 frames at 2 per shard make 3 shards");
    for ((x, y), z) in fa.iter().zip(&fb).zip(&fc) {
        let (bx, by, bz) = (std::fs::read(x).unwrap(), std::fs::read(y).unwrap(), std::fs::read(z).unwrap());
        assert!(bx == by, "{} differs between 1 and 2 threads", x.display());
        assert!(by == bz, "{} differs between two runs", y.display());
    }
    let digests = |j: &serde_json::Value| -> Vec<String> {
        j["shards"].as_array().unwrap().iter().map(|s| s["blake3"].as_str().unwrap().to_string()).collect()
    };
    assert_eq!(digests(&ja), digests(&jb));
    assert_eq!(digests(&jb), digests(&jc));
    // Counts add up: every frame is written or rejected.
    let written = ja["frames_written"].as_u64().unwrap();
    let rejected = ja["frames_rejected"].as_u64().unwrap();
    assert_eq!(written + rejected, 5);
    assert!(written >= 4, "synthetic frames should nearly all be accepted: {ja}");
}

#[test]
fn bad_frames_are_rejected_with_their_reason_and_the_job_goes_on() {
    let Some(shared) = shared() else { return };
    let dir = scratch("rejects");
    // A zero depth image (no valid point) and a frame whose depth file is missing, around a real frame.
    let zero = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::new(640, 480);
    zero.save(dir.join("zero.png")).unwrap();
    let tum = shared.join("data/rgbd/tum_office");
    let manifest = format!(
        r#"name = "rejects"
[intrinsics]
fx = 525.0
fy = 525.0
cx = 319.5
cy = 239.5
width = 640
height = 480
[depth]
encoding = "scale"
divisor = 5000.0
[[frames]]
color = "{c}"
depth = "{d}"
[[frames]]
color = "{c}"
depth = "{z}"
[[frames]]
color = "{c}"
depth = "{m}"
"#,
        c = tum.join("color.png").display(),
        d = tum.join("depth.png").display(),
        z = dir.join("zero.png").display(),
        m = dir.join("missing.png").display(),
    );
    std::fs::write(dir.join("manifest.toml"), manifest).unwrap();
    let out = dir.join("out");
    run_ok(vega().args(["generate", "--quiet", "--frames", "3", "--out"]).arg(&out).arg("--source").arg(format!(
        "rgbd:{}",
        dir.join("manifest.toml").display()
    )));
    let job: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("job.json")).unwrap()).unwrap();
    assert_eq!(job["frames_written"].as_u64().unwrap() + job["frames_rejected"].as_u64().unwrap(), 3, "{job}");
    assert_eq!(job["frames_written"], 1, "{job}");
    let reasons = job["rejects_by_reason"].as_object().unwrap();
    assert_eq!(reasons.get("too_few_valid_points").and_then(|v| v.as_u64()), Some(1), "{job}");
    assert_eq!(reasons.get("source_error").and_then(|v| v.as_u64()), Some(1), "{job}");
    // The rejects are in the shard, with reasons naming the frame.
    let inspect = run_ok(vega().args(["inspect", "--json"]).arg(&out));
    let doc: serde_json::Value = serde_json::from_slice(&inspect.stdout).unwrap();
    let frames = doc["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 3);
    assert_eq!(frames[0]["status"], "ok");
    assert_eq!(frames[1]["status"], "rejected");
    assert_eq!(frames[1]["code"], "too_few_valid_points");
    assert!(frames[2]["reason"].as_str().unwrap().contains("frame 2"), "{}", frames[2]);
}

#[test]
fn truncated_and_corrupt_shards_give_clear_errors() {
    let bench = small_bench();
    let shard = &shard_files(bench)[0];
    let bytes = std::fs::read(shard).unwrap();
    let dir = scratch("corrupt");
    for (name, data) in [
        ("truncated", bytes[..bytes.len() / 2].to_vec()),
        ("short", bytes[..100.min(bytes.len())].to_vec()),
        ("flipped", {
            let mut b = bytes.clone();
            let at = b.len() / 3;
            b[at] ^= 0xff;
            b
        }),
    ] {
        let sub = dir.join(name);
        std::fs::create_dir_all(&sub).unwrap();
        let path = sub.join("shard-00000.mcap");
        std::fs::write(&path, &data).unwrap();
        // inspect must read every frame, so the flipped byte is found wherever it is.
        run_fails_cleanly(vega().arg("inspect").arg(&path), "shard-00000.mcap");
        run_fails_cleanly(vega().args(["eval", "--baseline", "reference", "--bench"]).arg(&sub), "shard-00000.mcap");
    }
}

#[test]
fn stock_python_mcap_decodes_every_channel() {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("workers/shard/tests/python/read_shard.py");
    let probe = Command::new("python3").args(["-c", "import mcap, mcap_protobuf"]).status();
    if !probe.is_ok_and(|s| s.success()) {
        assert_ne!(std::env::var("CI").as_deref(), Ok("true"), "python mcap packages missing under CI=true");
        eprintln!("skipping: python3 with mcap + mcap-protobuf-support is not installed");
        return;
    }
    let shard = &shard_files(small_bench())[0];
    run_ok(Command::new("python3").arg(&script).arg(shard));
}

#[test]
fn inspect_lists_goals_and_trajectories() {
    let out = run_ok(vega().args(["inspect", "--json"]).arg(small_bench()));
    let doc: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let frames = doc["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 6);
    let ok: Vec<_> = frames.iter().filter(|f| f["status"] == "ok").collect();
    assert!(!ok.is_empty());
    let n_goals: usize = ok.iter().map(|f| f["goals"].as_array().unwrap().len()).sum();
    assert!(n_goals >= 5 * ok.len(), "expected many goals per frame, got {n_goals} over {} frames", ok.len());
    for f in &ok {
        let h = f["camera_height_m"].as_f64().unwrap();
        assert!((0.25..=1.9).contains(&h), "camera height {h}");
        for g in f["goals"].as_array().unwrap() {
            assert_eq!(g["collision_free"], true, "stored reference trajectories are collision-free: {g}");
        }
    }
    // Text output works too.
    let text = run_ok(vega().arg("inspect").arg(small_bench()));
    assert!(String::from_utf8_lossy(&text.stdout).contains("goal"));
}

#[test]
fn eval_reference_has_no_collisions_and_straight_line_collides() {
    let reference = run_ok(vega().args(["eval", "--baseline", "reference", "--json", "--bench"]).arg(small_bench()));
    let r: serde_json::Value = serde_json::from_slice(&reference.stdout).unwrap();
    assert_eq!(r["overall"]["collision_rate"].as_f64(), Some(0.0), "{r}");
    assert!(r["overall"]["n"].as_u64().unwrap() > 0);
    assert!(r["per_modality"]["wp"]["n"].as_u64().unwrap() > 0, "{r}");
    let straight = run_ok(vega().args(["eval", "--baseline", "straight", "--json", "--bench"]).arg(small_bench()));
    let s: serde_json::Value = serde_json::from_slice(&straight.stdout).unwrap();
    assert!(s["overall"]["collision_rate"].as_f64().unwrap() > 0.0, "cluttered scenes must defeat a straight line: {s}");
    // A predictions file round trip: the reference written as JSONL scores exactly like the baseline.
    let dir = scratch("eval-file");
    let bench = vega_shard::Bench::open(small_bench()).unwrap();
    let preds = vega_shard::baseline_reference(&bench).unwrap();
    let file = dir.join("preds.jsonl");
    vega_shard::write_predictions_jsonl(&file, &preds).unwrap();
    let from_file = run_ok(vega().args(["eval", "--json", "--predictions"]).arg(&file).arg("--bench").arg(small_bench()));
    let f: serde_json::Value = serde_json::from_slice(&from_file.stdout).unwrap();
    assert_eq!(f, r);
    // Table output names the paper's columns.
    let table = run_ok(vega().args(["eval", "--baseline", "straight", "--bench"]).arg(small_bench()));
    let t = String::from_utf8_lossy(&table.stdout);
    assert!(t.contains("progress") && t.contains("collision") && t.contains("clearance"), "{t}");
}

#[test]
fn render_writes_a_figure() {
    let dir = scratch("render");
    let bench = vega_shard::Bench::open(small_bench()).unwrap();
    let id = bench.frame_ids()[0];
    let png = dir.join("fig.png");
    run_ok(vega().arg("render").arg(small_bench()).args(["--frame", &id.to_string(), "-o"]).arg(&png));
    let img = image::open(&png).unwrap();
    assert!(img.width() >= 1600, "figure is {}×{}", img.width(), img.height());
    run_fails_cleanly(vega().arg("render").arg(small_bench()).args(["--frame", "999999", "-o"]).arg(&png), "999999");
}

#[test]
fn real_rgbd_frames_find_the_floor_at_the_right_height() {
    if shared().is_none() {
        return;
    }
    let manifests = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("workers/perception/testdata");
    for (name, height) in [("tum_office", Some(1.75)), ("sun_corridor", Some(1.13)), ("redwood_livingroom", None)] {
        let source = format!("rgbd:{}", manifests.join(format!("{name}.toml")).display());
        let out = run_ok(vega().args(["frame", "--json", "--source", &source, "--frame", "0"]));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(v["status"], "ok", "{name}: {v}");
        let h = v["camera_height_m"].as_f64().unwrap();
        if let Some(expected) = height {
            assert!((h - expected).abs() <= 0.10, "{name}: camera height {h} m, expected {expected} ± 0.10");
        }
        assert!(v["cells"]["free"].as_u64().unwrap() > 200, "{name}: the BEV shows free floor: {v}");
        assert!(v["cells"]["occupied"].as_u64().unwrap() > 20, "{name}: the BEV shows furniture: {v}");
    }
}
