//! `cargo run --release --example handoff [FRAMES]`: prints `bench_handoff`'s JSON report.

fn main() -> Result<(), vega_shm::ShmError> {
    let frames = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(200);
    let p = vega_shm::HandoffBenchParams { frames, ..Default::default() };
    println!("{}", vega_shm::bench_handoff(&p)?.to_json());
    Ok(())
}
