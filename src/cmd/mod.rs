//! One module per subcommand.

pub mod bench;
pub mod cluster;
pub mod eval;
pub mod frame;
pub mod generate;
pub mod inspect;
pub mod plan;
pub mod render;
pub mod worker;

#[cfg(test)]
use std::path::PathBuf;

/// The `shared/` folder beside the repository (tests and benchmarks that compare with the reference).
/// `None` (with a message) when it is absent; a panic when it is absent under `CI=true`.
#[cfg(test)]
pub fn shared_dir() -> Option<PathBuf> {
    if let Ok(dir) = std::env::var("VEGA_SHARED") {
        return Some(PathBuf::from(dir));
    }
    let candidate = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared");
    if candidate.join("reference").is_dir() {
        return Some(candidate);
    }
    if std::env::var("CI").as_deref() == Ok("true") {
        panic!("../shared is absent but CI=true: the reference data must be there");
    }
    eprintln!("skipping: ../shared (reference data) is absent");
    None
}

/// Parses "X,Y".
pub fn parse_xy(s: &str) -> Result<[f32; 2], String> {
    let mut it = s.split(',').map(|v| v.trim().parse::<f32>());
    match (it.next(), it.next(), it.next()) {
        (Some(Ok(x)), Some(Ok(y)), None) if x.is_finite() && y.is_finite() => Ok([x, y]),
        _ => Err(format!("`{s}` is not X,Y in metres")),
    }
}
