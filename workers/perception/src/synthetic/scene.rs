//! The synthetic scene model: a camera pose and a list of upright objects on a floor, drawn from a
//! counter-based stream keyed by (seed, frame id). Everything here is in the robot frame (x forward, y left,
//! z up, origin on the floor under the camera, heading along the optical axis projected on the floor).

use std::f64::consts::{FRAC_PI_2, PI};

use super::{Archetype, ObjectKind, SyntheticParams};
use crate::rng::{Stream, key};

/// Stream ids under the (seed, frame) key.
pub(crate) const STREAM_SCENE: u64 = 0x5CE4E;
pub(crate) const STREAM_PIXELS: u64 = 0x919E1;

/// Gap left between placed objects (metres).
const OBJECT_GAP: f64 = 0.15;
/// Half size of the keep-out square around the robot at the origin (metres).
const ROBOT_KEEP_OUT: f64 = 0.45;
/// Wall thickness (metres).
const WALL_THICKNESS: f64 = 0.15;

/// An oriented rectangle on the floor.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Rect {
    pub centre: [f64; 2],
    /// Half extents along the rectangle's own axes (along `yaw`, and to its left).
    pub half: [f64; 2],
    pub yaw: f64,
}

impl Rect {
    fn axes(&self) -> [[f64; 2]; 2] {
        let (s, c) = self.yaw.sin_cos();
        [[c, s], [-s, c]]
    }

    /// Whether two rectangles come closer than `margin` (separating-axis test on the four edge normals).
    fn overlaps(&self, other: &Rect, margin: f64) -> bool {
        let (a, b) = (self.axes(), other.axes());
        let d = [
            other.centre[0] - self.centre[0],
            other.centre[1] - self.centre[1],
        ];
        for axis in [a[0], a[1], b[0], b[1]] {
            let proj = |r: &Rect, ax: &[[f64; 2]; 2]| {
                r.half[0] * dot2(ax[0], axis).abs() + r.half[1] * dot2(ax[1], axis).abs()
            };
            if dot2(d, axis).abs() > proj(self, &a) + proj(other, &b) + margin {
                return false;
            }
        }
        true
    }

    /// The point of the rectangle nearest to `p`.
    pub(crate) fn nearest_point(&self, p: [f64; 2]) -> [f64; 2] {
        let ax = self.axes();
        let d = [p[0] - self.centre[0], p[1] - self.centre[1]];
        let lf = dot2(d, ax[0]).clamp(-self.half[0], self.half[0]);
        let ll = dot2(d, ax[1]).clamp(-self.half[1], self.half[1]);
        [
            self.centre[0] + lf * ax[0][0] + ll * ax[1][0],
            self.centre[1] + lf * ax[0][1] + ll * ax[1][1],
        ]
    }
}

fn dot2(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

/// The solid a part is made of, in its local frame (parry's convention: the axis of cylinders and capsules
/// is local Y, which we map to robot z).
#[derive(Clone, Copy, Debug)]
pub(crate) enum PartShape {
    /// Half extents along (object forward, object left, up).
    Cuboid {
        half: [f64; 3],
    },
    Cylinder {
        radius: f64,
        half_height: f64,
    },
    /// `half_height` is that of the segment between the two sphere centres.
    Capsule {
        radius: f64,
        half_height: f64,
    },
}

/// One convex solid of an object, placed upright at `centre` (robot frame) with the object's yaw.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Part {
    pub shape: PartShape,
    pub centre: [f64; 3],
    pub yaw: f64,
    /// Index of the owning object in `Scene::objects`.
    pub object: u16,
}

impl Part {
    /// Half extents of the part's bounding box along (forward, left, up) of its own frame.
    pub(crate) fn bounding_half_extents(&self) -> [f64; 3] {
        match self.shape {
            PartShape::Cuboid { half } => half,
            PartShape::Cylinder {
                radius,
                half_height,
            } => [radius, radius, half_height],
            PartShape::Capsule {
                radius,
                half_height,
            } => [radius, radius, half_height + radius],
        }
    }
}

