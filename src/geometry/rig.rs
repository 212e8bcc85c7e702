//! The parametric NEXThaler-like test rig (DESIGN.md §5).
//!
//! Frame: pipe axis +y, gravity -z, chamber floor at y = 0, chamber axis on x = z = 0.
//!
//! ```text
//!   side view (x = 0 plane)                     top view of the chamber (y = const, inlets)
//!
//!        y ^          plenum  |outlet (+y face)        z ^   inlet_1 -> (+x), z = +(R - w/2)
//!          |   +-------------------------+               |  =========.----.
//!   y_out -|   |                         |               |        .'        '.
//!          |   +------+  pipe   +--------+               |       |    cup     |
//!          |          |  D 7->8 |                        |       |     o      |  ---> x
//!       H -|   +------+         +------+  sharp step     |       |            |
//!          |   |      chamber (D_c)    |                 |        '.        .'
//!       0 -|   +------+--cup--+--------+                 |          '----'=========
//!          |          +-------+                          |   <- inlet_2 (-x), z = -(R - w/2)
//! ```
//!
//! The fluid region is the union of the parts, intersected with the domain box:
//! `fluid = (chamber ∪ cup ∪ inlet_1 ∪ inlet_2 ∪ pipe ∪ plenum) ∩ domain`. The inlet channels
//! and the plenum run beyond the domain box (by more than the domain's diagonal, so that their
//! far caps are never the nearest wall), and the box faces carry the boundary labels:
//! -x = `inlet_1`, +x = `inlet_2`, +y = `outlet`, the other three `wall` (they touch no fluid:
//! the plenum lies strictly inside the box in x and z, the cup at least `margin_mm` above -y).
//! Neighbouring parts overlap (the cup reaches up into the chamber, the pipe down into the
//! chamber and up into the plenum) so that no interior face has d = 0.
//!
//! ## Analytic fluid volume
//!
//! With chamber radius R, height H; cup radius r_c, depth d_c; inlet width w, height h_i and
//! lengths L_1 = -x_min, L_2 = x_max (from the tangent point x = 0 to the boundary); pipe radii
//! r_1 at y = H and r_2 at y = y_out; plenum W x D, length L_p = y_max - y_out:
//!
//! V = π R² H + π r_c² d_c + (π/3)(y_out - H)(r_1² + r_1 r_2 + r_2²) + W D L_p
//!     + Σ_i h_i (w L_i - A_s),   A_s = ∫_{R-w}^{R} √(R² - z²) dz = F(R) - F(R - w),
//!     F(z) = ½ (z √(R² - z²) + R² asin(z/R)),
//!
//! where A_s is the part of the channel's x-z rectangle inside the chamber circle (x from
//! -√(R²-z²) to 0); the parts do not otherwise overlap (validation keeps the channels outside
//! the pipe and cup radius and below the chamber top).

use super::config::TestRigConfig;
use super::sdf::{Aabb, FrustumLabels, PatchId, Shape};
use crate::Vec3;

/// Patch ids of the rig.
pub const WALL: PatchId = 0;
pub const INLET_1: PatchId = 1;
pub const INLET_2: PatchId = 2;
pub const OUTLET: PatchId = 3;

/// The rig's dimensions in metres, for the analytic values.
#[derive(Debug, Clone, PartialEq)]
pub struct RigDimensions {
    pub chamber_radius_m: f64,
    pub chamber_height_m: f64,
    pub cup_radius_m: f64,
    pub cup_depth_m: f64,
    pub inlet_width_m: f64,
    pub inlet_height_m: f64,
    pub pipe_radius_m: f64,
    pub pipe_outlet_radius_m: f64,
    pub pipe_outlet_y_m: f64,
    pub plenum_width_m: f64,
    pub plenum_depth_m: f64,
}

impl RigDimensions {
    pub fn from_config(c: &TestRigConfig) -> Self {
        let mm = 1e-3;
        Self {
            chamber_radius_m: 0.5 * c.chamber_diameter_mm * mm,
            chamber_height_m: c.chamber_height_mm * mm,
            cup_radius_m: 0.5 * c.cup_diameter_mm * mm,
            cup_depth_m: c.cup_depth_mm * mm,
            inlet_width_m: c.inlet_width_mm * mm,
            inlet_height_m: c.inlet_height_mm * mm,
            pipe_radius_m: 0.5 * c.pipe_diameter_mm * mm,
            pipe_outlet_radius_m: 0.5 * c.pipe_outlet_diameter_mm * mm,
            pipe_outlet_y_m: c.pipe_outlet_y_mm * mm,
            plenum_width_m: c.plenum_width_mm * mm,
            plenum_depth_m: c.plenum_depth_mm * mm,
        }
    }

