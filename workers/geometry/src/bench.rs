//! Deterministic synthetic point maps: a tiny ray-caster (floor + axis-aligned boxes) for tests and for
//! benchmarking the geometry stage without a perception model.
//!
//! The world frame is the robot frame (x forward, y left, z up, floor z = 0) with the camera at
//! `(0, 0, height)`, heading along +x, pitched down by `pitch` and rolled by `roll` (the convention of
//! [`crate::level`]), so the levelling of a perfect fit maps camera points back onto world points.

use crate::rng::{Stream, mix64};

/// An axis-aligned box in the world (robot) frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl Aabb {
    /// The ray parameter where `o + t·d` enters the box (t > 0), if it does.
    fn hit(&self, o: [f64; 3], d: [f64; 3]) -> Option<f64> {
        let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
        for k in 0..3 {
            if d[k].abs() < 1e-15 {
                if o[k] < self.min[k] || o[k] > self.max[k] {
                    return None;
                }
            } else {
                let (a, b) = ((self.min[k] - o[k]) / d[k], (self.max[k] - o[k]) / d[k]);
                let (a, b) = if a < b { (a, b) } else { (b, a) };
                t0 = t0.max(a);
                t1 = t1.min(b);
            }
        }
        (t0 <= t1 && t0 > 1e-9).then_some(t0)
    }
}

/// A scene and its pinhole camera.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// Camera height above the floor (m).
    pub camera_height: f64,
    /// Radians, positive = looking down.
    pub pitch: f64,
    /// Radians, positive = image's right edge lower.
    pub roll: f64,
    /// Whether the floor z = 0 exists.
    pub floor: bool,
    pub boxes: Vec<Aabb>,
    /// Gaussian noise along each ray (m).
    pub noise_std: f64,
    /// Fraction of pixels replaced by a point at a random depth on their ray (flying pixels).
    pub outlier_fraction: f64,
    /// Returns beyond this depth are invalid (NaN, mask 0).
    pub max_depth: f64,
    /// Focal length as a fraction of the image width (0.82 ≈ 525 px at 640 px, a 63° horizontal FOV).
    pub focal_fraction: f64,
}

impl Default for Scene {
    fn default() -> Self {
        Self {
            camera_height: 1.2,
            pitch: 0.15,
            roll: 0.0,
            floor: true,
            boxes: Vec::new(),
            noise_std: 0.0,
            outlier_fraction: 0.0,
            max_depth: 20.0,
            focal_fraction: 0.82,
        }
    }
}

impl Scene {
    /// Columns of the camera → world rotation: the camera's x (right), y (down), z (optical) axes in the
    /// world frame.
    pub fn camera_axes(&self) -> [[f64; 3]; 3] {
        let (st, ct) = self.pitch.sin_cos();
        let (sf, cf) = self.roll.sin_cos();
        let xc = [0.0, -1.0, 0.0];
        let y1 = [-st, 0.0, -ct];
        let z1 = [ct, 0.0, -st];
        let x2 = [
            cf * xc[0] + sf * y1[0],
            cf * xc[1] + sf * y1[1],
            cf * xc[2] + sf * y1[2],
        ];
        let y2 = [
            cf * y1[0] - sf * xc[0],
            cf * y1[1] - sf * xc[1],
            cf * y1[2] - sf * xc[2],
        ];
        [x2, y2, z1]
    }

    /// The floor plane in the camera frame, `n · p + d = 0`, `n` toward the camera (`d` = height).
    pub fn floor_plane(&self) -> ([f64; 3], f64) {
        let [x, y, z] = self.camera_axes();
        ([x[2], y[2], z[2]], self.camera_height)
    }

    /// [`Self::floor_plane`] as a [`crate::GroundPlane`] (no inlier statistics: it is the truth, not a
    /// fit).
    pub fn ground_plane(&self) -> crate::GroundPlane {
        let (normal, offset) = self.floor_plane();
        crate::GroundPlane {
            normal,
            offset,
            n_inliers: 0,
            inlier_ratio: 0.0,
            rms_residual: 0.0,
        }
    }

    /// A world point in the camera frame.
    pub fn world_to_camera(&self, p: [f64; 3]) -> [f64; 3] {
        let [x, y, z] = self.camera_axes();
        let q = [p[0], p[1], p[2] - self.camera_height];
        let dot = |a: [f64; 3]| a[0] * q[0] + a[1] * q[1] + a[2] * q[2];
        [dot(x), dot(y), dot(z)]
    }

