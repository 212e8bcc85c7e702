//! The device's walls as a DEM wall ([`dem::WallSdf`]).
//!
//! Distance: [`Body::wall_distance`](crate::geometry::Body::wall_distance), the distance to the
//! walls only (inlet and outlet surfaces are not walls), positive in the fluid. For the test rig
//! it is exact away from the junctions of the CSG parts and a 1-Lipschitz lower bound near them
//! (what the DEM's wall neighbour list assumes); for an STL device it is the distance to the
//! nearest wall triangle. Normal: the gradient of that distance by central differences with a
//! step of 0.5 um (the distance is smooth at the particle centres except on the medial axis,
//! where any one-sided normal is as good as another), pointing into the fluid. The gradient is
//! only computed when the centre is within `normal_range_m` of a wall (the largest radius):
//! farther away the DEM kernel does not look at the normal.
//!
//! Optionally a [`SampledSdf`] grid of the same distance over a box (the dose cup) answers inside
//! that box: one trilinear interpolation instead of seven CSG or mesh evaluations; outside the box
//! the exact evaluation takes over, so particles that leave it still see the walls.

use std::sync::Arc;

use rayon::prelude::*;

use crate::Vec3;
use crate::dem::{SampledSdf, WallSdf};
use crate::geometry::{Aabb, Device};

/// Central-difference step of the normal, m.
const GRADIENT_STEP_M: f64 = 0.5e-6;

/// The walls of a [`Device`] for the DEM (module doc).
pub struct DeviceWalls {
    device: Arc<Device>,
    sampled: Option<SampledSdf>,
    normal_range_m: f64,
}

impl DeviceWalls {
    /// Exact walls; normals computed within `normal_range_m` of a wall.
    pub fn exact(device: Arc<Device>, normal_range_m: f64) -> Self {
        Self { device, sampled: None, normal_range_m }
    }

    /// Walls sampled on a grid of spacing `spacing_m` over `region` (exact outside it).
    pub fn sampled(device: Arc<Device>, normal_range_m: f64, region: &Aabb, spacing_m: f64) -> Self {
        // The nodes of `SampledSdf::from_fn`, evaluated in parallel (an STL wall distance is a
        // BVH query per node): x fastest, one z slice per task.
        let (lo, hi) = (region.min, region.max);
        let dims = [0, 1, 2].map(|a| (((hi[a] - lo[a]) / spacing_m).ceil() as usize).max(1) + 1);
        let body = &device.body;
        let values: Vec<f64> = (0..dims[2])
            .into_par_iter()
            .flat_map_iter(|k| {
                (0..dims[1]).flat_map(move |j| {
                    (0..dims[0]).map(move |i| body.wall_distance(&(lo + Vec3::new(i as f64, j as f64, k as f64) * spacing_m)))
                })
            })
            .collect();
        let grid = SampledSdf::new(lo, spacing_m, dims, values);
        Self { device, sampled: grid, normal_range_m }
    }

    /// Distance and normal from the device itself (never the grid).
    pub fn exact_distance_and_normal(&self, p: &Vec3) -> (f64, Vec3) {
        let body = &self.device.body;
        let d = body.wall_distance(p);
        if d.is_nan() || d > self.normal_range_m {
            return (d, Vec3::z());
        }
        let h = GRADIENT_STEP_M;
        let mut g = Vec3::zeros();
        for axis in 0..3 {
            let mut e = Vec3::zeros();
            e[axis] = h;
            g[axis] = (body.wall_distance(&(p + e)) - body.wall_distance(&(p - e))) / (2.0 * h);
        }
        let len = g.norm();
        (d, if len > 0.0 { g / len } else { Vec3::z() })
    }
}

impl WallSdf for DeviceWalls {
    fn distance_and_normal(&self, p: &Vec3) -> (f64, Vec3) {
        if let Some(grid) = &self.sampled {
            let (d, n) = grid.distance_and_normal(p);
            if d.is_finite() {
                return (d, n);
            }
        }
        self.exact_distance_and_normal(p)
    }
}
