//! Voxelisation: the embedded-boundary data of the Cartesian fluid grid.
//!
//! The grid covers the device's domain box with cubic cells of edge `h`, the box rounded up to
//! whole cells, half of the rounding on each side of each axis, so that the rig's grid keeps its
//! symmetry under the 180° rotation about the pipe axis (the fluid is the body cut by that
//! rounded box; for the rig the inlet channels and the plenum simply get longer, and the
//! analytic values follow). Indices:
//!
//! ```text
//!   cell (i,j,k)            i + nx (j + ny k)              centre  o + h (i+½, j+½, k+½)
//!   x-face (i,j,k), i<=nx   i + (nx+1) (j + ny k)          centre  o + h (i,   j+½, k+½)
//!   y-face (i,j,k), j<=ny   i + nx (j + (ny+1) k)          centre  o + h (i+½, j,   k+½)
//!   z-face (i,j,k), k<=nz   i + nx (j + ny k)              centre  o + h (i+½, j+½, k)
//! ```
//!
//! ## Cell fluid fraction
//!
//! The fluid is approximated in each cell by the half-space of the tangent plane of the signed
//! distance at the centre, `d(x) ≈ d_c + g·(x - c)` (g by central differences, step 10⁻³ h),
//! and the fraction is the exact volume of that half-space in the cube (Scardovelli & Zaleski,
//! J. Comput. Phys. 164 (2000) 228, eqs. for the unit cube): with `m_i = |g_i| / Σ|g_j|` sorted
//! `m1 ≤ m2 ≤ m3` and `α = ½ - d_c / (h Σ|g_j|)`, for `α ≤ ½` (the rest by symmetry
//! `V(α) = 1 - V(1-α)`):
//!
//! ```text
//!   α < m1:                 V = α³ / (6 m1 m2 m3)
//!   m1 ≤ α < m2:            V = α(α - m1) / (2 m2 m3) + m1² / (6 m2 m3)
//!   m2 ≤ α < min(m1+m2,m3): V = [α²(3(m1+m2) - α) + m1²(m1 - 3α) + m2²(m2 - 3α)] / (6 m1 m2 m3)
//!   m3 ≤ α (m3 < m1+m2):    V = [α²(3 - 2α) + Σ_i m_i²(m_i - 3α)] / (6 m1 m2 m3)
//!   m1+m2 ≤ α (m3 ≥ m1+m2): V = (2α - m1 - m2) / (2 m3)
//! ```
//!
//! It is exact for planar walls and, for a smooth wall of curvature κ, each of the O(h⁻²) cut
//! cells errs by O(κ h⁴), so the volume error is O(h²); edges and corners of the CSG (O(h⁻¹)
//! cells, each O(h³)) keep it O(h²). The test `voxel_fluid_volume_converges_to_analytic`
//! measures the order. Cells with `|d_c| ≥ (√3/2) h` are not cut (`d` is 1-Lipschitz).
//! Fractions and apertures within 1e-9 of 0 or 1 are set to 0 or 1 (rounding of the gradient
//! would otherwise make the cells beside a wall on a cell face "cut" by 1e-13).
//!
//! ## Face apertures
//!
//! The open fraction of each face is the same construction in 2-D: the line `d_f + t·ξ = 0`
//! (`t` the in-plane part of the gradient at the face centre) cutting the square; with
//! `m1 ≤ m2` the normalised in-plane components and `α = ½ - d_f / (h (|t_1| + |t_2|))`:
//! `α < m1: A = α² / (2 m1 m2)`, else `A = (α - m1/2) / m2` (for `α ≤ ½`; symmetric above).
//! Faces on the domain box: closed (0) where the box face is a wall; where it is an inlet or
//! outlet, the aperture is that of the body alone (the open channel end) and the face gets the
//! box face's patch.
//!
//! ## Wall distance, normal and patch tags
//!
//! `wall_distance_m` at every cell centre: distance to the walls only (not to the inlet and
//! outlet surfaces), positive in the fluid ([`super::Body::wall_distance`]). `wall_normal`: the
//! unit gradient of the wall distance, pointing out of the fluid into the wall, in cells within
//! 2 h of a wall (zero elsewhere). `cell_patch`: the patch of the surface nearest to the centre
//! of each cut cell (`NO_PATCH` elsewhere); `face_patch_*`: the patch of each open domain-boundary
//! face (`NO_PATCH` elsewhere).

