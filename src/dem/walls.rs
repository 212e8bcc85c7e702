//! Walls: solids bounding the particles, each given by a signed distance (positive on the
//! particle side) and the outward unit normal (pointing into the particle side).
//!
//! A sphere of radius r at distance d from a wall overlaps it by `δ = r - d` when `d < r`; the
//! contact normal is the wall normal at the centre, which is exact for planes and, for a smooth
//! SDF, the direction to the closest surface point. The geometry module's SDF plugs in through
//! [`WallSdf`]; STL surfaces will come through the same trait (signed-distance grid or BVH).

use std::fmt;
use std::sync::Arc;

use crate::Vec3;

/// Signed distance to a wall surface and the unit normal pointing to the particle side.
pub trait WallSdf: Send + Sync {
    fn distance_and_normal(&self, p: &Vec3) -> (f64, Vec3);
}

/// Any closure `|p| (distance, normal)` is a wall (so the geometry module's SDF plugs in as
/// `WallShape::Sdf(Arc::new(move |p: &Vec3| sdf.distance_and_normal(p)))`).
impl<F> WallSdf for F
where
    F: Fn(&Vec3) -> (f64, Vec3) + Send + Sync,
{
    fn distance_and_normal(&self, p: &Vec3) -> (f64, Vec3) {
        self(p)
    }
}

/// Wall geometry: the closed set of shapes the kernels know, plus any SDF.
#[derive(Clone)]
pub enum WallShape {
    /// Infinite plane through `point` with unit normal `normal` towards the particles.
    Plane { point: Vec3, normal: Vec3 },
    /// Any signed-distance function (from the geometry module, a voxel SDF, ...).
    Sdf(Arc<dyn WallSdf>),
}

impl fmt::Debug for WallShape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            WallShape::Plane { point, normal } => f
                .debug_struct("Plane")
                .field("point", point)
                .field("normal", normal)
                .finish(),
            WallShape::Sdf(_) => f.write_str("Sdf(..)"),
        }
    }
}

impl WallShape {
    /// A plane; `normal` is normalised here.
    pub fn plane(point: Vec3, normal: Vec3) -> Self {
        WallShape::Plane {
            point,
            normal: normal.normalize(),
        }
    }

    #[inline]
    pub fn distance_and_normal(&self, p: &Vec3) -> (f64, Vec3) {
        match self {
            WallShape::Plane { point, normal } => ((p - point).dot(normal), *normal),
            WallShape::Sdf(sdf) => sdf.distance_and_normal(p),
        }
    }
}

/// One wall with its material index (into the material table), possibly translating at constant
/// velocity (a dose protector, a conveyor): the shape is evaluated at `p - displacement_m`, and
/// the contact sees the wall surface moving at `velocity_m_s`.
#[derive(Clone, Debug)]
pub struct Wall {
    pub shape: WallShape,
    pub material: usize,
    pub velocity_m_s: Vec3,
    /// Translation since the shape was defined (m); advanced by [`WallSet::advance`].
    pub displacement_m: Vec3,
}

impl Wall {
    #[inline]
    pub fn distance_and_normal(&self, p: &Vec3) -> (f64, Vec3) {
        self.shape.distance_and_normal(&(p - self.displacement_m))
    }
}

/// The walls of a scene. Index in this list is the wall's identity in the contact history.
#[derive(Clone, Debug, Default)]
pub struct WallSet {
    pub walls: Vec<Wall>,
}

impl WallSet {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn push(&mut self, shape: WallShape, material: usize) -> usize {
        self.push_moving(shape, material, Vec3::zeros())
    }

    /// A wall translating at `velocity_m_s`.
    pub fn push_moving(&mut self, shape: WallShape, material: usize, velocity_m_s: Vec3) -> usize {
        self.walls.push(Wall {
            shape,
            material,
            velocity_m_s,
            displacement_m: Vec3::zeros(),
        });
        self.walls.len() - 1
    }

    /// Moves every wall by `velocity dt`. Velocity Verlet evaluates forces at the end of the
    /// step, so call this *before* [`DemPipeline::step`](super::DemPipeline::step) with the same dt.
    pub fn advance(&mut self, dt_s: f64) {
        for w in &mut self.walls {
            w.displacement_m += w.velocity_m_s * dt_s;
        }
    }

    /// The six inner faces of the axis-aligned box `[lo, hi]`.
    pub fn closed_box(lo: Vec3, hi: Vec3, material: usize) -> Self {
        let mut w = Self::new();
        for axis in 0..3 {
            let mut n = Vec3::zeros();
            n[axis] = 1.0;
            w.push(WallShape::plane(lo, n), material);
            w.push(WallShape::plane(hi, -n), material);
        }
        w
    }