    /// Exact fluid volume of the rig cut by `domain` (see the module doc); `None` when the box
    /// does not cut the rig the way the formula assumes (only the channel ends and the plenum's
    /// far side may reach the box).
    pub fn fluid_volume_in_m3(&self, domain: &Aabb) -> Option<f64> {
        use std::f64::consts::PI;
        let (r, w) = (self.chamber_radius_m, self.inlet_width_m);
        let zmax = r.max(0.5 * self.plenum_depth_m);
        let fits = domain.min.x <= -r
            && domain.max.x >= r
            && domain.min.x < -0.5 * self.plenum_width_m
            && domain.max.x > 0.5 * self.plenum_width_m
            && domain.min.y <= -self.cup_depth_m
            && domain.max.y > self.pipe_outlet_y_m
            && domain.min.z < -zmax
            && domain.max.z > zmax;
        if !fits {
            return None;
        }
        let f = |z: f64| 0.5 * (z * (r * r - z * z).max(0.0).sqrt() + r * r * (z / r).clamp(-1.0, 1.0).asin());
        let segment = f(r) - f(r - w);
        let chamber = PI * r * r * self.chamber_height_m;
        let cup = PI * self.cup_radius_m.powi(2) * self.cup_depth_m;
        let (r1, r2) = (self.pipe_radius_m, self.pipe_outlet_radius_m);
        let pipe = PI / 3.0 * (self.pipe_outlet_y_m - self.chamber_height_m) * (r1 * r1 + r1 * r2 + r2 * r2);
        let plenum = self.plenum_width_m * self.plenum_depth_m * (domain.max.y - self.pipe_outlet_y_m);
        let inlets = self.inlet_height_m * (w * (-domain.min.x) - segment) + self.inlet_height_m * (w * domain.max.x - segment);
        Some(chamber + cup + pipe + plenum + inlets)
    }

    /// Volume of the dose cup below the chamber floor, m³ (10 mg of lactose is about 11 mm³ of
    /// bulk powder; the default cup holds 25.1 mm³).
    pub fn cup_volume_m3(&self) -> f64 {
        std::f64::consts::PI * self.cup_radius_m.powi(2) * self.cup_depth_m
    }

    /// Cross-section area of one inlet channel (w × h_i), m².
    pub fn inlet_area_m2(&self) -> f64 {
        self.inlet_width_m * self.inlet_height_m
    }

    /// Cross-section of the plenum (the `outlet` patch), m².
    pub fn outlet_area_m2(&self) -> f64 {
        self.plenum_width_m * self.plenum_depth_m
    }
}

/// The rig as a CSG tree (walls only, labelled `WALL`) and its domain box.
pub fn rig_shape(c: &TestRigConfig) -> (Shape, Aabb, RigDimensions) {
    let dims = RigDimensions::from_config(c);
    let mm = 1e-3;
    let r = dims.chamber_radius_m;
    let h = dims.chamber_height_m;
    let w = dims.inlet_width_m;
    let y_out = dims.pipe_outlet_y_m;
    let x_half = c.inlet_length_mm * mm;
    let margin = c.margin_mm * mm;
    let z_half = r.max(0.5 * dims.plenum_depth_m) + margin;
    let y_max = y_out + c.plenum_length_mm * mm;
    let domain = Aabb::new(Vec3::new(-x_half, -dims.cup_depth_m - margin, -z_half), Vec3::new(x_half, y_max, z_half));
    // The channel ends and the plenum run this far beyond the box, so their caps are never the
    // nearest wall of a point inside the box.
    let beyond = domain.extent().norm();
    let walls = FrustumLabels::all(WALL);
    let chamber = Shape::cylinder(Vec3::zeros(), Vec3::new(0.0, h, 0.0), r, walls);
    let cup = Shape::cylinder(Vec3::new(0.0, -dims.cup_depth_m, 0.0), Vec3::new(0.0, 0.5 * h, 0.0), dims.cup_radius_m, walls);
    // Tapered pipe, extended linearly down into the chamber and up into the plenum (overlaps
    // limited so that the extended radius stays inside the chamber and the plenum).
    let (r1, r2) = (dims.pipe_radius_m, dims.pipe_outlet_radius_m);
    let slope = (r2 - r1) / (y_out - h);
    let room_down = if slope > 0.0 { 0.5 * r1 / slope } else if slope < 0.0 { 0.5 * (r - r1) / -slope } else { f64::INFINITY };
    let down = (0.5 * h).min(room_down);
    let plenum_half = 0.5 * dims.plenum_width_m.min(dims.plenum_depth_m);
    let room_up = if slope > 0.0 { 0.5 * (plenum_half - r2) / slope } else if slope < 0.0 { 0.5 * r2 / -slope } else { f64::INFINITY };
    let up = (0.5 * c.plenum_length_mm * mm).min(room_up);
    let pipe = Shape::Frustum {
        a: Vec3::new(0.0, h - down, 0.0),
        b: Vec3::new(0.0, y_out + up, 0.0),
        radius_a_m: r1 - slope * down,
        radius_b_m: r2 + slope * up,
        labels: walls,
    };
    let inlet_1 = Shape::Box {
        bounds: Aabb::new(Vec3::new(-x_half - beyond, 0.0, r - w), Vec3::new(0.0, dims.inlet_height_m, r)),
        labels: [WALL; 6],
    };
    let inlet_2 = Shape::Box {
        bounds: Aabb::new(Vec3::new(0.0, 0.0, -r), Vec3::new(x_half + beyond, dims.inlet_height_m, -r + w)),
        labels: [WALL; 6],
    };
    let (pw, pd) = (0.5 * dims.plenum_width_m, 0.5 * dims.plenum_depth_m);
    let plenum = Shape::Box { bounds: Aabb::new(Vec3::new(-pw, y_out, -pd), Vec3::new(pw, y_max + beyond, pd)), labels: [WALL; 6] };
    (Shape::Union(vec![chamber, cup, inlet_1, inlet_2, pipe, plenum]), domain, dims)
}

/// Labels of the domain box faces (-x, +x, -y, +y, -z, +z) for the rig.
pub const DOMAIN_LABELS: [PatchId; 6] = [INLET_1, INLET_2, WALL, OUTLET, WALL, WALL];