//!
//! ## Cost and limits
//!
//! About 75 bytes per cell (fractions, three aperture arrays, wall distance and normal, tags):
//! the default rig at h = 0.25 mm is 3.4 M cells (~250 MB, ~1.5 s on 2 cores); at 0.1 mm it is
//! 53 M cells and ~4 GB. Cells holding a CSG corner or edge (where the gradient is ambiguous)
//! take the tangent plane of one face only: an O(h³) error each, which keeps the total O(h²).
//! Patches of an STL device other than the domain faces are embedded (cut cells tagged with the
//! patch, no boundary faces); the fluid solver must treat them as such.

use std::fmt;
use std::path::Path;

use rayon::prelude::*;
use serde::Serialize;

use super::sdf::{Aabb, PatchId, gradient};
use super::{Device, GeometryError, Patch, PatchKind};
use crate::Vec3;

/// Patch tag of cells and faces that carry none.
pub const NO_PATCH: PatchId = PatchId::MAX;

/// Embedded-boundary data of the fluid grid (layout in the module doc).
#[derive(Debug, Clone)]
pub struct Voxels {
    pub cell_size_m: f64,
    /// Min corner of the grid, metres.
    pub origin_m: Vec3,
    /// Cells per axis.
    pub dims: [usize; 3],
    pub fluid_fraction: Vec<f64>,
    pub aperture_x: Vec<f64>,
    pub aperture_y: Vec<f64>,
    pub aperture_z: Vec<f64>,
    pub face_patch_x: Vec<PatchId>,
    pub face_patch_y: Vec<PatchId>,
    pub face_patch_z: Vec<PatchId>,
    pub cell_patch: Vec<PatchId>,
    pub wall_distance_m: Vec<f64>,
    pub wall_normal: Vec<[f32; 3]>,
    pub patches: Vec<Patch>,
    /// Exact fluid volume of the body cut by the grid box, m³, where known (rig formula, or the
    /// STL mesh's enclosed volume).
    pub analytic_fluid_volume_m3: Option<f64>,
    /// Exact area per patch, m², where known.
    pub analytic_patch_area_m2: Vec<Option<f64>>,
    /// Planes of the three PNG sections, metres: for the rig x = 0, z = 0 (the axis) and y at
    /// mid-inlet height; for an STL device the grid's middle planes.
    pub section_planes_m: Vec3,
}

/// Volume of `{x in [0,1]^3 : m·x <= alpha}` for `m_i >= 0`, `Σ m_i = 1` (Scardovelli &
/// Zaleski 2000; see the module doc).
pub fn unit_cube_volume(m: [f64; 3], alpha: f64) -> f64 {
    if alpha <= 0.0 {
        return 0.0;
    }
    if alpha >= 1.0 {
        return 1.0;
    }
    if alpha > 0.5 {
        return 1.0 - unit_cube_volume(m, 1.0 - alpha);
    }
    let mut m = m;
    m.sort_by(f64::total_cmp);
    let [m1, m2, m3] = m;
    // A (nearly) vanishing component would divide by ~0 in cancelling formulas: the plane is
    // then parallel to that axis and the volume is the 2-D area of the section (error <= 1e-9).
    if m1 < 1e-9 {
        let s = m2 + m3;
        return unit_square_area([m2 / s, m3 / s], alpha / s);
    }
    let a = alpha;
    let m12 = m1 + m2;
    if a < m1 {
        a * a * a / (6.0 * m1 * m2 * m3)
    } else if a < m2 {
        a * (a - m1) / (2.0 * m2 * m3) + m1 * m1 / (6.0 * m2 * m3)
    } else if a < m12.min(m3) {
        (a * a * (3.0 * m12 - a) + m1 * m1 * (m1 - 3.0 * a) + m2 * m2 * (m2 - 3.0 * a)) / (6.0 * m1 * m2 * m3)
    } else if m3 < m12 {
        (a * a * (3.0 - 2.0 * a) + m1 * m1 * (m1 - 3.0 * a) + m2 * m2 * (m2 - 3.0 * a) + m3 * m3 * (m3 - 3.0 * a)) / (6.0 * m1 * m2 * m3)
    } else {
        (2.0 * a - m12) / (2.0 * m3)
    }
}

