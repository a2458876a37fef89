//! Ray casting a scene into a frame: point map, mask, shaded RGB, detections and truth.
//!
//! Each pixel's ray is `d_cam = ((u − cx)/fx, (v − cy)/fy, 1)` from the camera centre, so a ray parameter
//! `t` is directly the depth z of the hit. The floor is intersected analytically; each object part is cast
//! with parry3d (cuboids, capsules; upright cylinders analytically, checked against parry in a test) only
//! for the pixels inside the part's projected bounding box (corners clipped at a near plane). Rows run in
//! parallel with rayon; per-pixel noise comes from a counter-based stream keyed by (seed, frame, pixel), so
//! the result does not depend on the schedule.

use parry3d::math::Vector;
use parry3d::query::{Ray, RayCast};
use parry3d::shape::{Capsule, Cuboid};
use rayon::prelude::*;

use super::scene::{PartShape, STREAM_PIXELS, Scene};
use super::{FRAME_PERIOD_NS, ObjectTruth, SceneTruth, SyntheticParams};
use crate::rng::{draw, key};
use crate::{Detection, Frame, Intrinsics};

/// Pixel owner: nothing hit (or beyond range).
const HIT_NONE: u16 = u16::MAX;
/// Pixel owner: the floor.
const HIT_FLOOR: u16 = u16::MAX - 1;
/// Near clipping distance for screen-space bounds (metres).
const NEAR: f64 = 0.01;
/// Stream for outlier draws (separate from the Gaussian noise stream).
const STREAM_OUTLIERS: u64 = 0x0071_1E25;

/// Light direction (robot frame, toward the light), normalised at use.
const LIGHT: [f32; 3] = [0.35, 0.45, 0.82];
const AMBIENT: f32 = 0.28;
const DIFFUSE: f32 = 0.42;
/// Weight of a "headlight" term (surfaces facing the camera are brighter), so walls seen head-on are not
/// flat ambient.
const HEADLIGHT: f32 = 0.30;

/// `camera_to_robot = R0 · Rx(−pitch) · Rz(roll)`, row-major.
pub(crate) fn camera_to_robot(pitch: f64, roll: f64) -> [[f64; 3]; 3] {
    let r0 = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]];
    let (sp, cp) = (-pitch).sin_cos();
    let rx = [[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]];
    let (sr, cr) = roll.sin_cos();
    let rz = [[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]];
    matmul(&matmul(&r0, &rx), &rz)
}

fn matmul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut out = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    out
}

#[derive(Clone, Copy)]
enum Caster {
    Cuboid(Cuboid),
    Cylinder { radius: f32, half_height: f32 },
    Capsule(Capsule),
}

/// A part ready for casting: its shape, yaw, the camera centre in its local frame and its screen rect.
#[derive(Clone, Copy)]
struct PartCaster {
    caster: Caster,
    cos: f32,
    sin: f32,
    origin: Vector,
    /// Inclusive pixel bounds `u0, u1, v0, v1`.
    rect: [u32; 4],
    object: u16,
}

impl PartCaster {
    /// Robot-frame direction → part-local (parry) direction: local x along the yaw, local y up, local z to
    /// the part's left. The map is orthogonal, so normals go back with its transpose.
    #[inline]
    fn local_dir(&self, d: [f32; 3]) -> Vector {
        Vector::new(
            self.cos * d[0] + self.sin * d[1],
            d[2],
            -self.sin * d[0] + self.cos * d[1],
        )
    }

    #[inline]
    fn normal_to_robot(&self, n: Vector) -> [f32; 3] {
        [
            self.cos * n.x - self.sin * n.z,
            self.sin * n.x + self.cos * n.z,
            n.y,
        ]
    }

    /// The first hit before `max_t`: ray parameter and robot-frame normal.
    #[inline]
    fn cast(&self, dir: [f32; 3], max_t: f32) -> Option<(f32, [f32; 3])> {
        let local_dir = self.local_dir(dir);
        let (t, n) = match &self.caster {
            Caster::Cuboid(c) => {
                let hit = c.cast_local_ray_and_get_normal(
                    &Ray::new(self.origin, local_dir),
                    max_t,
                    true,
                )?;
                (hit.time_of_impact, hit.normal)
            }
            Caster::Capsule(c) => {
                let hit = c.cast_local_ray_and_get_normal(
                    &Ray::new(self.origin, local_dir),
                    max_t,
                    true,
                )?;
                (hit.time_of_impact, hit.normal)
            }
            Caster::Cylinder {
                radius,
                half_height,
            } => cast_upright_cylinder(*radius, *half_height, self.origin, local_dir, max_t)?,
        };
        Some((t, self.normal_to_robot(n)))
    }
}

