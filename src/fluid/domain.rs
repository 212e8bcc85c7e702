//! The grid and the embedded boundary as plain arrays.
//!
//! Cells are cubes of edge `h = cell_size_m`; cell `(i, j, k)` spans
//! `origin + h [i, i+1] x h [j, j+1] x h [k, k+1]` and is stored at `i + nx (j + ny k)`.
//! Faces normal to axis `a` live on a grid with one more entry along `a`: the x-faces
//! `(i, j, k)`, `i = 0..=nx`, sit at `x = origin.x + i h` and are stored at
//! `i + (nx+1) (j + ny k)`; likewise for y and z.
//!
//! The embedded boundary (DESIGN.md §4) is given by
//! - `fluid_fraction_cell`: the open volume fraction of each cell, in [0, 1];
//! - `aperture_face_{x,y,z}`: the open area fraction of each face, in [0, 1];
//! - `wall_distance_cell_m`: the signed distance to the wall at each cell centre, positive in the
//!   fluid (the SDF). The solver interpolates it linearly to face centres to place the no-slip
//!   wall between a velocity point and its solid neighbour (see `solver`).
//!
//! The six sides of the box carry one patch id per boundary face (`boundary_patch`), an index into
//! `patches`, which says what the face is: a no-slip wall, a prescribed pressure, or a prescribed
//! velocity. An axis flagged periodic ignores its two sides.

use serde::{Deserialize, Serialize};

use super::FluidError;
use crate::Vec3;

/// What a boundary patch prescribes. Values may be changed between steps
/// (`FluidSolver::set_patch`, `FluidSolver::set_pressure_function`); the kind may not.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum PatchBc {
    /// No-slip, impermeable, at rest.
    Wall,
    /// Prescribed static pressure (Pa, relative to ambient) on the boundary face; the normal
    /// velocity follows from the momentum equation, the tangential velocity has zero gradient.
    Pressure { pressure_pa: f64 },
    /// Prescribed velocity (m/s): its normal component is the flux through the face, its
    /// tangential components are a no-slip condition for a moving wall (a cavity lid).
    Velocity { velocity_m_s: Vec3 },
}

/// One side of the box: `2 * axis + (1 if the max side)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Side {
    XMin,
    XMax,
    YMin,
    YMax,
    ZMin,
    ZMax,
}

impl Side {
    pub const ALL: [Side; 6] = [Side::XMin, Side::XMax, Side::YMin, Side::YMax, Side::ZMin, Side::ZMax];
    /// The axis normal to this side (0 = x, 1 = y, 2 = z).
    pub fn axis(self) -> usize {
        self.index() / 2
    }
    /// True for the side at the far end of its axis.
    pub fn is_max(self) -> bool {
        self.index() % 2 == 1
    }
    /// Position in `FluidDomain::boundary_patch`.
    pub fn index(self) -> usize {
        self as usize
    }
    pub fn from_axis(axis: usize, is_max: bool) -> Side {
        Side::ALL[2 * axis + is_max as usize]
    }
}

/// Grid description and embedded-boundary data (plain data; the geometry module fills it).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FluidDomain {
    /// Cells along x, y, z.
    pub n_cells: [usize; 3],
    /// Cell edge length h (m).
    pub cell_size_m: f64,
    /// Corner of cell (0, 0, 0) with the smallest coordinates (m).
    pub origin_m: Vec3,
    /// Periodic axes (x, y, z); the sides of a periodic axis are ignored.
    pub periodic: [bool; 3],
    /// Open volume fraction per cell, in [0, 1].
    pub fluid_fraction_cell: Vec<f64>,
    /// Open area fraction of the x-faces, (nx+1) ny nz entries.
    pub aperture_face_x: Vec<f64>,
    /// Open area fraction of the y-faces, nx (ny+1) nz entries.
    pub aperture_face_y: Vec<f64>,
    /// Open area fraction of the z-faces, nx ny (nz+1) entries.
    pub aperture_face_z: Vec<f64>,
    /// Signed distance to the wall at cell centres (m), positive in the fluid.
    pub wall_distance_cell_m: Vec<f64>,
    /// Patch id per boundary face, per side (`Side::index`). Side x: `j + ny k`; side y:
    /// `i + nx k`; side z: `i + nx j`.
    pub boundary_patch: [Vec<u16>; 6],
    /// The patches; `boundary_patch` indexes into this.
    pub patches: Vec<PatchBc>,
}

/// A distance far larger than any domain: "no wall nearby".
pub const FAR_FROM_WALL_M: f64 = 1.0e30;

impl FluidDomain {
    /// An all-fluid box whose six sides are one no-slip wall patch (id 0).
    pub fn new_box(n_cells: [usize; 3], cell_size_m: f64, origin_m: Vec3) -> FluidDomain {
        let [nx, ny, nz] = n_cells;
        let n = nx * ny * nz;
        FluidDomain {
            n_cells,
            cell_size_m,
            origin_m,
            periodic: [false; 3],
            fluid_fraction_cell: vec![1.0; n],
            aperture_face_x: vec![1.0; (nx + 1) * ny * nz],
            aperture_face_y: vec![1.0; nx * (ny + 1) * nz],
            aperture_face_z: vec![1.0; nx * ny * (nz + 1)],
            wall_distance_cell_m: vec![FAR_FROM_WALL_M; n],
            boundary_patch: [
                vec![0; ny * nz],
                vec![0; ny * nz],
                vec![0; nx * nz],
                vec![0; nx * nz],
                vec![0; nx * ny],
                vec![0; nx * ny],
            ],
            patches: vec![PatchBc::Wall],
        }
    }

