//! Signed-distance primitives and constructive solid geometry (CSG).
//!
//! A shape is a closed enum tree ([`Shape`]) evaluated by one recursive `match`: no `dyn` call
//! per point. [`Shape::eval`] returns a [`Sample`]: the signed distance `d(p)` (metres, **negative
//! inside the fluid**) and the patch label of the surface that gives that distance. Every face of
//! a primitive carries its own label (a box its six faces, a frustum its side and two caps), and
//! CSG passes on the label of the operand that gives the value.
//!
//! ## Primitives (exact)
//!
//! - Box `[min, max]`: with `q = |p - c| - h` (centre `c`, half sizes `h`, per axis),
//!   `d = |max(q, 0)|` outside and `d = max_i q_i` inside (Quilez). Exact everywhere.
//! - Frustum (capped cone, any axis; a cylinder when both radii agree) from `a` (radius `r_a`) to
//!   `b` (radius `r_b`): in the meridian half-plane `(ρ, η)` (`η` along the axis from `a`, `ρ` the
//!   distance from the axis) the solid is the trapezoid `(0,0) (r_a,0) (r_b,L) (0,L)`, and the
//!   3-D distance to the surface of revolution is the 2-D distance to the three boundary
//!   segments of the trapezoid (the segment on the axis is not a boundary). Exact everywhere.
//!
//! ## CSG (min/max; Ricci 1973, Hart 1996 "Sphere tracing")
//!
//! - Union `min(d_A, d_B)`: exact **outside**; inside it is a bound, `|d| <= true depth`
//!   (where the operands overlap, the true depth to the union's boundary can be larger).
//! - Intersection `max(d_A, d_B)`: exact **inside**; outside a bound, `d <= true distance`.
//! - Difference `A \ B = max(d_A, -d_B)`: exact inside, a bound outside.
//!
//! In every case the zero level set is exactly the boundary of the combined set and the sign is
//! exact, so volume fractions and apertures built on the zero set are unaffected by the bounds.
//!
//! ## Transforms
//!
//! `Transform { rotation, translation }` maps local to world, `x = R x_l + t`; the distance is
//! evaluated at `x_l = R^T (x - t)` and is unchanged (rigid motions preserve distance).

use nalgebra::UnitQuaternion;

use crate::Vec3;

/// Index of a patch in the device's patch list.
pub type PatchId = u16;

/// Signed distance (metres, negative inside the fluid) and the label of the nearest surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub distance_m: f64,
    pub patch: PatchId,
}

/// Axis-aligned box `[min, max]`, metres.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Aabb {
    pub min: Vec3,
    pub max: Vec3,
}

impl Aabb {
    pub fn new(min: Vec3, max: Vec3) -> Self {
        Self { min, max }
    }
    pub fn extent(&self) -> Vec3 {
        self.max - self.min
    }
    pub fn contains(&self, p: &Vec3) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] && p[i] <= self.max[i])
    }
    /// Signed distance to the box surface (negative inside), exact.
    pub fn signed_distance(&self, p: &Vec3) -> f64 {
        box_distance(self, p).0
    }
}

/// Labels of a box's six faces in the order -x, +x, -y, +y, -z, +z.
pub type BoxLabels = [PatchId; 6];

/// Labels of a frustum: its side and the caps at `a` and at `b`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrustumLabels {
    pub side: PatchId,
    pub cap_a: PatchId,
    pub cap_b: PatchId,
}

impl FrustumLabels {
    pub fn all(id: PatchId) -> Self {
        Self { side: id, cap_a: id, cap_b: id }
    }
}

/// A solid as a CSG tree of exact primitives.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// Axis-aligned box (rotate it with `Transform`).
    Box { bounds: Aabb, labels: BoxLabels },
    /// Capped frustum from `a` (radius `radius_a_m`) to `b` (radius `radius_b_m`); a capped
    /// cylinder when the radii are equal.
    Frustum { a: Vec3, b: Vec3, radius_a_m: f64, radius_b_m: f64, labels: FrustumLabels },
    /// Rigid motion of a shape: world `x = rotation * x_local + translation`.
    Transform { rotation: UnitQuaternion<f64>, translation: Vec3, shape: Box<Shape> },
    /// Union of the operands (min).
    Union(Vec<Shape>),
    /// Intersection of the operands (max).
    Intersection(Vec<Shape>),
    /// First operand minus the second (max(d_a, -d_b)).
    Difference(Box<Shape>, Box<Shape>),
}

impl Shape {
    /// Capped cylinder from `a` to `b` with radius `radius_m`.
    pub fn cylinder(a: Vec3, b: Vec3, radius_m: f64, labels: FrustumLabels) -> Self {
        Shape::Frustum { a, b, radius_a_m: radius_m, radius_b_m: radius_m, labels }
    }