/// Ray against a solid cylinder with axis local y, centred at the origin: the first entry point before
/// `max_t` (the ray origin is assumed outside) and the outward normal there.
#[inline]
pub(crate) fn cast_upright_cylinder(
    radius: f32,
    half_height: f32,
    o: Vector,
    d: Vector,
    max_t: f32,
) -> Option<(f32, Vector)> {
    let mut best: Option<(f32, Vector)> = None;
    let a = d.x * d.x + d.z * d.z;
    if a > 1e-12 {
        let b = o.x * d.x + o.z * d.z;
        let c = o.x * o.x + o.z * o.z - radius * radius;
        let disc = b * b - a * c;
        if disc >= 0.0 {
            let t = (-b - disc.sqrt()) / a;
            if t >= 0.0 && t < max_t && (o.y + t * d.y).abs() <= half_height {
                let p = o + d * t;
                best = Some((t, Vector::new(p.x / radius, 0.0, p.z / radius)));
            }
        }
    }
    let cap = if o.y > half_height && d.y < 0.0 {
        Some((half_height, 1.0))
    } else if o.y < -half_height && d.y > 0.0 {
        Some((-half_height, -1.0))
    } else {
        None
    };
    if let Some((y, sign)) = cap {
        let t = (y - o.y) / d.y;
        let p = o + d * t;
        if t >= 0.0 && t < best.map_or(max_t, |b| b.0) && p.x * p.x + p.z * p.z <= radius * radius {
            best = Some((t, Vector::new(0.0, sign, 0.0)));
        }
    }
    best
}

/// The inclusive pixel rectangle covering the projection of a box (corners in the camera frame), or
/// `None` when it is behind the camera or off screen.
fn screen_rect(corners: &[[f64; 3]; 8], k: &Intrinsics) -> Option<[u32; 4]> {
    let mut bounds = [
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    ];
    let mut any = false;
    let mut add = |p: [f64; 3]| {
        let u = k.fx * p[0] / p[2] + k.cx;
        let v = k.fy * p[1] / p[2] + k.cy;
        bounds[0] = bounds[0].min(u);
        bounds[1] = bounds[1].max(u);
        bounds[2] = bounds[2].min(v);
        bounds[3] = bounds[3].max(v);
        any = true;
    };
    for c in corners {
        if c[2] >= NEAR {
            add(*c);
        }
    }
    // Edges of the box join corners whose indices differ in one bit; add their near-plane crossings.
    for i in 0..8 {
        for bit in [1, 2, 4] {
            let j = i | bit;
            if j == i {
                continue;
            }
            let (a, b) = (corners[i], corners[j]);
            if (a[2] - NEAR) * (b[2] - NEAR) < 0.0 {
                let s = (NEAR - a[2]) / (b[2] - a[2]);
                add([a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]), NEAR]);
            }
        }
    }
    if !any {
        return None;
    }
    let (w, h) = (k.width as f64, k.height as f64);
    let [u_lo, u_hi, v_lo, v_hi] = bounds;
    if !(u_hi >= 0.0 && v_hi >= 0.0 && u_lo <= w - 1.0 && v_lo <= h - 1.0) {
        return None;
    }
    let u0 = u_lo.floor().max(0.0) as u32;
    let u1 = u_hi.ceil().min(w - 1.0) as u32;
    let v0 = v_lo.floor().max(0.0) as u32;
    let v1 = v_hi.ceil().min(h - 1.0) as u32;
    Some([u0, u1, v0, v1])
}

/// Per-row scratch: first hit per pixel.
struct RowScratch {
    t: Vec<f32>,
    normal: Vec<[f32; 3]>,
    /// |d_cam| of each pixel of the row.
    ray_len: Vec<f32>,
}

impl RowScratch {
    fn new(width: usize) -> Self {
        Self {
            t: vec![0.0; width],
            normal: vec![[0.0; 3]; width],
            ray_len: vec![0.0; width],
        }
    }
}

