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
