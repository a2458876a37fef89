//! Dependency direction: no crate may depend (transitively, normal dependencies) on what DESIGN.md forbids.

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

/// (crate, forbidden crates). Kernels know nothing of IO formats, async runtimes or transports.
const KERNEL_FORBIDDEN: &[&str] =
    &["serde", "serde_json", "tokio", "zenoh", "iceoryx2", "mcap", "pyo3", "redb", "prost", "image"];

fn rules() -> Vec<(&'static str, Vec<&'static str>)> {
    let kernels = ["vega-geometry", "vega-goals", "vega-mppi"];
    let mut rules: Vec<(&str, Vec<&str>)> = kernels.iter().map(|k| (*k, KERNEL_FORBIDDEN.to_vec())).collect();
    rules.push(("vega-perception", vec!["zenoh", "mcap"]));
    rules.push(("vega-proto", vec!["zenoh", "iceoryx2", "tokio"]));
    rules.push(("vega-shard", vec!["zenoh", "iceoryx2"]));
    rules.push(("vega-worker", vec!["vega-coordinator"]));
    rules.push(("vega-coordinator", vec!["vega-geometry", "vega-goals", "vega-mppi", "vega-shm", "vega-shard"]));
    rules.push(("vega-py", vec!["vega-worker", "vega-coordinator"]));
    rules.push(("vega-shm", vec!["vega-goals", "vega-mppi", "vega-shard", "zenoh", "mcap", "tokio"]));
    rules
}

#[test]
fn no_forbidden_dependency_edges() {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    // The graph of the host platform only: offline, cargo has the sources of the crates the build used, and
    // not those of other platforms' dependencies (android_system_properties, windows-sys, ...).
    let rustc = std::env::var("RUSTC").unwrap_or_else(|_| "rustc".into());
    let vv = Command::new(rustc).arg("-vV").output().expect("running rustc -vV");
    let host = String::from_utf8_lossy(&vv.stdout)
        .lines()
        .find_map(|l| l.strip_prefix("host: ").map(str::to_owned))
        .expect("rustc -vV names the host");
    let out = Command::new(cargo)
        .args(["metadata", "--format-version", "1", "--offline", "--filter-platform", &host, "--manifest-path"])
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml"))
        .output()
        .expect("running cargo metadata");
    assert!(out.status.success(), "cargo metadata failed: {}", String::from_utf8_lossy(&out.stderr));
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let names: BTreeMap<String, String> = meta["packages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (p["id"].as_str().unwrap().to_string(), p["name"].as_str().unwrap().to_string()))
        .collect();
    // Normal (non-dev, non-build) dependency edges of the resolved, feature-unified graph.
    let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for node in meta["resolve"]["nodes"].as_array().unwrap() {
        let from = names[node["id"].as_str().unwrap()].clone();
        for dep in node["deps"].as_array().unwrap() {
            let normal = dep["dep_kinds"].as_array().unwrap().iter().any(|k| k["kind"].is_null());
            if normal {
                edges.entry(from.clone()).or_default().insert(names[dep["pkg"].as_str().unwrap()].clone());
            }
        }
    }
    let mut violations = Vec::new();
    for (krate, forbidden) in rules() {
        if !names.values().any(|n| n == krate) {
            continue; // a crate not in the workspace yet
        }
        // Transitive closure with the path that reaches each crate.
        let mut seen: BTreeMap<String, Vec<String>> = BTreeMap::new();
        let mut stack = vec![(krate.to_string(), vec![krate.to_string()])];
        while let Some((at, path)) = stack.pop() {
            for next in edges.get(&at).into_iter().flatten() {
                if !seen.contains_key(next) {
                    let mut p = path.clone();
                    p.push(next.clone());
                    seen.insert(next.clone(), p.clone());
                    stack.push((next.clone(), p));
                }
            }
        }
        for f in forbidden {
            if let Some(path) = seen.get(f) {
                violations.push(format!("{krate} must not depend on {f}: {}", path.join(" -> ")));
            }
        }
    }
    assert!(violations.is_empty(), "forbidden dependency edges:\n{}", violations.join("\n"));
}