/// Area of `{x in [0,1]^2 : m·x <= alpha}` for `m_i >= 0`, `m_1 + m_2 = 1`.
pub fn unit_square_area(m: [f64; 2], alpha: f64) -> f64 {
    if alpha <= 0.0 {
        return 0.0;
    }
    if alpha >= 1.0 {
        return 1.0;
    }
    if alpha > 0.5 {
        return 1.0 - unit_square_area(m, 1.0 - alpha);
    }
    let (m1, m2) = if m[0] <= m[1] { (m[0], m[1]) } else { (m[1], m[0]) };
    if m1 < 1e-9 {
        return (alpha / m2).min(1.0); // line parallel to an edge
    }
    if alpha < m1 { alpha * alpha / (2.0 * m1 * m2) } else { (alpha - 0.5 * m1) / m2 }
}

/// Fluid fraction of the cube of edge `h` centred where `d = d_c`, gradient `g`; fluid `d < 0`.
pub fn cube_fluid_fraction(g: &Vec3, d_c: f64, h: f64) -> f64 {
    let s = g.abs().sum();
    if s < 1e-12 {
        return if d_c < 0.0 { 1.0 } else { 0.0 };
    }
    snap(unit_cube_volume([g.x.abs() / s, g.y.abs() / s, g.z.abs() / s], 0.5 - d_c / (h * s)))
}

/// Fractions within 1e-9 of 0 or 1 are 0 or 1: rounding in the finite-difference gradient
/// (relative 1e-13) must not turn the cells beside a wall lying on a cell face into cut cells.
fn snap(f: f64) -> f64 {
    if f < SNAP {
        0.0
    } else if f > 1.0 - SNAP {
        1.0
    } else {
        f
    }
}

const SNAP: f64 = 1e-9;
const PARALLEL: f64 = 1e-6;

/// Open fraction of the square face of edge `h` centred where `d = d_f`, in-plane gradient `t`.
/// A face parallel to the wall (in-plane gradient below `PARALLEL`, the finite-difference
/// gradient's rounding being far above 1e-12) is open only where it lies clearly in the fluid:
/// one lying in a wall plane (`|d_f|` at rounding level) is the wall, closed, whatever the
/// rounding (else the apertures of such faces are 0 or 0.5 at random).
pub fn square_open_fraction(t: [f64; 2], d_f: f64, h: f64) -> f64 {
    let s = t[0].abs() + t[1].abs();
    if s < PARALLEL {
        return if d_f < -SNAP * h { 1.0 } else { 0.0 };
    }
    snap(unit_square_area([t[0].abs() / s, t[1].abs() / s], 0.5 - d_f / (h * s)))
}