/// One object of the scene (a wall piece included).
#[derive(Clone, Debug)]
pub(crate) struct Object {
    pub kind: ObjectKind,
    /// Footprint on the floor.
    pub footprint: Rect,
    /// Whether the footprint is a disc of radius `footprint.half[0]` (cylinders, people).
    pub round: bool,
    /// Bottom and top heights (metres).
    pub z_range: [f64; 2],
    /// Linear RGB albedo in [0, 1].
    pub colour: [f32; 3],
}

/// A whole scene.
#[derive(Clone, Debug)]
pub(crate) struct Scene {
    pub archetype: Archetype,
    pub camera_height: f64,
    pub pitch: f64,
    pub roll: f64,
    pub objects: Vec<Object>,
    pub parts: Vec<Part>,
    /// Floor checker colours and tile size (metres).
    pub floor_colours: [[f32; 3]; 2],
    pub floor_tile: f64,
}

impl Scene {
    /// The scene of frame `id` of source `seed`: a pure function of its arguments.
    pub(crate) fn generate(seed: u64, id: u64, params: &SyntheticParams) -> Scene {
        let mut rng = Stream::new(key(&[seed, id, STREAM_SCENE]));
        let archetype = Archetype::ALL[rng.int(0, Archetype::ALL.len() as u32 - 1) as usize];
        let [h_lo, h_hi] = params.camera_height_range;
        let camera_height = rng.range(h_lo, h_hi);
        let [p_lo, p_hi] = params.pitch_range_deg;
        let pitch = rng.range(p_lo, p_hi).to_radians();
        let roll = rng
            .range(-params.roll_max_deg, params.roll_max_deg)
            .to_radians();
        let floor_palettes: [[[f32; 3]; 2]; 4] = [
            [[0.62, 0.62, 0.60], [0.48, 0.48, 0.47]], // grey tiles
            [[0.55, 0.40, 0.26], [0.47, 0.33, 0.21]], // wood
            [[0.36, 0.40, 0.46], [0.30, 0.33, 0.38]], // blue carpet tiles
            [[0.70, 0.67, 0.60], [0.60, 0.57, 0.50]], // linoleum
        ];
        let floor_colours = floor_palettes[rng.int(0, 3) as usize];
        let floor_tile = [0.5, 0.6, 1.0][rng.int(0, 2) as usize];
        let half_fov = params.hfov_deg.to_radians() / 2.0;
        let mut b = Builder {
            rng,
            half_fov,
            objects: Vec::new(),
        };
        match archetype {
            Archetype::OpenClutter => b.open_clutter(),
            Archetype::Corridor => b.corridor(),
            Archetype::Doorway => b.doorway(),
            Archetype::Crowd => b.crowd(),
            Archetype::RoomCorner => b.room_corner(),
        }
        let objects = b.objects;
        let mut parts = Vec::new();
        for (index, object) in objects.iter().enumerate() {
            push_parts(&mut parts, object, index as u16);
        }
        Scene {
            archetype,
            camera_height,
            pitch,
            roll,
            objects,
            parts,
            floor_colours,
            floor_tile,
        }
    }
}

/// Dimensions of one object before it is placed.
#[derive(Clone, Copy, Debug)]
struct Dims {
    kind: ObjectKind,
    /// Footprint length (along yaw) and width.
    length: f64,
    width: f64,
    height: f64,
    round: bool,
}

struct Builder {
    rng: Stream,
    half_fov: f64,
    objects: Vec<Object>,
}