    /// Adds a patch and returns its id.
    pub fn add_patch(&mut self, bc: PatchBc) -> u16 {
        self.patches.push(bc);
        (self.patches.len() - 1) as u16
    }

    /// Puts a whole side on one patch.
    pub fn set_side(&mut self, side: Side, patch: u16) {
        self.boundary_patch[side.index()].iter_mut().for_each(|p| *p = patch);
    }

    pub fn n_cells_total(&self) -> usize {
        self.n_cells.iter().product()
    }

    /// Face-grid dimensions for faces normal to `axis`.
    pub fn face_dims(&self, axis: usize) -> [usize; 3] {
        let mut d = self.n_cells;
        d[axis] += 1;
        d
    }

    pub fn aperture(&self, axis: usize) -> &[f64] {
        match axis {
            0 => &self.aperture_face_x,
            1 => &self.aperture_face_y,
            _ => &self.aperture_face_z,
        }
    }

    pub fn cell_index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.n_cells[0] * (j + self.n_cells[1] * k)
    }

    /// Centre of cell (i, j, k) (m).
    pub fn cell_centre_m(&self, i: usize, j: usize, k: usize) -> Vec3 {
        let h = self.cell_size_m;
        self.origin_m + Vec3::new((i as f64 + 0.5) * h, (j as f64 + 0.5) * h, (k as f64 + 0.5) * h)
    }

    /// Centre of face `(i, j, k)` normal to `axis` (m).
    pub fn face_centre_m(&self, axis: usize, c: [usize; 3]) -> Vec3 {
        let h = self.cell_size_m;
        let mut x = [c[0] as f64 + 0.5, c[1] as f64 + 0.5, c[2] as f64 + 0.5];
        x[axis] -= 0.5;
        self.origin_m + Vec3::new(x[0] * h, x[1] * h, x[2] * h)
    }

    /// Index of boundary face on `side` at the tangential cell coordinates of cell `c`.
    pub fn boundary_face_index(&self, side: Side, c: [usize; 3]) -> usize {
        let [nx, ny, _] = self.n_cells;
        match side.axis() {
            0 => c[1] + ny * c[2],
            1 => c[0] + nx * c[2],
            _ => c[0] + nx * c[1],
        }
    }

    /// Checks sizes and ranges; the solver calls this.
    pub fn validate(&self) -> Result<(), FluidError> {
        let bad = |m: String| Err(FluidError::InvalidDomain(m));
        let [nx, ny, nz] = self.n_cells;
        if nx == 0 || ny == 0 || nz == 0 {
            return bad(format!("n_cells {:?} must all be at least 1", self.n_cells));
        }
        if !(self.cell_size_m > 0.0 && self.cell_size_m.is_finite()) {
            return bad(format!("cell_size_m = {} must be positive and finite", self.cell_size_m));
        }
        let n = nx * ny * nz;
        if self.fluid_fraction_cell.len() != n || self.wall_distance_cell_m.len() != n {
            return bad(format!(
                "cell arrays: expected {n} entries, found fluid_fraction_cell {} and wall_distance_cell_m {}",
                self.fluid_fraction_cell.len(),
                self.wall_distance_cell_m.len()
            ));
        }
        for a in 0..3 {
            let d = self.face_dims(a);
            let want = d[0] * d[1] * d[2];
            if self.aperture(a).len() != want {
                return bad(format!(
                    "aperture_face_{}: expected {want} entries, found {}",
                    ["x", "y", "z"][a],
                    self.aperture(a).len()
                ));
            }
            if let Some(v) = self.aperture(a).iter().find(|v| !(0.0..=1.0).contains(*v)) {
                return bad(format!("aperture_face_{} has {v}, outside [0, 1]", ["x", "y", "z"][a]));
            }
        }
        if let Some(v) = self.fluid_fraction_cell.iter().find(|v| !(0.0..=1.0).contains(*v)) {
            return bad(format!("fluid_fraction_cell has {v}, outside [0, 1]"));
        }
        if self.wall_distance_cell_m.iter().any(|v| v.is_nan()) {
            return bad("wall_distance_cell_m has NaN".into());
        }
        for side in Side::ALL {
            let a = side.axis();
            let want = match a {
                0 => ny * nz,
                1 => nx * nz,
                _ => nx * ny,
            };
            let b = &self.boundary_patch[side.index()];
            if b.len() != want {
                return bad(format!("boundary_patch[{side:?}]: expected {want} entries, found {}", b.len()));
            }
            if let Some(p) = b.iter().find(|p| **p as usize >= self.patches.len()) {
                return bad(format!("boundary_patch[{side:?}] names patch {p}, but there are {}", self.patches.len()));
            }
        }
        Ok(())
    }
}