pub(crate) fn voxelise(device: &Device, h: f64) -> Voxels {
    let ext = device.domain.extent();
    let dims: [usize; 3] = std::array::from_fn(|i| ((ext[i] / h) - 1e-9).ceil().max(1.0) as usize);
    // The rounding is shared by both sides of each axis, so a box symmetric about a plane (the
    // rig about x = 0 and z = 0) keeps a grid symmetric about it.
    // A box of whole cells (to round-off) keeps its corner exactly.
    let excess = Vec3::from_fn(|i, _| {
        let e = dims[i] as f64 * h - ext[i];
        if e > 1e-9 * h { e } else { 0.0 }
    });
    let origin = device.domain.min - 0.5 * excess;
    let grid = Aabb::new(origin, origin + Vec3::new(dims[0] as f64, dims[1] as f64, dims[2] as f64) * h);
    let [nx, ny, nz] = dims;
    let fluid_d = |p: &Vec3| device.fluid_in(p, &grid).distance_m;
    let eps = 1e-3 * h;
    let half_diag = 0.5 * 3f64.sqrt() * h;

    // Cells.
    let cells: Vec<(f64, PatchId, f64, [f32; 3])> = (0..nx * ny * nz)
        .into_par_iter()
        .map(|c| {
            let (i, j, k) = (c % nx, (c / nx) % ny, c / (nx * ny));
            let p = origin + Vec3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * h;
            let s = device.fluid_in(&p, &grid);
            let f = if s.distance_m >= half_diag {
                0.0
            } else if s.distance_m <= -half_diag {
                1.0
            } else {
                cube_fluid_fraction(&gradient(fluid_d, &p, eps), s.distance_m, h)
            };
            let patch = if f > 0.0 && f < 1.0 { s.patch } else { NO_PATCH };
            let wd = device.body.wall_distance(&p);
            let normal = if wd.abs() < 2.0 * h {
                let g = -gradient(|q| device.body.wall_distance(q), &p, eps);
                let n = g.norm();
                if n > 0.0 { [(g.x / n) as f32, (g.y / n) as f32, (g.z / n) as f32] } else { [0.0; 3] }
            } else {
                [0.0; 3]
            };
            (f, patch, wd, normal)
        })
        .collect();
    let mut fluid_fraction = Vec::with_capacity(cells.len());
    let mut cell_patch = Vec::with_capacity(cells.len());
    let mut wall_distance_m = Vec::with_capacity(cells.len());
    let mut wall_normal = Vec::with_capacity(cells.len());
    for (f, p, w, n) in cells {
        fluid_fraction.push(f);
        cell_patch.push(p);
        wall_distance_m.push(w);
        wall_normal.push(n);
    }

    // Faces normal to `axis`: counts per axis with one more along `axis`.
    let faces = |axis: usize| -> (Vec<f64>, Vec<PatchId>) {
        let mut n = dims;
        n[axis] += 1;
        let (a1, a2) = ((axis + 1) % 3, (axis + 2) % 3);
        let out: Vec<(f64, PatchId)> = (0..n[0] * n[1] * n[2])
            .into_par_iter()
            .map(|f| {
                let idx = [f % n[0], (f / n[0]) % n[1], f / (n[0] * n[1])];
                let mut p = origin;
                for ax in 0..3 {
                    p[ax] += h * (idx[ax] as f64 + if ax == axis { 0.0 } else { 0.5 });
                }
                let boundary = if idx[axis] == 0 {
                    Some(2 * axis)
                } else if idx[axis] == n[axis] - 1 {
                    Some(2 * axis + 1)
                } else {
                    None
                };
                let open = |d: f64, grad: &dyn Fn() -> Vec3| {
                    if d >= std::f64::consts::FRAC_1_SQRT_2 * h {
                        0.0
                    } else if d <= -std::f64::consts::FRAC_1_SQRT_2 * h {
                        1.0
                    } else {
                        let g = grad();
                        square_open_fraction([g[a1], g[a2]], d, h)
                    }
                };
                match boundary {
                    None => {
                        let d = fluid_d(&p);
                        (open(d, &|| gradient(fluid_d, &p, eps)), NO_PATCH)
                    }
                    Some(face) => {
                        let label = device.domain_labels[face];
                        if device.patches.get(label as usize).map(|q| q.kind) == Some(PatchKind::Wall) {
                            return (0.0, NO_PATCH);
                        }
                        let body_d = |q: &Vec3| device.body.eval(q).distance_m;
                        let a = open(body_d(&p), &|| gradient(body_d, &p, eps));
                        (a, if a > 0.0 { label } else { NO_PATCH })
                    }
                }
            })
            .collect();
        out.into_iter().unzip()
    };
    let (aperture_x, face_patch_x) = faces(0);
    let (aperture_y, face_patch_y) = faces(1);
    let (aperture_z, face_patch_z) = faces(2);
    let analytic_patch_area_m2 = (0..device.patches.len()).map(|p| device.analytic_patch_area_m2(p as PatchId)).collect();
    Voxels {
        cell_size_m: h,
        origin_m: origin,
        dims,
        fluid_fraction,
        aperture_x,
        aperture_y,
        aperture_z,
        face_patch_x,
        face_patch_y,
        face_patch_z,
        cell_patch,
        wall_distance_m,
        wall_normal,
        patches: device.patches.clone(),
        analytic_fluid_volume_m3: device.analytic_fluid_volume_in_m3(&grid),
        analytic_patch_area_m2,
        section_planes_m: match &device.rig {
            Some(r) => Vec3::new(0.0, 0.5 * r.inlet_height_m, 0.0),
            None => 0.5 * (grid.min + grid.max),
        },
    }
}

