//! Shared helpers: analytic ESDF maps, a 2-thread pool, a minimal .npy reader.
#![allow(dead_code)]

use std::path::PathBuf;
use vega_mppi::EsdfView;

/// An owned grid in the default layout (x ∈ [0, 10], y ∈ [−5, 5], 0.05 m, 200 × 200).
pub struct Map {
    pub data: Vec<f32>,
    pub nx: usize,
    pub ny: usize,
    pub res: f32,
    pub x0: f32,
    pub y0: f32,
}

impl Map {
    /// Sample a signed distance function at the cell centres.
    pub fn from_sdf(sdf: impl Fn(f64, f64) -> f64) -> Map {
        let (nx, ny, res, x0, y0) = (200usize, 200usize, 0.05f32, 0.0f32, -5.0f32);
        let mut data = vec![0.0f32; nx * ny];
        for ix in 0..nx {
            for iy in 0..ny {
                let x = x0 as f64 + (ix as f64 + 0.5) * res as f64;
                let y = y0 as f64 + (iy as f64 + 0.5) * res as f64;
                data[ix * ny + iy] = sdf(x, y) as f32;
            }
        }
        Map {
            data,
            nx,
            ny,
            res,
            x0,
            y0,
        }
    }

    pub fn view(&self) -> EsdfView<'_> {
        EsdfView {
            data: &self.data,
            nx: self.nx,
            ny: self.ny,
            resolution: self.res,
            origin_x: self.x0,
            origin_y: self.y0,
        }
    }
}

/// Signed distance to a disc.
pub fn disc(x: f64, y: f64, cx: f64, cy: f64, r: f64) -> f64 {
    (x - cx).hypot(y - cy) - r
}

/// Signed distance to an axis-aligned box.
pub fn boxd(x: f64, y: f64, x0: f64, x1: f64, y0: f64, y1: f64) -> f64 {
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let (hx, hy) = ((x1 - x0) / 2.0, (y1 - y0) / 2.0);
    let qx = (x - cx).abs() - hx;
    let qy = (y - cy).abs() - hy;
    qx.max(0.0).hypot(qy.max(0.0)) + qx.max(qy).min(0.0)
}

pub fn pool(n: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .expect("thread pool")
}

/// `<repo>/../shared/reference/mppi` if present. Absent: `None` with a message, or a panic under CI=true.
pub fn reference_dir() -> Option<PathBuf> {
    let mut dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    loop {
        let cand = dir.join("shared").join("reference").join("mppi");
        if cand.join("data").join("esdf_200.npy").exists() {
            return Some(cand);
        }
        if !dir.pop() {
            break;
        }
    }
    if std::env::var("CI").as_deref() == Ok("true") {
        panic!(
            "shared/reference/mppi not found above {} and CI=true",
            env!("CARGO_MANIFEST_DIR")
        );
    }
    eprintln!(
        "SKIP: shared/reference/mppi not found above {}",
        env!("CARGO_MANIFEST_DIR")
    );
    None
}

/// A minimal .npy reader for little-endian float32, C order (`<f4`, `fortran_order: False`).
pub fn read_npy_f32(path: &std::path::Path) -> (Vec<f32>, Vec<usize>) {
    let bytes = std::fs::read(path).expect("read npy");
    assert_eq!(&bytes[..6], b"\x93NUMPY", "not an npy file");
    let major = bytes[6];
    let (hlen, hstart) = if major == 1 {
        (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10)
    } else {
        (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        )
    };
    let header = std::str::from_utf8(&bytes[hstart..hstart + hlen]).expect("utf8 header");
    assert!(
        header.contains("'descr': '<f4'"),
        "dtype is not <f4: {header}"
    );
    assert!(
        header.contains("'fortran_order': False"),
        "fortran order: {header}"
    );
    let sh = &header[header.find("'shape': (").expect("shape") + 10..];
    let sh = &sh[..sh.find(')').expect("shape end")];
    let shape: Vec<usize> = sh
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().unwrap())
        .collect();
    let body = &bytes[hstart + hlen..];
    let n: usize = shape.iter().product();
    assert_eq!(body.len(), n * 4, "npy body size");
    let data = body
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    (data, shape)
}

/// Every `[x, y]` number pair that follows `"xy": ` in goals.json (a minimal JSON scan).
pub fn goals_from_json(text: &str) -> Vec<[f32; 2]> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find("\"xy\"") {
        rest = &rest[i + 4..];
        let a = rest.find('[').unwrap();
        let b = rest.find(']').unwrap();
        let nums: Vec<f32> = rest[a + 1..b]
            .split(',')
            .map(|s| s.trim().parse().unwrap())
            .collect();
        out.push([nums[0], nums[1]]);
        rest = &rest[b..];
    }
    out
}

/// The reference's per-goal costs for one implementation from mppi_reference_quality.json.
pub fn reference_costs(text: &str, implementation: &str) -> Vec<f64> {
    let start = text
        .find(&format!("\"{implementation}\""))
        .unwrap_or_else(|| panic!("{implementation} not in json"));
    let rest = &text[start..];
    // stop at the next implementation key (a line with `"mppi_` not ours) or end
    let mut costs = Vec::new();
    let mut r = &rest[implementation.len() + 2..];
    while let Some(i) = r.find("\"cost\"") {
        let next_impl = r.find("\"mppi_");
        if next_impl.is_some_and(|n| n < i) {
            break;
        }
        r = &r[i + 6..];
        let c = r.find(':').unwrap();
        let end = r.find([',', '}', '\n']).unwrap();
        let end = if end <= c {
            c + 1 + r[c + 1..].find([',', '}', '\n']).unwrap()
        } else {
            end
        };
        costs.push(r[c + 1..end].trim().parse().unwrap());
    }
    costs
}