    /// Renders a `width × height` organised point map (camera frame, OpenCV) and its validity mask.
    pub fn render(&self, width: usize, height: usize, seed: u64) -> (Vec<[f32; 3]>, Vec<u8>) {
        let n = width * height;
        let mut points = Vec::with_capacity(n);
        let mut mask = Vec::with_capacity(n);
        let f = self.focal_fraction * width as f64;
        let (cx, cy) = ((width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0);
        let axes = self.camera_axes();
        let o = [0.0, 0.0, self.camera_height];
        let key = mix64(seed ^ 0x5CE4E);
        for v in 0..height {
            for u in 0..width {
                let dc = [(u as f64 - cx) / f, (v as f64 - cy) / f, 1.0];
                let dw = [
                    axes[0][0] * dc[0] + axes[1][0] * dc[1] + axes[2][0] * dc[2],
                    axes[0][1] * dc[0] + axes[1][1] * dc[1] + axes[2][1] * dc[2],
                    axes[0][2] * dc[0] + axes[1][2] * dc[1] + axes[2][2] * dc[2],
                ];
                let mut t = f64::INFINITY;
                if self.floor && dw[2] < -1e-12 {
                    t = -self.camera_height / dw[2];
                }
                for b in &self.boxes {
                    if let Some(tb) = b.hit(o, dw) {
                        t = t.min(tb);
                    }
                }
                // t is the depth (dc has z = 1)
                if !(t.is_finite() && t <= self.max_depth) {
                    points.push([f32::NAN; 3]);
                    mask.push(0);
                    continue;
                }
                let mut rng = Stream::new(key, (v * width + u) as u64);
                let len = (dc[0] * dc[0] + dc[1] * dc[1] + 1.0).sqrt();
                if self.outlier_fraction > 0.0 && rng.unit_f64() < self.outlier_fraction {
                    t = 0.3 + rng.unit_f64() * (self.max_depth - 0.3);
                } else if self.noise_std > 0.0 {
                    let (u1, u2) = (rng.unit_f64().max(1e-300), rng.unit_f64());
                    let g = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                    t += g * self.noise_std / len;
                }
                points.push([(dc[0] * t) as f32, (dc[1] * t) as f32, t as f32]);
                mask.push(1);
            }
        }
        (points, mask)
    }

    /// A cluttered indoor scene drawn from `seed`: camera 0.6–1.6 m high, pitched 5–25° down, rolled up to
    /// ±4°; a floor, 3–6 boxes of 0.3–1.2 m between 2 and 8 m ahead, a back wall at 9.5 m, 3 mm depth noise
    /// and 1 % flying pixels.
    pub fn random_indoor(seed: u64) -> Self {
        let mut rng = Stream::new(seed, 0xB0C5);
        let mut u = || rng.unit_f64();
        let camera_height = 0.6 + u();
        let pitch = (5.0 + 20.0 * u()).to_radians();
        let roll = (-4.0 + 8.0 * u()).to_radians();
        let n_boxes = 3 + (u() * 4.0) as usize;
        let mut boxes = Vec::with_capacity(n_boxes + 1);
        for _ in 0..n_boxes {
            let (x, y) = (2.0 + 6.0 * u(), -3.0 + 6.0 * u());
            let (sx, sy, sz) = (0.3 + 0.6 * u(), 0.3 + 0.6 * u(), 0.3 + 0.9 * u());
            boxes.push(Aabb {
                min: [x, y, 0.0],
                max: [x + sx, y + sy, sz],
            });
        }
        boxes.push(Aabb {
            min: [9.5, -20.0, 0.0],
            max: [9.7, 20.0, 3.0],
        });
        Self {
            camera_height,
            pitch,
            roll,
            boxes,
            noise_std: 0.003,
            outlier_fraction: 0.01,
            ..Self::default()
        }
    }
}

/// A deterministic cluttered floor scene (see [`Scene::random_indoor`]) rendered at `width × height`:
/// the organised camera-frame points and their mask, for benchmarks.
pub fn synthetic_floor_scene(width: usize, height: usize, seed: u64) -> (Vec<[f32; 3]>, Vec<u8>) {
    Scene::random_indoor(seed).render(width, height, seed)
}