impl Builder {
    fn dims(&mut self, kind: ObjectKind) -> Dims {
        let r = &mut self.rng;
        let (length, width, height, round) = match kind {
            ObjectKind::Box => {
                let s = r.range(0.3, 0.7);
                (s, s * r.range(0.7, 1.0), r.range(0.25, 0.7), false)
            }
            ObjectKind::Cabinet => (
                r.range(0.5, 1.2),
                r.range(0.4, 0.6),
                r.range(0.8, 2.0),
                false,
            ),
            ObjectKind::Chair => {
                let s = r.range(0.42, 0.52);
                (s, s, r.range(0.85, 1.0), false)
            }
            ObjectKind::Table => (
                r.range(0.8, 1.6),
                r.range(0.6, 0.9),
                r.range(0.72, 0.76),
                false,
            ),
            ObjectKind::TrashBin => {
                let d = 2.0 * r.range(0.15, 0.3);
                (d, d, r.range(0.4, 0.9), true)
            }
            ObjectKind::Pillar => {
                let d = 2.0 * r.range(0.15, 0.35);
                (d, d, 3.0, true)
            }
            ObjectKind::Person => {
                let d = 2.0 * r.range(0.2, 0.28);
                (d, d, r.range(1.5, 1.95), true)
            }
            ObjectKind::Wall => (1.0, WALL_THICKNESS, 2.7, false),
        };
        Dims {
            kind,
            length,
            width,
            height,
            round,
        }
    }

    fn colour(&mut self, kind: ObjectKind) -> [f32; 3] {
        let palette: &[[f32; 3]] = match kind {
            ObjectKind::Box => &[[0.66, 0.50, 0.32], [0.58, 0.44, 0.28], [0.72, 0.58, 0.40]],
            ObjectKind::Cabinet => &[
                [0.55, 0.58, 0.62],
                [0.75, 0.72, 0.64],
                [0.30, 0.38, 0.50],
                [0.62, 0.45, 0.30],
            ],
            ObjectKind::Chair => &[
                [0.70, 0.15, 0.12],
                [0.15, 0.25, 0.60],
                [0.12, 0.12, 0.13],
                [0.20, 0.50, 0.30],
            ],
            ObjectKind::Table => &[[0.55, 0.38, 0.22], [0.85, 0.85, 0.82], [0.35, 0.25, 0.18]],
            ObjectKind::TrashBin => &[
                [0.20, 0.45, 0.25],
                [0.45, 0.47, 0.50],
                [0.15, 0.30, 0.60],
                [0.80, 0.65, 0.15],
            ],
            ObjectKind::Pillar => &[[0.72, 0.72, 0.70], [0.80, 0.78, 0.74]],
            ObjectKind::Person => &[
                [0.80, 0.20, 0.20],
                [0.20, 0.35, 0.70],
                [0.15, 0.15, 0.18],
                [0.85, 0.80, 0.30],
                [0.35, 0.60, 0.35],
                [0.60, 0.40, 0.65],
            ],
            ObjectKind::Wall => &[
                [0.85, 0.84, 0.80],
                [0.78, 0.82, 0.85],
                [0.86, 0.80, 0.72],
                [0.80, 0.83, 0.78],
            ],
        };
        let base = palette[self.rng.int(0, palette.len() as u32 - 1) as usize];
        let jitter = self.rng.range(0.9, 1.1) as f32;
        base.map(|c| (c * jitter).min(1.0))
    }

    /// Whether a footprint keeps clear of the robot and of every object so far.
    fn is_clear(&self, rect: &Rect) -> bool {
        let robot = Rect {
            centre: [0.0, 0.0],
            half: [ROBOT_KEEP_OUT, ROBOT_KEEP_OUT],
            yaw: 0.0,
        };
        if rect.overlaps(&robot, 0.0) {
            return false;
        }
        self.objects.iter().all(|o| {
            let margin = if o.kind == ObjectKind::Wall {
                0.01
            } else {
                OBJECT_GAP
            };
            !rect.overlaps(&o.footprint, margin)
        })
    }

