//! The reference MPPI map of `shared/reference/mppi/` (4 discs, 3 boxes, 8 goals), rebuilt exactly.
//!
//! The binary carries its own copy so `vega bench mppi` runs on a user's machine without the reference
//! folder; a test checks that the rebuilt ESDF equals `data/esdf_200.npy`.

use vega_geometry::{CellClass, ClassGrid, Esdf, Grid, GridSpec, UnknownPolicy};

/// Discs (cx, cy, r), metres, robot frame.
pub const CIRCLES: [(f64, f64, f64); 4] = [(3.0, 0.3, 0.6), (6.0, 2.2, 0.6), (7.5, -3.5, 0.6), (2.2, -2.6, 0.5)];
/// Boxes (xmin, xmax, ymin, ymax).
pub const BOXES: [(f64, f64, f64, f64); 3] =
    [(5.0, 5.6, -3.0, -1.2), (4.0, 4.5, 1.4, 3.6), (6.6, 7.0, -0.4, 1.2)];
/// The 8 goals, 4–8 m from the start (0, 0, 0).
pub const GOALS: [[f32; 2]; 8] =
    [[5.5, 0.4], [7.0, -2.0], [4.0, -3.0], [5.5, 3.5], [7.9, 0.4], [4.2, -0.8], [6.0, -4.2], [7.0, 3.2]];

/// Occupancy of the 200 × 200 reference map, as free/occupied classes (no unknown cells).
pub fn classes() -> ClassGrid {
    let spec = GridSpec::default();
    let mut grid: ClassGrid = Grid::filled(spec, CellClass::Free as u8);
    let (x0, y0, res) = (spec.origin_x as f64, spec.origin_y as f64, spec.resolution as f64);
    for ix in 0..spec.nx {
        for iy in 0..spec.ny {
            // The reference computes cell centres as X0 + (i + 0.5) * RES in float64.
            let x = x0 + (ix as f64 + 0.5) * res;
            let y = y0 + (iy as f64 + 0.5) * res;
            let in_disc = CIRCLES.iter().any(|&(cx, cy, r)| (x - cx).powi(2) + (y - cy).powi(2) <= r * r);
            let in_box = BOXES.iter().any(|&(a, b, c, d)| x >= a && x <= b && y >= c && y <= d);
            if in_disc || in_box {
                grid.data[spec.index(ix, iy)] = CellClass::Occupied as u8;
            }
        }
    }
    grid
}

/// The signed ESDF of the reference map (the paper's definition; with no unknown cells it is scipy's
/// `(edt(free) - edt(~free)) * res`).
pub fn esdf() -> Esdf {
    vega_geometry::signed_esdf(&classes(), UnknownPolicy::Paper)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equals_the_reference_npy() {
        let Some(shared) = crate::cmd::shared_dir() else { return };
        let path = shared.join("reference/mppi/data/esdf_200.npy");
        let reference = crate::npy::read_f32_2d(&path).unwrap();
        assert_eq!(reference.shape, (200, 200));
        let ours = esdf();
        let max_err = ours.data.iter().zip(&reference.data).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(max_err <= 1e-5, "max abs difference {max_err} m");
        // And the goals match goals.json.
        let goals = std::fs::read_to_string(shared.join("reference/mppi/data/goals.json")).unwrap();
        let goals: serde_json::Value = serde_json::from_str(&goals).unwrap();
        let listed: Vec<[f32; 2]> = goals["goals"]
            .as_array()
            .unwrap()
            .iter()
            .map(|g| [g["xy"][0].as_f64().unwrap() as f32, g["xy"][1].as_f64().unwrap() as f32])
            .collect();
        assert_eq!(listed, GOALS.to_vec());
    }
}