/// One patch in the [`VoxelReport`].
#[derive(Debug, Clone, Serialize)]
pub struct PatchReport {
    pub name: String,
    pub kind: PatchKind,
    /// Cut cells whose nearest surface is this patch.
    pub cut_cells: usize,
    /// Open domain-boundary faces of this patch.
    pub open_boundary_faces: usize,
    /// Σ aperture × h² over this patch's boundary faces, mm² (0 for embedded patches).
    pub area_from_apertures_mm2: f64,
    /// Exact area where known (rig formula, or the STL patch's triangles), mm².
    pub analytic_area_mm2: Option<f64>,
}

/// Summary of a voxelisation.
#[derive(Debug, Clone, Serialize)]
pub struct VoxelReport {
    pub dims: [usize; 3],
    pub cell_size_mm: f64,
    pub cells_fluid: usize,
    pub cells_cut: usize,
    pub cells_solid: usize,
    /// Σ fraction × h³, mm³.
    pub fluid_volume_mm3: f64,
    pub analytic_fluid_volume_mm3: Option<f64>,
    /// (voxel - analytic) / analytic.
    pub fluid_volume_relative_error: Option<f64>,
    pub patches: Vec<PatchReport>,
}

impl fmt::Display for VoxelReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "grid {} x {} x {} cells of {} mm", self.dims[0], self.dims[1], self.dims[2], self.cell_size_mm)?;
        writeln!(f, "cells: {} fluid, {} cut, {} solid", self.cells_fluid, self.cells_cut, self.cells_solid)?;
        write!(f, "fluid volume {:.4} mm^3", self.fluid_volume_mm3)?;
        match (self.analytic_fluid_volume_mm3, self.fluid_volume_relative_error) {
            (Some(a), Some(e)) => writeln!(f, " (analytic {a:.4} mm^3, relative error {e:+.3e})")?,
            _ => writeln!(f)?,
        }
        for p in &self.patches {
            write!(f, "patch {:<10} {:<6} {:>6} cut cells, {:>6} open boundary faces, ",
                p.name, format!("{:?}", p.kind).to_lowercase(), p.cut_cells, p.open_boundary_faces)?;
            if p.open_boundary_faces == 0 && p.kind != PatchKind::Wall {
                write!(f, "embedded in cut cells (no boundary faces)")?;
            } else {
                write!(f, "area from apertures {:.4} mm^2", p.area_from_apertures_mm2)?;
            }
            match p.analytic_area_mm2 {
                Some(a) => writeln!(f, " (analytic {a:.4} mm^2)")?,
                None => writeln!(f)?,
            }
        }
        Ok(())
    }
}