    /// Places an object if its footprint is clear; returns whether it was placed.
    fn place(&mut self, dims: Dims, centre: [f64; 2], yaw: f64) -> bool {
        let half = if dims.round {
            [dims.length / 2.0, dims.length / 2.0]
        } else {
            [dims.length / 2.0, dims.width / 2.0]
        };
        let footprint = Rect {
            centre,
            half,
            yaw: if dims.round { 0.0 } else { yaw },
        };
        if !self.is_clear(&footprint) {
            return false;
        }
        let colour = self.colour(dims.kind);
        self.objects.push(Object {
            kind: dims.kind,
            footprint,
            round: dims.round,
            z_range: [0.0, dims.height],
            colour,
        });
        true
    }

    /// Tries a few random positions from `sample` for an object of `kind`; returns whether it was placed.
    fn place_sampled(
        &mut self,
        kind: ObjectKind,
        mut sample: impl FnMut(&mut Stream, &Dims) -> ([f64; 2], f64),
    ) -> bool {
        let dims = self.dims(kind);
        for _ in 0..24 {
            let (centre, yaw) = sample(&mut self.rng, &dims);
            if self.place(dims, centre, yaw) {
                return true;
            }
        }
        false
    }

    /// A position `d` metres ahead at a bearing mostly inside the field of view.
    fn ahead(rng: &mut Stream, half_fov: f64, d_lo: f64, d_hi: f64) -> [f64; 2] {
        let spread = if rng.chance(0.15) { 1.25 } else { 0.85 };
        let bearing = rng.range(-spread, spread) * half_fov;
        let d = rng.range(d_lo, d_hi);
        [d * bearing.cos(), d * bearing.sin()]
    }

    fn random_kind(&mut self, weights: &[(ObjectKind, f64)]) -> ObjectKind {
        let w: Vec<f64> = weights.iter().map(|&(_, w)| w).collect();
        weights[self.rng.weighted(&w)].0
    }

    fn wall(
        &mut self,
        centre: [f64; 2],
        yaw: f64,
        length: f64,
        z_range: [f64; 2],
        colour: [f32; 3],
    ) {
        let footprint = Rect {
            centre,
            half: [length / 2.0, WALL_THICKNESS / 2.0],
            yaw,
        };
        self.objects.push(Object {
            kind: ObjectKind::Wall,
            footprint,
            round: false,
            z_range,
            colour,
        });
    }

    /// Scatters objects ahead, then puts a few behind others (partial occlusion).
    fn scatter(&mut self, n: u32, d_lo: f64, d_hi: f64, weights: &[(ObjectKind, f64)]) {
        let half_fov = self.half_fov;
        for _ in 0..n {
            let kind = self.random_kind(weights);
            if kind == ObjectKind::Table && self.rng.chance(0.7) {
                self.table_with_chairs(d_lo.max(1.8), d_hi);
                continue;
            }
            self.place_sampled(kind, |r, _| {
                (Self::ahead(r, half_fov, d_lo, d_hi), r.range(-PI, PI))
            });
        }
        let occluders: Vec<[f64; 2]> = self
            .objects
            .iter()
            .filter(|o| o.kind != ObjectKind::Wall)
            .map(|o| o.footprint.centre)
            .collect();
        for c in occluders {
            if !self.rng.chance(0.35) {
                continue;
            }
            let kind = self.random_kind(weights);
            let (d0, bearing) = (c[0].hypot(c[1]), c[1].atan2(c[0]));
            self.place_sampled(kind, |r, _| {
                let d = d0 + r.range(1.0, 3.0);
                let b = bearing + r.range(-0.08, 0.08);
                ([d * b.cos(), d * b.sin()], r.range(-PI, PI))
            });
        }
    }

