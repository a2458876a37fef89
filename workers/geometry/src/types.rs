//! The data types every other crate sees: point maps, grids, planes, levelling.
//!
//! Units are metres and radians. The camera frame is OpenCV's (x right, y down, z forward). The robot frame
//! is x forward, y left, z up, with its origin on the floor under the camera and heading 0 along the optical
//! axis projected on the floor. Grids are stored with the x index first (`data[ix * ny + iy]`), the
//! convention of `shared/reference/mppi/common.py`, and cell `(ix, iy)` has its centre at
//! `origin + (i + 0.5) * resolution`.

/// An organised H×W point map in the camera frame, borrowed (from a `Vec`, or from shared memory).
///
/// A point is valid when the mask (if any) is non-zero at its pixel and all three coordinates are finite;
/// non-finite points are invalid whatever the mask says.
#[derive(Clone, Copy, Debug)]
pub struct PointMap<'a> {
    width: usize,
    height: usize,
    points: &'a [[f32; 3]],
    mask: Option<&'a [u8]>,
}

impl<'a> PointMap<'a> {
    /// A view over `points` (row-major, pixel `(u, v)` at index `v * width + u`) and an optional mask of
    /// the same length. Fails when the lengths do not match `width * height`.
    pub fn new(
        width: usize,
        height: usize,
        points: &'a [[f32; 3]],
        mask: Option<&'a [u8]>,
    ) -> Result<Self, crate::GeometryError> {
        let expected = width
            .checked_mul(height)
            .ok_or(crate::GeometryError::ShapeMismatch {
                what: "points",
                expected: usize::MAX,
                actual: points.len(),
            })?;
        if points.len() != expected {
            return Err(crate::GeometryError::ShapeMismatch {
                what: "points",
                expected,
                actual: points.len(),
            });
        }
        if let Some(mask) = mask
            && mask.len() != expected
        {
            return Err(crate::GeometryError::ShapeMismatch {
                what: "mask",
                expected,
                actual: mask.len(),
            });
        }
        Ok(Self {
            width,
            height,
            points,
            mask,
        })
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    /// Number of pixels (`width * height`).
    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    pub fn points(&self) -> &'a [[f32; 3]] {
        self.points
    }

    pub fn mask(&self) -> Option<&'a [u8]> {
        self.mask
    }

    /// Whether pixel `i` (row-major index) holds a usable point.
    #[inline]
    pub fn is_valid(&self, i: usize) -> bool {
        let p = self.points[i];
        self.mask.is_none_or(|m| m[i] != 0)
            && p[0].is_finite()
            && p[1].is_finite()
            && p[2].is_finite()
    }

    /// The point at pixel `i` if it is valid.
    #[inline]
    pub fn get(&self, i: usize) -> Option<[f32; 3]> {
        if self.is_valid(i) {
            Some(self.points[i])
        } else {
            None
        }
    }
}

/// The extent and resolution of a BEV grid in the robot frame.
///
/// Cell `(ix, iy)` covers `[origin_x + ix * res, origin_x + (ix + 1) * res) × [origin_y + iy * res, …)`
/// and is stored at `ix * ny + iy`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridSpec {
    /// Number of cells along robot x (forward).
    pub nx: usize,
    /// Number of cells along robot y (left).
    pub ny: usize,
    /// Cell edge in metres.
    pub resolution: f32,
    /// Robot-frame x of the grid's lower edge (metres).
    pub origin_x: f32,
    /// Robot-frame y of the grid's lower edge (metres).
    pub origin_y: f32,
}

impl Default for GridSpec {
    /// x ∈ [0, 10] m, y ∈ [−5, 5] m, 0.05 m cells: the reference MPPI map's grid.
    fn default() -> Self {
        Self {
            nx: 200,
            ny: 200,
            resolution: 0.05,
            origin_x: 0.0,
            origin_y: -5.0,
        }
    }
}

impl GridSpec {
    pub fn len(&self) -> usize {
        self.nx * self.ny
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    #[inline]
    pub fn index(&self, ix: usize, iy: usize) -> usize {
        ix * self.ny + iy
    }

    /// Centre of cell `(ix, iy)` in the robot frame.
    #[inline]
    pub fn cell_centre(&self, ix: usize, iy: usize) -> [f32; 2] {
        [
            self.origin_x + (ix as f32 + 0.5) * self.resolution,
            self.origin_y + (iy as f32 + 0.5) * self.resolution,
        ]
    }

    /// The cell holding point `(x, y)`, or `None` outside the half-open grid extent.
    #[inline]
    pub fn cell_of(&self, x: f32, y: f32) -> Option<(usize, usize)> {
        let fx = (x - self.origin_x) / self.resolution;
        let fy = (y - self.origin_y) / self.resolution;
        if !(fx >= 0.0 && fy >= 0.0) {
            return None;
        }
        let (ix, iy) = (fx as usize, fy as usize);
        (ix < self.nx && iy < self.ny).then_some((ix, iy))
    }

    /// Whether `(x, y)` lies in the closed domain `[x0, x0 + nx·res] × [y0, y0 + ny·res]` (the ESDF domain
    /// Ω of the paper's metrics and of the planner's validity test).
    #[inline]
    pub fn contains(&self, x: f64, y: f64) -> bool {
        let (x0, y0, res) = (
            self.origin_x as f64,
            self.origin_y as f64,
            self.resolution as f64,
        );
        x >= x0 && x <= x0 + self.nx as f64 * res && y >= y0 && y <= y0 + self.ny as f64 * res
    }
}

/// A dense grid with its spec; `data[spec.index(ix, iy)]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Grid<T> {
    pub spec: GridSpec,
    pub data: Vec<T>,
}