impl Voxels {
    pub fn cell_index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    /// Open area of the six faces of cell (i,j,k): `[-x, +x, -y, +y, -z, +z]`, m².
    pub fn open_face_areas_m2(&self, i: usize, j: usize, k: usize) -> [f64; 6] {
        let [nx, ny, _] = self.dims;
        let h2 = self.cell_size_m * self.cell_size_m;
        let fx = |i: usize| self.aperture_x[i + (nx + 1) * (j + ny * k)];
        let fy = |j: usize| self.aperture_y[i + nx * (j + (ny + 1) * k)];
        let fz = |k: usize| self.aperture_z[i + nx * (j + ny * k)];
        [fx(i), fx(i + 1), fy(j), fy(j + 1), fz(k), fz(k + 1)].map(|a| a * h2)
    }

    /// Area vector `n A` of the embedded surface (walls and embedded patches) inside cell
    /// (i,j,k), pointing out of the fluid, m². By the divergence theorem applied to the cell's
    /// fluid part, `∮ n dA = 0`, so the embedded surface balances the open face areas:
    /// `n A = h² (a_x(i) - a_x(i+1), a_y(j) - a_y(j+1), a_z(k) - a_z(k+1))`; its norm is the
    /// surface area in the cell where that surface is planar (a lower bound otherwise).
    pub fn embedded_area_vector_m2(&self, i: usize, j: usize, k: usize) -> Vec3 {
        let a = self.open_face_areas_m2(i, j, k);
        if self.fluid_fraction[self.cell_index(i, j, k)] <= 0.0 {
            return Vec3::zeros();
        }
        Vec3::new(a[0] - a[1], a[2] - a[3], a[4] - a[5])
    }

    /// Σ fraction × h³, m³.
    pub fn fluid_volume_m3(&self) -> f64 {
        self.fluid_fraction.iter().sum::<f64>() * self.cell_size_m.powi(3)
    }

    /// Σ aperture × h² over the domain-boundary faces of `patch`, m².
    pub fn boundary_area_m2(&self, patch: PatchId) -> f64 {
        let h2 = self.cell_size_m * self.cell_size_m;
        [(&self.aperture_x, &self.face_patch_x), (&self.aperture_y, &self.face_patch_y), (&self.aperture_z, &self.face_patch_z)]
            .iter()
            .map(|(a, p)| a.iter().zip(p.iter()).filter(|(_, q)| **q == patch).map(|(a, _)| *a).sum::<f64>())
            .sum::<f64>()
            * h2
            + 0.0 // an empty float sum is -0.0; report +0
    }

    pub fn report(&self) -> VoxelReport {
        let cells_fluid = self.fluid_fraction.iter().filter(|&&f| f >= 1.0).count();
        let cells_solid = self.fluid_fraction.iter().filter(|&&f| f <= 0.0).count();
        let cells_cut = self.fluid_fraction.len() - cells_fluid - cells_solid;
        let volume = self.fluid_volume_m3();
        let patches = self
            .patches
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let id = i as PatchId;
                let open = [&self.face_patch_x, &self.face_patch_y, &self.face_patch_z].iter().map(|v| v.iter().filter(|&&q| q == id).count()).sum();
                PatchReport {
                    name: p.name.clone(),
                    kind: p.kind,
                    cut_cells: self.cell_patch.iter().filter(|&&q| q == id).count(),
                    open_boundary_faces: open,
                    area_from_apertures_mm2: self.boundary_area_m2(id) * 1e6,
                    analytic_area_mm2: self.analytic_patch_area_m2.get(i).copied().flatten().map(|a| a * 1e6),
                }
            })
            .collect();
        VoxelReport {
            dims: self.dims,
            cell_size_mm: self.cell_size_m * 1e3,
            cells_fluid,
            cells_cut,
            cells_solid,
            fluid_volume_mm3: volume * 1e9,
            analytic_fluid_volume_mm3: self.analytic_fluid_volume_m3.map(|v| v * 1e9),
            fluid_volume_relative_error: self.analytic_fluid_volume_m3.map(|a| (volume - a) / a),
            patches,
        }
    }

    /// Writes one PNG with three mid-plane sections of the fluid fraction (see [`super::voxel`]).
    pub fn write_sections_png(&self, path: &Path) -> Result<(), GeometryError> {
        super::sections::write_sections_png(self, path)
    }
}