    /// A table with one to three chairs at its sides, facing it.
    fn table_with_chairs(&mut self, d_lo: f64, d_hi: f64) {
        let dims = self.dims(ObjectKind::Table);
        let half_fov = self.half_fov;
        let mut placed = None;
        for _ in 0..24 {
            let c = Self::ahead(&mut self.rng, half_fov, d_lo, d_hi);
            let yaw = self.rng.range(-PI, PI);
            if self.place(dims, c, yaw) {
                placed = Some((c, yaw));
                break;
            }
        }
        let Some((c, yaw)) = placed else { return };
        let n_chairs = self.rng.int(1, 3);
        let sides = [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)];
        let first = self.rng.int(0, 3) as usize;
        for k in 0..n_chairs as usize {
            let (sf, sl) = sides[(first + k) % 4];
            let chair = self.dims(ObjectKind::Chair);
            // Chair centre just outside the table edge on that side, facing the table (chair "forward" is
            // the direction its occupant looks, its back is at −forward).
            let reach_f = dims.length / 2.0 + chair.length / 2.0 + 0.2;
            let reach_l = dims.width / 2.0 + chair.length / 2.0 + 0.2;
            let (s, co) = yaw.sin_cos();
            let off = [sf * reach_f, sl * reach_l];
            let centre = [
                c[0] + off[0] * co - off[1] * s,
                c[1] + off[0] * s + off[1] * co,
            ];
            let facing = (c[1] - centre[1]).atan2(c[0] - centre[0]) + self.rng.range(-0.3, 0.3);
            self.place(chair, centre, facing);
        }
    }

    fn open_clutter(&mut self) {
        if self.rng.chance(0.5) {
            let x = self.rng.range(9.0, 16.0);
            let yaw = FRAC_PI_2 + self.rng.range(-0.25, 0.25);
            let height = self.rng.range(2.5, 3.5);
            let colour = self.colour(ObjectKind::Wall);
            let y = self.rng.range(-2.0, 2.0);
            self.wall([x, y], yaw, 40.0, [0.0, height], colour);
        }
        let n = self.rng.int(4, 9);
        self.scatter(
            n,
            1.0,
            9.0,
            &[
                (ObjectKind::Box, 2.0),
                (ObjectKind::Cabinet, 1.5),
                (ObjectKind::Chair, 2.0),
                (ObjectKind::Table, 1.0),
                (ObjectKind::TrashBin, 1.5),
                (ObjectKind::Pillar, 1.0),
                (ObjectKind::Person, 1.5),
            ],
        );
    }

    fn corridor(&mut self) {
        let width = self.rng.range(1.8, 3.6);
        let psi = self.rng.range(-0.2, 0.2);
        let offset = self.rng.range(-0.3, 0.3) * width;
        let height = self.rng.range(2.4, 3.2);
        let a = [psi.cos(), psi.sin()];
        let n = [-psi.sin(), psi.cos()];
        let q = [offset * n[0], offset * n[1]];
        // The centreline passes through q, `offset` to the side of the camera (clamped so the camera keeps
        // at least 0.45 m from each wall).
        let at = |s: f64, l: f64| [q[0] + s * a[0] + l * n[0], q[1] + s * a[1] + l * n[1]];
        let colour = self.colour(ObjectKind::Wall);
        for side in [-1.0, 1.0] {
            self.wall(
                at(12.0, side * (width + WALL_THICKNESS) / 2.0),
                psi,
                40.0,
                [0.0, height],
                colour,
            );
        }
        if self.rng.chance(0.4) {
            let s_end = self.rng.range(9.0, 18.0);
            self.wall(
                at(s_end, 0.0),
                psi + FRAC_PI_2,
                width + 2.0 * WALL_THICKNESS,
                [0.0, height],
                colour,
            );
        }
        // Furniture along the walls.
        let n_side = self.rng.int(1, 4);
        for _ in 0..n_side {
            let kind = self.random_kind(&[
                (ObjectKind::Cabinet, 2.0),
                (ObjectKind::TrashBin, 1.0),
                (ObjectKind::Box, 1.0),
            ]);
            self.place_sampled(kind, |r, d| {
                let side = if r.chance(0.5) { 1.0 } else { -1.0 };
                let s = r.range(1.5, 12.0);
                (at(s, side * (width / 2.0 - d.width / 2.0 - 0.03)), psi)
            });
        }
        // People (and the odd bin) in the middle.
        let n_mid = self.rng.int(1, 4);
        for _ in 0..n_mid {
            let kind = if self.rng.chance(0.8) {
                ObjectKind::Person
            } else {
                ObjectKind::Box
            };
            self.place_sampled(kind, |r, d| {
                let s = r.range(1.5, 10.0);
                let l = r.range(-1.0, 1.0) * (width / 2.0 - d.length / 2.0 - 0.1).max(0.0);
                (at(s, l), psi + r.range(-PI, PI))
            });
        }
    }

    fn doorway(&mut self) {
        let dist = self.rng.range(2.5, 6.0);
        let bearing = self.rng.range(-0.3, 0.3) * self.half_fov;
        let psi = FRAC_PI_2 + bearing + self.rng.range(-0.35, 0.35); // the wall runs left-right
        let gap = self.rng.range(0.9, 1.8);
        let gap_at = self.rng.range(-1.2, 1.2);
        let height = self.rng.range(2.4, 3.0);
        let door_height = self.rng.range(2.0, 2.2).min(height - 0.1);
        let p0 = [dist * bearing.cos(), dist * bearing.sin()];
        let a = [psi.cos(), psi.sin()];
        let at = |s: f64| [p0[0] + s * a[0], p0[1] + s * a[1]];
        let colour = self.colour(ObjectKind::Wall);
        let piece = 15.0;
        self.wall(
            at(gap_at + gap / 2.0 + piece / 2.0),
            psi,
            piece,
            [0.0, height],
            colour,
        );
        self.wall(
            at(gap_at - gap / 2.0 - piece / 2.0),
            psi,
            piece,
            [0.0, height],
            colour,
        );
        self.wall(at(gap_at), psi, gap, [door_height, height], colour);
        // Something in front of the wall, and things behind it seen through the door.
        let weights = [
            (ObjectKind::Box, 1.5),
            (ObjectKind::Chair, 1.5),
            (ObjectKind::Cabinet, 1.0),
            (ObjectKind::TrashBin, 1.0),
            (ObjectKind::Person, 2.0),
        ];
        let n_front = self.rng.int(0, 2);
        let half_fov = self.half_fov;
        for _ in 0..n_front {
            let kind = self.random_kind(&weights);
            self.place_sampled(kind, |r, _| {
                (
                    Self::ahead(r, half_fov, 1.0, (dist - 0.6).max(1.2)),
                    r.range(-PI, PI),
                )
            });
        }
        let g = at(gap_at);
        let (gd, gb) = (g[0].hypot(g[1]), g[1].atan2(g[0]));
        let n_behind = self.rng.int(2, 4);
        for _ in 0..n_behind {
            let kind = self.random_kind(&weights);
            self.place_sampled(kind, |r, _| {
                let d = gd + r.range(0.8, 5.0);
                let b = gb + r.range(-0.8, 0.8) * (gap / 2.0) / gd;
                ([d * b.cos(), d * b.sin()], r.range(-PI, PI))
            });
        }
    }

    fn crowd(&mut self) {
        let n = self.rng.int(4, 10);
        let half_fov = self.half_fov;
        for _ in 0..n {
            self.place_sampled(ObjectKind::Person, |r, _| {
                (Self::ahead(r, half_fov, 1.5, 9.0), r.range(-PI, PI))
            });
        }
        let n_other = self.rng.int(0, 2);
        for _ in 0..n_other {
            let kind = if self.rng.chance(0.5) {
                ObjectKind::Pillar
            } else {
                ObjectKind::TrashBin
            };
            self.place_sampled(kind, |r, _| (Self::ahead(r, half_fov, 1.5, 9.0), 0.0));
        }
    }

    fn room_corner(&mut self) {
        let dist = self.rng.range(3.5, 7.5);
        let bearing = self.rng.range(-0.4, 0.4) * self.half_fov;
        let corner = [dist * bearing.cos(), dist * bearing.sin()];
        let back = bearing + PI; // direction from the corner toward the camera
        let jitter = self.rng.range(-0.35, 0.35);
        let dir_a = back + PI / 4.0 + jitter;
        let dir_b = back - PI / 4.0 + jitter;
        let ua = [dir_a.cos(), dir_a.sin()];
        let ub = [dir_b.cos(), dir_b.sin()];
        let height = self.rng.range(2.4, 3.2);
        let colour = self.colour(ObjectKind::Wall);
        let length = 12.0;
        let t = WALL_THICKNESS;
        // Wall A runs from the corner along ua, wall B along ub; each is pushed out of the room (away from
        // the other wall's direction) by half its thickness and overlaps the corner by one thickness.
        let centre_a = [
            corner[0] + ua[0] * (length / 2.0 - t) - ub[0] * t / 2.0,
            corner[1] + ua[1] * (length / 2.0 - t) - ub[1] * t / 2.0,
        ];
        let centre_b = [
            corner[0] + ub[0] * (length / 2.0 - t) - ua[0] * t / 2.0,
            corner[1] + ub[1] * (length / 2.0 - t) - ua[1] * t / 2.0,
        ];
        self.wall(centre_a, dir_a, length, [0.0, height], colour);
        self.wall(centre_b, dir_b, length, [0.0, height], colour);
        // Furniture against the walls.
        let n_wall = self.rng.int(1, 3);
        for _ in 0..n_wall {
            let kind = self.random_kind(&[
                (ObjectKind::Cabinet, 2.0),
                (ObjectKind::Box, 1.0),
                (ObjectKind::TrashBin, 1.0),
            ]);
            self.place_sampled(kind, |r, d| {
                let (u, w, yaw) = if r.chance(0.5) {
                    (ua, ub, dir_a)
                } else {
                    (ub, ua, dir_b)
                };
                let s = r.range(0.2 + d.length / 2.0, 4.5);
                let l = d.width / 2.0 + 0.03;
                (
                    [
                        corner[0] + u[0] * s + w[0] * l,
                        corner[1] + u[1] * s + w[1] * l,
                    ],
                    yaw,
                )
            });
        }
        // A table with chairs, and loose items, in the room.
        if self.rng.chance(0.6) {
            self.table_with_chairs(1.8, (dist - 1.0).max(2.0));
        }
        let n_loose = self.rng.int(1, 3);
        let half_fov = self.half_fov;
        for _ in 0..n_loose {
            let kind = self.random_kind(&[
                (ObjectKind::Chair, 1.0),
                (ObjectKind::Box, 1.0),
                (ObjectKind::Person, 1.0),
                (ObjectKind::TrashBin, 0.5),
            ]);
            self.place_sampled(kind, |r, _| {
                (Self::ahead(r, half_fov, 1.0, dist - 0.5), r.range(-PI, PI))
            });
        }
    }
}