    /// Signed distance and label at `p` (metres).
    pub fn eval(&self, p: &Vec3) -> Sample {
        match self {
            Shape::Box { bounds, labels } => {
                let (d, face) = box_distance(bounds, p);
                Sample { distance_m: d, patch: labels[face] }
            }
            Shape::Frustum { a, b, radius_a_m, radius_b_m, labels } => {
                let (d, part) = frustum_distance(a, b, *radius_a_m, *radius_b_m, p);
                let patch = match part {
                    FrustumPart::Side => labels.side,
                    FrustumPart::CapA => labels.cap_a,
                    FrustumPart::CapB => labels.cap_b,
                };
                Sample { distance_m: d, patch }
            }
            Shape::Transform { rotation, translation, shape } => {
                let local = rotation.inverse_transform_vector(&(p - translation));
                shape.eval(&local)
            }
            Shape::Union(parts) => {
                let mut best = Sample { distance_m: f64::INFINITY, patch: 0 };
                for s in parts {
                    let v = s.eval(p);
                    if v.distance_m < best.distance_m {
                        best = v;
                    }
                }
                best
            }
            Shape::Intersection(parts) => {
                let mut best = Sample { distance_m: f64::NEG_INFINITY, patch: 0 };
                for s in parts {
                    let v = s.eval(p);
                    if v.distance_m > best.distance_m {
                        best = v;
                    }
                }
                best
            }
            Shape::Difference(a, b) => {
                let va = a.eval(p);
                let vb = b.eval(p);
                if va.distance_m >= -vb.distance_m { va } else { Sample { distance_m: -vb.distance_m, patch: vb.patch } }
            }
        }
    }
}

/// Central-difference gradient of a scalar field with step `eps_m` (6 evaluations).
pub fn gradient(f: impl Fn(&Vec3) -> f64, p: &Vec3, eps_m: f64) -> Vec3 {
    let mut g = Vec3::zeros();
    for i in 0..3 {
        let mut e = Vec3::zeros();
        e[i] = eps_m;
        g[i] = (f(&(p + e)) - f(&(p - e))) / (2.0 * eps_m);
    }
    g
}

/// Exact signed distance to a box and the index (0..6 as in [`BoxLabels`]) of the nearest face.
pub fn box_distance(b: &Aabb, p: &Vec3) -> (f64, usize) {
    let c = (b.min + b.max) * 0.5;
    let h = (b.max - b.min) * 0.5;
    let rel = p - c;
    let q = rel.abs() - h;
    let (mut axis, mut qmax) = (0, q[0]);
    for i in 1..3 {
        if q[i] > qmax {
            qmax = q[i];
            axis = i;
        }
    }
    let face = 2 * axis + usize::from(rel[axis] > 0.0);
    if qmax > 0.0 {
        (q.map(|v| v.max(0.0)).norm(), face)
    } else {
        (qmax, face)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum FrustumPart {
    Side,
    CapA,
    CapB,
}

/// Squared distance from `(x, y)` to the segment `(x0, y0)-(x1, y1)` in the plane.
fn segment_distance2(px: f64, py: f64, x0: f64, y0: f64, x1: f64, y1: f64) -> f64 {
    let (dx, dy) = (x1 - x0, y1 - y0);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 { (((px - x0) * dx + (py - y0) * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
    let (ex, ey) = (px - x0 - t * dx, py - y0 - t * dy);
    ex * ex + ey * ey
}

/// Exact signed distance to a capped frustum (see the module doc) and the nearest part.
fn frustum_distance(a: &Vec3, b: &Vec3, ra: f64, rb: f64, p: &Vec3) -> (f64, FrustumPart) {
    let axis = b - a;
    let len = axis.norm();
    let u = axis / len;
    let ap = p - a;
    let eta = ap.dot(&u);
    let rho = (ap - u * eta).norm();
    let d_cap_a = segment_distance2(rho, eta, 0.0, 0.0, ra, 0.0);
    let d_side = segment_distance2(rho, eta, ra, 0.0, rb, len);
    let d_cap_b = segment_distance2(rho, eta, 0.0, len, rb, len);
    let (mut d2, mut part) = (d_side, FrustumPart::Side);
    if d_cap_a < d2 {
        d2 = d_cap_a;
        part = FrustumPart::CapA;
    }
    if d_cap_b < d2 {
        d2 = d_cap_b;
        part = FrustumPart::CapB;
    }
    let inside = eta > 0.0 && eta < len && rho < ra + (rb - ra) * eta / len;
    let d = d2.sqrt();
    (if inside { -d } else { d }, part)
}