impl<T: Clone> Grid<T> {
    pub fn filled(spec: GridSpec, value: T) -> Self {
        Self {
            spec,
            data: vec![value; spec.len()],
        }
    }
}

impl<T: Copy> Grid<T> {
    #[inline]
    pub fn at(&self, ix: usize, iy: usize) -> T {
        self.data[self.spec.index(ix, iy)]
    }
}

/// Visibility class of a BEV cell, as stored in a class grid (`Grid<u8>`).
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CellClass {
    /// Observed free space (𝒳_free).
    Free = 0,
    /// Holds observed obstacle points (𝒳_occ).
    Occupied = 1,
    /// Never observed (𝒳_unk).
    Unknown = 2,
}

impl CellClass {
    pub fn from_u8(v: u8) -> Option<Self> {
        match v {
            0 => Some(Self::Free),
            1 => Some(Self::Occupied),
            2 => Some(Self::Unknown),
            _ => None,
        }
    }
}

/// Signed ESDF in metres (positive in known free space), on cell centres.
pub type Esdf = Grid<f32>;

/// Free / occupied / unknown classes (`CellClass as u8`).
pub type ClassGrid = Grid<u8>;

impl Grid<f32> {
    /// Bilinear lookup on cell centres with the reference convention (`common.py`): inside the closed
    /// domain, `fx = (x − x0)/res − 0.5` clamped to `[0, nx − 1]`, `i0 = min(floor(fx), nx − 2)`, and the
    /// blend of the four neighbouring centres; `None` outside the domain. Evaluated in f64.
    pub fn bilinear(&self, x: f64, y: f64) -> Option<f64> {
        let s = &self.spec;
        if !s.contains(x, y) || s.nx < 2 || s.ny < 2 {
            return None;
        }
        let res = s.resolution as f64;
        let fx = ((x - s.origin_x as f64) / res - 0.5).clamp(0.0, (s.nx - 1) as f64);
        let fy = ((y - s.origin_y as f64) / res - 0.5).clamp(0.0, (s.ny - 1) as f64);
        let i0 = (fx.floor() as usize).min(s.nx - 2);
        let j0 = (fy.floor() as usize).min(s.ny - 2);
        let tx = fx - i0 as f64;
        let ty = fy - j0 as f64;
        let v = |i: usize, j: usize| self.data[s.index(i, j)] as f64;
        Some(
            v(i0, j0) * (1.0 - tx) * (1.0 - ty)
                + v(i0, j0 + 1) * (1.0 - tx) * ty
                + v(i0 + 1, j0) * tx * (1.0 - ty)
                + v(i0 + 1, j0 + 1) * tx * ty,
        )
    }
}

/// The floor plane in the camera frame: `normal · p + offset = 0` on the plane, with `normal` a unit vector
/// pointing from the floor toward the camera (so `offset` > 0 is the camera height).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroundPlane {
    pub normal: [f64; 3],
    pub offset: f64,
    /// Inliers of the refined plane among all valid points.
    pub n_inliers: usize,
    /// `n_inliers / n_valid`.
    pub inlier_ratio: f64,
    /// RMS point-to-plane distance of the inliers (metres).
    pub rms_residual: f64,
}

/// The rigid transform camera → robot frame and the camera pose it implies.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Leveling {
    /// Row-major rotation `R` with `p_robot = R · p_cam + t`.
    pub rotation: [[f64; 3]; 3],
    pub translation: [f64; 3],
    /// Camera height above the floor (metres).
    pub camera_height: f64,
    /// Camera pitch (radians, positive = looking down).
    pub pitch: f64,
    /// Camera roll about the optical axis (radians).
    pub roll: f64,
}

impl Leveling {
    /// Moves a camera-frame point into the robot frame.
    #[inline]
    pub fn to_robot(&self, p: [f32; 3]) -> [f32; 3] {
        let r = &self.rotation;
        let t = &self.translation;
        let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
        [
            (r[0][0] * x + r[0][1] * y + r[0][2] * z + t[0]) as f32,
            (r[1][0] * x + r[1][1] * y + r[1][2] * z + t[1]) as f32,
            (r[2][0] * x + r[2][1] * y + r[2][2] * z + t[2]) as f32,
        ]
    }
}

/// Counts of the three visibility classes in a class grid.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CellCounts {
    pub free: usize,
    pub occupied: usize,
    pub unknown: usize,
}