/// Appends the convex parts of `object`.
fn push_parts(parts: &mut Vec<Part>, object: &Object, index: u16) {
    let fp = &object.footprint;
    let yaw = fp.yaw;
    let (s, c) = yaw.sin_cos();
    let at = |f: f64, l: f64, z: f64| {
        [
            fp.centre[0] + f * c - l * s,
            fp.centre[1] + f * s + l * c,
            z,
        ]
    };
    let [z0, z1] = object.z_range;
    let height = z1 - z0;
    let mut push = |shape: PartShape, centre: [f64; 3]| {
        parts.push(Part {
            shape,
            centre,
            yaw,
            object: index,
        })
    };
    match object.kind {
        ObjectKind::Box | ObjectKind::Cabinet | ObjectKind::Wall => {
            push(
                PartShape::Cuboid {
                    half: [fp.half[0], fp.half[1], height / 2.0],
                },
                at(0.0, 0.0, z0 + height / 2.0),
            );
        }
        ObjectKind::TrashBin | ObjectKind::Pillar => {
            push(
                PartShape::Cylinder {
                    radius: fp.half[0],
                    half_height: height / 2.0,
                },
                at(0.0, 0.0, z0 + height / 2.0),
            );
        }
        ObjectKind::Person => {
            let radius = fp.half[0];
            push(
                PartShape::Capsule {
                    radius,
                    half_height: height / 2.0 - radius,
                },
                at(0.0, 0.0, z0 + height / 2.0),
            );
        }
        ObjectKind::Chair => {
            let (hf, hl) = (fp.half[0], fp.half[1]);
            let seat_top = 0.46_f64.min(height - 0.2);
            let seat_thickness = 0.05;
            let leg = 0.035 / 2.0;
            let back_thickness = 0.04 / 2.0;
            push(
                PartShape::Cuboid {
                    half: [hf, hl, seat_thickness / 2.0],
                },
                at(0.0, 0.0, seat_top - seat_thickness / 2.0),
            );
            let leg_half = (seat_top - seat_thickness) / 2.0;
            for (sf, sl) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
                push(
                    PartShape::Cuboid {
                        half: [leg, leg, leg_half],
                    },
                    at(sf * (hf - leg), sl * (hl - leg), leg_half),
                );
            }
            let back_half = (height - seat_top) / 2.0;
            push(
                PartShape::Cuboid {
                    half: [back_thickness, hl, back_half],
                },
                at(-(hf - back_thickness), 0.0, seat_top + back_half),
            );
        }
        ObjectKind::Table => {
            let (hf, hl) = (fp.half[0], fp.half[1]);
            let top_thickness = 0.04;
            let leg = 0.05 / 2.0;
            push(
                PartShape::Cuboid {
                    half: [hf, hl, top_thickness / 2.0],
                },
                at(0.0, 0.0, height - top_thickness / 2.0),
            );
            let leg_half = (height - top_thickness) / 2.0;
            for (sf, sl) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
                push(
                    PartShape::Cuboid {
                        half: [leg, leg, leg_half],
                    },
                    at(sf * (hf - 0.06), sl * (hl - 0.06), leg_half),
                );
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rect_overlap_and_nearest_point() {
        let a = Rect {
            centre: [0.0, 0.0],
            half: [1.0, 0.5],
            yaw: 0.0,
        };
        let b = Rect {
            centre: [2.2, 0.0],
            half: [1.0, 0.5],
            yaw: 0.0,
        };
        assert!(!a.overlaps(&b, 0.1));
        assert!(a.overlaps(&b, 0.3));
        let rotated = Rect {
            centre: [1.6, 0.0],
            half: [1.0, 0.1],
            yaw: FRAC_PI_2,
        };
        assert!(!a.overlaps(&rotated, 0.0)); // its x extent is ±0.1 around 1.6
        let n = a.nearest_point([3.0, 2.0]);
        assert!((n[0] - 1.0).abs() < 1e-12 && (n[1] - 0.5).abs() < 1e-12);
    }

    #[test]
    fn scenes_keep_objects_apart_and_clear_of_the_robot() {
        let params = SyntheticParams::default();
        for id in 0..60 {
            let scene = Scene::generate(3, id, &params);
            let robot = Rect {
                centre: [0.0, 0.0],
                half: [ROBOT_KEEP_OUT, ROBOT_KEEP_OUT],
                yaw: 0.0,
            };
            for (i, o) in scene.objects.iter().enumerate() {
                assert!(
                    !o.footprint.overlaps(&robot, 0.0),
                    "frame {id} object {i} on the robot"
                );
                if o.kind == ObjectKind::Wall {
                    continue;
                }
                for (j, p) in scene.objects.iter().enumerate().skip(i + 1) {
                    if p.kind != ObjectKind::Wall {
                        assert!(
                            !o.footprint.overlaps(&p.footprint, 0.1),
                            "frame {id}: objects {i} and {j} overlap"
                        );
                    }
                }
            }
        }
    }
}
