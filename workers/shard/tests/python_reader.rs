//! The stock Python `mcap` + `mcap-protobuf-support` packages decode every channel of a shard.

mod common;

use common::*;

fn ci() -> bool {
    std::env::var("CI").is_ok_and(|v| v == "true")
}

#[test]
fn stock_python_reader_decodes_every_channel() {
    let probe = std::process::Command::new("python3")
        .args(["-c", "import mcap, mcap_protobuf.decoder"])
        .output();
    match probe {
        Ok(o) if o.status.success() => {}
        other => {
            let why = match other {
                Ok(o) => String::from_utf8_lossy(&o.stderr).trim().to_string(),
                Err(e) => e.to_string(),
            };
            assert!(!ci(), "CI=true but python3 with mcap + mcap-protobuf-support is unavailable: {why}");
            eprintln!("SKIP: python3 with mcap + mcap-protobuf-support not available ({why}); pip install mcap mcap-protobuf-support");
            return;
        }
    }
    let dir = tmp_dir("python");
    let accepted = [0u64, 1, 2, 4, 6];
    let rejected = [3u64, 5];
    let info = write_shard(&dir, 5, (0, 8), &accepted, &rejected, &FrameShape::small());
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/python/read_shard.py");
    let mut args = vec![script.to_string(), info.path.display().to_string()];
    for (topic, _) in vega_shard::CHANNELS {
        let n = if topic == vega_shard::TOPIC_REJECT { rejected.len() } else { accepted.len() };
        args.push(format!("{topic}={n}"));
    }
    let out = std::process::Command::new("python3").args(&args).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "read_shard.py failed:\n{stdout}\n{stderr}");
    println!("{stdout}");
    assert!(stdout.contains("\"/vega/goals\": 5"), "{stdout}");
    std::fs::remove_dir_all(&dir).ok();
}