    pub fn len(&self) -> usize {
        self.walls.len()
    }

    pub fn is_empty(&self) -> bool {
        self.walls.is_empty()
    }
}

/// A signed distance sampled on a uniform grid (the route for STL walls: the geometry module
/// voxelises the surface into such a grid), interpolated trilinearly; the normal is the
/// normalised gradient of the trilinear interpolant. Outside the grid the distance is +∞ (no
/// contact): the grid must cover every centre position where a contact can occur, i.e. the wall
/// band widened by the largest radius. Interpolation error of the distance ~ h²/(8 ρ) for a
/// surface of curvature radius ρ: choose h so that it stays well below the contact overlaps.
#[derive(Clone, Debug, PartialEq)]
pub struct SampledSdf {
    origin: Vec3,
    spacing_m: f64,
    dims: [usize; 3],
    /// `values[(k * ny + j) * nx + i]` at `origin + h (i, j, k)`.
    values: Vec<f64>,
}

impl SampledSdf {
    /// Samples `sdf` at the nodes of a grid of spacing `spacing_m` covering `[lo, hi]`.
    pub fn from_fn(lo: Vec3, hi: Vec3, spacing_m: f64, sdf: impl Fn(&Vec3) -> f64) -> Self {
        let dims = [0, 1, 2].map(|a| (((hi[a] - lo[a]) / spacing_m).ceil() as usize).max(1) + 1);
        let mut values = Vec::with_capacity(dims[0] * dims[1] * dims[2]);
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    values.push(sdf(
                        &(lo + Vec3::new(i as f64, j as f64, k as f64) * spacing_m)
                    ));
                }
            }
        }
        Self {
            origin: lo,
            spacing_m,
            dims,
            values,
        }
    }

    /// From node values (x fastest). `None` if the sizes disagree or a dimension has < 2 nodes.
    pub fn new(origin: Vec3, spacing_m: f64, dims: [usize; 3], values: Vec<f64>) -> Option<Self> {
        (dims.iter().all(|&d| d >= 2)
            && values.len() == dims[0] * dims[1] * dims[2]
            && spacing_m > 0.0)
            .then_some(Self {
                origin,
                spacing_m,
                dims,
                values,
            })
    }

    #[inline]
    fn at(&self, i: usize, j: usize, k: usize) -> f64 {
        self.values[(k * self.dims[1] + j) * self.dims[0] + i]
    }
}

impl WallSdf for SampledSdf {
    fn distance_and_normal(&self, p: &Vec3) -> (f64, Vec3) {
        let r = (p - self.origin) / self.spacing_m;
        let mut cell = [0usize; 3];
        let mut t = [0.0f64; 3];
        for a in 0..3 {
            let max = (self.dims[a] - 1) as f64;
            if !(r[a] >= 0.0 && r[a] <= max) {
                return (f64::INFINITY, Vec3::z());
            }
            let c = (r[a].floor() as usize).min(self.dims[a] - 2);
            cell[a] = c;
            t[a] = r[a] - c as f64;
        }
        let [i, j, k] = cell;
        let [x, y, z] = t;
        let c = |di: usize, dj: usize, dk: usize| self.at(i + di, j + dj, k + dk);
        // Bilinear in (x, y) on the two z faces, then linear in z; derivatives likewise.
        let face = |dk: usize| {
            let (c00, c10, c01, c11) = (c(0, 0, dk), c(1, 0, dk), c(0, 1, dk), c(1, 1, dk));
            let v = c00 * (1.0 - x) * (1.0 - y)
                + c10 * x * (1.0 - y)
                + c01 * (1.0 - x) * y
                + c11 * x * y;
            let dx = (c10 - c00) * (1.0 - y) + (c11 - c01) * y;
            let dy = (c01 - c00) * (1.0 - x) + (c11 - c10) * x;
            (v, dx, dy)
        };
        let (v0, dx0, dy0) = face(0);
        let (v1, dx1, dy1) = face(1);
        let value = v0 * (1.0 - z) + v1 * z;
        let grad = Vec3::new(
            dx0 * (1.0 - z) + dx1 * z,
            dy0 * (1.0 - z) + dy1 * z,
            v1 - v0,
        ) / self.spacing_m;
        let len = grad.norm();
        let normal = if len > 0.0 { grad / len } else { Vec3::z() };
        (value, normal)
    }
}