/// A zero-mean, unit-variance noise sample from 64 random bits: the Irwin–Hall sum of four 16-bit
/// uniforms, centred and scaled (√3·(Σ − 2)). Its shape is Gaussian to within a few % and its tails are
/// bounded at ±2√3 ≈ 3.46 σ, which suits a depth sensor model (no wild points) and costs no libm call.
#[inline]
pub(crate) fn standard_noise(bits: u64) -> f32 {
    let sum = (bits & 0xFFFF) + ((bits >> 16) & 0xFFFF) + ((bits >> 32) & 0xFFFF) + (bits >> 48);
    // Each 16-bit value k maps to the midpoint (k + 0.5) / 65536 of its cell.
    let s = (sum as f32 + 2.0) * (1.0 / 65_536.0);
    (s - 2.0) * 1.732_050_8
}

/// `floor` without a libm call (the default x86-64 target has no SSE4.1 rounding instruction).
#[inline]
fn fast_floor(x: f32) -> i64 {
    let i = x as i64;
    i - ((x < i as f32) as i64)
}

#[inline]
fn dot3(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Renders `scene` into a frame.
#[allow(clippy::needless_range_loop)] // several per-pixel buffers indexed by the same column
pub(crate) fn render(scene: &Scene, params: &SyntheticParams, seed: u64, id: u64) -> Frame {
    let k = params.intrinsics();
    let (w, h) = (params.width as usize, params.height as usize);
    let r = camera_to_robot(scene.pitch, scene.roll);
    let cam_h = scene.camera_height;
    let cam_origin = [0.0, 0.0, cam_h];

    // Robot-frame ray of pixel (u, v): col0·(u − cx)/fx + col1·(v − cy)/fy + col2.
    let col = |j: usize| [r[0][j] as f32, r[1][j] as f32, r[2][j] as f32];
    let (col0, col1, col2) = (col(0), col(1), col(2));
    let (fx, fy, cx, cy) = (k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32);

    let casters: Vec<PartCaster> = scene
        .parts
        .iter()
        .filter_map(|part| {
            let (s, c) = part.yaw.sin_cos();
            let [hf, hl, hz] = part.bounding_half_extents();
            let mut corners = [[0.0; 3]; 8];
            for (i, corner) in corners.iter_mut().enumerate() {
                let f = if i & 1 == 0 { -hf } else { hf };
                let l = if i & 2 == 0 { -hl } else { hl };
                let z = if i & 4 == 0 { -hz } else { hz };
                let p = [
                    part.centre[0] + f * c - l * s - cam_origin[0],
                    part.centre[1] + f * s + l * c - cam_origin[1],
                    part.centre[2] + z - cam_origin[2],
                ];
                // Camera frame = Rᵀ · (p − o).
                *corner = [
                    r[0][0] * p[0] + r[1][0] * p[1] + r[2][0] * p[2],
                    r[0][1] * p[0] + r[1][1] * p[1] + r[2][1] * p[2],
                    r[0][2] * p[0] + r[1][2] * p[1] + r[2][2] * p[2],
                ];
            }
            let rect = screen_rect(&corners, &k)?;
            let caster = match part.shape {
                PartShape::Cuboid { half } => Caster::Cuboid(Cuboid::new(Vector::new(
                    half[0] as f32,
                    half[2] as f32,
                    half[1] as f32,
                ))),
                PartShape::Cylinder {
                    radius,
                    half_height,
                } => Caster::Cylinder {
                    radius: radius as f32,
                    half_height: half_height as f32,
                },
                PartShape::Capsule {
                    radius,
                    half_height,
                } => Caster::Capsule(Capsule::new_y(half_height as f32, radius as f32)),
            };
            let d = [
                cam_origin[0] - part.centre[0],
                cam_origin[1] - part.centre[1],
                cam_origin[2] - part.centre[2],
            ];
            let origin = Vector::new(
                (c * d[0] + s * d[1]) as f32,
                d[2] as f32,
                (-s * d[0] + c * d[1]) as f32,
            );
            Some(PartCaster {
                caster,
                cos: c as f32,
                sin: s as f32,
                origin,
                rect,
                object: part.object,
            })
        })
        .collect();

    let light = {
        let n = dot3(LIGHT, LIGHT).sqrt();
        LIGHT.map(|x| x / n)
    };
    let noise_key = key(&[seed, id, STREAM_PIXELS]);
    let outlier_key = key(&[seed, id, STREAM_OUTLIERS]);
    let sigma = params.depth_noise_std;
    let outlier_fraction = params.outlier_fraction as f64;
    let max_range = params.max_range;
    let tile = scene.floor_tile as f32;
    let cam_h32 = cam_h as f32;

    // Normalised image x of each column.
    let xs: Vec<f32> = (0..w).map(|u| (u as f32 - cx) / fx).collect();
    let n = w * h;
    let mut points = vec![[f32::NAN; 3]; n];
    let mut mask = vec![0u8; n];
    let mut rgb = vec![0u8; 3 * n];
    let mut owner = vec![HIT_NONE; n];

    points
        .par_chunks_mut(w)
        .zip(mask.par_chunks_mut(w))
        .zip(rgb.par_chunks_mut(3 * w))
        .zip(owner.par_chunks_mut(w))
        .enumerate()
        .for_each_init(
            || RowScratch::new(w),
            |scratch, (v, (((row_points, row_mask), row_rgb), row_owner))| {
                let yv = (v as f32 - cy) / fy;
                let base = [
                    col2[0] + col1[0] * yv,
                    col2[1] + col1[1] * yv,
                    col2[2] + col1[2] * yv,
                ];
                let dir = |u: usize| {
                    let xu = xs[u];
                    [
                        base[0] + col0[0] * xu,
                        base[1] + col0[1] * xu,
                        base[2] + col0[2] * xu,
                    ]
                };
                // Start with the range limit and the floor.
                for u in 0..w {
                    let xu = xs[u];
                    let ray_len = (xu * xu + yv * yv + 1.0).sqrt();
                    scratch.ray_len[u] = ray_len;
                    let t_max = max_range / ray_len;
                    let d = dir(u);
                    scratch.t[u] = t_max;
                    row_owner[u] = HIT_NONE;
                    if d[2] < 0.0 {
                        let t = cam_h32 / -d[2];
                        if t < t_max {
                            scratch.t[u] = t;
                            scratch.normal[u] = [0.0, 0.0, 1.0];
                            row_owner[u] = HIT_FLOOR;
                        }
                    }
                }
                for part in &casters {
                    let [u0, u1, v0, v1] = part.rect;
                    if (v as u32) < v0 || (v as u32) > v1 {
                        continue;
                    }
                    for u in u0 as usize..=u1 as usize {
                        if let Some((t, normal)) = part.cast(dir(u), scratch.t[u]) {
                            scratch.t[u] = t;
                            scratch.normal[u] = normal;
                            row_owner[u] = part.object;
                        }
                    }
                }
                // Points, noise and shading.
                for u in 0..w {
                    let d = dir(u);
                    let xu = xs[u];
                    // |d_robot| = |d_cam| (a rotation).
                    let d_len = scratch.ray_len[u];
                    let owner_id = row_owner[u];
                    let colour = if owner_id == HIT_NONE {
                        // Sky / haze: brighter toward the zenith.
                        let e = (d[2] / d_len).clamp(-1.0, 1.0);
                        [0.78 + 0.08 * e, 0.82 + 0.08 * e, 0.88 + 0.07 * e]
                    } else {
                        let t = scratch.t[u];
                        let hit = [d[0] * t, d[1] * t, cam_h32 + d[2] * t];
                        let mut normal = scratch.normal[u];
                        if dot3(normal, d) > 0.0 {
                            normal = normal.map(|x| -x);
                        }
                        let albedo = if owner_id == HIT_FLOOR {
                            let parity =
                                (fast_floor(hit[0] / tile) + fast_floor(hit[1] / tile)) & 1;
                            scene.floor_colours[parity as usize]
                        } else {
                            let object = &scene.objects[owner_id as usize];
                            if object.kind == super::ObjectKind::Wall && hit[2] < 0.1 {
                                object.colour.map(|c| c * 0.55) // skirting board
                            } else {
                                object.colour
                            }
                        };
                        let lambert = dot3(normal, light).max(0.0);
                        let facing = (-dot3(normal, d) / d_len).max(0.0);
                        let shade = AMBIENT + DIFFUSE * lambert + HEADLIGHT * facing;
                        albedo.map(|a| a * shade)
                    };
                    // `as u8` saturates; +0.5 rounds (values are non-negative).
                    let px = &mut row_rgb[3 * u..3 * u + 3];
                    px[0] = (colour[0] * 255.0 + 0.5) as u8;
                    px[1] = (colour[1] * 255.0 + 0.5) as u8;
                    px[2] = (colour[2] * 255.0 + 0.5) as u8;
                    if owner_id == HIT_NONE {
                        continue;
                    }
                    let pixel = (v * w + u) as u64;
                    let mut z = scratch.t[u];
                    if sigma > 0.0 {
                        z *= 1.0 + sigma * standard_noise(draw(noise_key, pixel));
                    }
                    if outlier_fraction > 0.0 {
                        let bits = draw(outlier_key, pixel);
                        if ((bits >> 11) as f64 * (1.0 / (1u64 << 53) as f64)) < outlier_fraction {
                            let factor = 0.25 + ((bits & 0xFFFF) as f32 / 65_536.0);
                            z *= factor;
                        }
                    }
                    if !(z > 0.0 && z.is_finite()) {
                        continue;
                    }
                    row_points[u] = [xu * z, yv * z, z];
                    row_mask[u] = 1;
                }
            },
        );

    // Visible pixels and boxes of each object.
    let n_objects = scene.objects.len();
    let mut count = vec![0u32; n_objects];
    let mut bounds = vec![[u32::MAX, u32::MAX, 0u32, 0u32]; n_objects]; // u_min, v_min, u_max, v_max
    for v in 0..h {
        for u in 0..w {
            let o = owner[v * w + u];
            if (o as usize) < n_objects {
                let o = o as usize;
                count[o] += 1;
                let b = &mut bounds[o];
                b[0] = b[0].min(u as u32);
                b[1] = b[1].min(v as u32);
                b[2] = b[2].max(u as u32);
                b[3] = b[3].max(v as u32);
            }
        }
    }

    let mut detections = Vec::new();
    let mut objects = Vec::new();
    let mut walls = Vec::new();
    for (i, object) in scene.objects.iter().enumerate() {
        let fp = &object.footprint;
        let nearest = if object.round {
            let d = fp.centre[0].hypot(fp.centre[1]);
            let s = ((d - fp.half[0]) / d).max(0.0);
            [fp.centre[0] * s, fp.centre[1] * s]
        } else {
            fp.nearest_point([0.0, 0.0])
        };
        let detection = (object.kind.is_detectable() && count[i] >= params.min_visible_pixels)
            .then(|| {
                let b = bounds[i];
                detections.push(Detection {
                    label: object.kind.label().to_string(),
                    bbox: [
                        b[0] as f32,
                        b[1] as f32,
                        (b[2] + 1) as f32,
                        (b[3] + 1) as f32,
                    ],
                });
                detections.len() - 1
            });
        let truth = ObjectTruth {
            kind: object.kind,
            label: object.kind.label().to_string(),
            centre: [fp.centre[0] as f32, fp.centre[1] as f32],
            size: [
                (2.0 * fp.half[0]) as f32,
                (2.0 * fp.half[1]) as f32,
                (object.z_range[1] - object.z_range[0]) as f32,
            ],
            yaw: fp.yaw as f32,
            round: object.round,
            z_range: [object.z_range[0] as f32, object.z_range[1] as f32],
            nearest_point: [nearest[0] as f32, nearest[1] as f32],
            nearest_distance: nearest[0].hypot(nearest[1]) as f32,
            visible_pixels: count[i],
            detection,
        };
        if object.kind.is_detectable() {
            objects.push(truth);
        } else {
            walls.push(truth);
        }
    }

    let truth = SceneTruth {
        archetype: scene.archetype,
        // Normal = Rᵀ · e_z, the robot's up axis seen from the camera.
        floor_normal: [r[2][0], r[2][1], r[2][2]],
        floor_offset: cam_h,
        camera_height: cam_h,
        pitch: scene.pitch,
        roll: scene.roll,
        camera_to_robot: r,
        objects,
        walls,
    };

    Frame {
        id,
        timestamp_ns: id.saturating_mul(FRAME_PERIOD_NS),
        width: params.width,
        height: params.height,
        rgb,
        points,
        mask,
        intrinsics: k,
        detections,
        truth: Some(truth),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use parry3d::shape::Cylinder;

    #[test]
    fn analytic_cylinder_matches_parry() {
        let (radius, half_height) = (0.3_f32, 0.6_f32);
        let parry = Cylinder::new(half_height, radius);
        let mut agree = 0;
        let mut hits = 0;
        let mut tested = 0;
        for i in 0..2000u64 {
            let r = |k: u64| crate::rng::unit_f64(draw(key(&[77, i]), k)) as f32;
            let o = Vector::new(4.0 * r(0) - 2.0, 4.0 * r(1) - 2.0, 4.0 * r(2) - 2.0);
            if o.x * o.x + o.z * o.z <= radius * radius && o.y.abs() <= half_height {
                continue; // inside
            }
            tested += 1;
            let target = Vector::new(0.6 * r(3) - 0.3, 1.4 * r(4) - 0.7, 0.6 * r(5) - 0.3);
            let d = (target - o) * 0.7;
            let ours = cast_upright_cylinder(radius, half_height, o, d, 100.0);
            let theirs = parry.cast_local_ray_and_get_normal(&Ray::new(o, d), 100.0, true);
            // parry casts cylinders with GJK, whose hits near the rim (the circle where side meets cap)
            // are up to ~1 cm off with blended normals: compare away from the rim only.
            let near_rim = |t: f32| {
                let p = o + d * t;
                ((p.x * p.x + p.z * p.z).sqrt() - radius).abs() < 0.02
                    && (p.y.abs() - half_height).abs() < 0.02
            };
            match (ours, theirs) {
                (Some((t, n)), Some(hit)) => {
                    hits += 1;
                    let close =
                        (t - hit.time_of_impact).abs() < 2e-3 && (n - hit.normal).length() < 0.05;
                    if close || near_rim(t) {
                        agree += 1;
                    } else {
                        eprintln!(
                            "ours {t} {n:?} parry {} {:?} o {o:?} d {d:?}",
                            hit.time_of_impact, hit.normal
                        );
                    }
                }
                (None, None) => agree += 1,
                (Some((t, _)), None) if near_rim(t) => agree += 1,
                (None, Some(hit)) if near_rim(hit.time_of_impact) => agree += 1,
                (a, b) => eprintln!("ours {a:?} parry {b:?} o {o:?} d {d:?}"),
            }
        }
        assert!(hits > 500, "only {hits} hits");
        assert_eq!(
            agree, tested,
            "analytic cylinder agrees with parry on {agree}/{tested} rays"
        );
    }

    #[test]
    fn noise_has_zero_mean_unit_variance_and_bounded_tails() {
        let k = key(&[5, 6]);
        let n = 200_000;
        let (mut sum, mut sum_sq, mut beyond_2) = (0.0f64, 0.0f64, 0usize);
        for i in 0..n {
            let g = standard_noise(draw(k, i)) as f64;
            assert!(g.abs() <= 3.4642);
            sum += g;
            sum_sq += g * g;
            beyond_2 += (g.abs() > 2.0) as usize;
        }
        let mean = sum / n as f64;
        let var = sum_sq / n as f64 - mean * mean;
        assert!(
            mean.abs() < 0.01 && (var - 1.0).abs() < 0.01,
            "mean {mean} var {var}"
        );
        // A Gaussian has 4.55 % beyond 2σ; Irwin–Hall(4) has about 3.9 %.
        let frac = beyond_2 as f64 / n as f64;
        assert!((0.03..0.05).contains(&frac), "{frac} beyond 2 sigma");
    }

    #[test]
    fn level_camera_rotation() {
        let r = camera_to_robot(0.0, 0.0);
        assert_eq!(r, [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]);
        // Looking down by 30°: the optical axis points forward and down.
        let r = camera_to_robot(30f64.to_radians(), 0.0);
        let axis = [r[0][2], r[1][2], r[2][2]];
        assert!((axis[0] - 30f64.to_radians().cos()).abs() < 1e-12);
        assert!((axis[2] + 30f64.to_radians().sin()).abs() < 1e-12);
        assert!(axis[1].abs() < 1e-12);
        // Roll about the optical axis keeps the heading.
        let r = camera_to_robot(0.2, 0.08);
        assert!(r[1][2].abs() < 1e-12);
    }
}
