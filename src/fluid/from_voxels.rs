//! From the geometry's voxels to the fluid domain: [`FluidDomain::from_voxels`].
//!
//! The geometry ([`crate::geometry::voxel`]) and the fluid grid ([`super::domain`]) use the same
//! cells and the same face layouts, so the arrays are copied, not re-indexed:
//!
//! ```text
//!   Voxels                      FluidDomain                 layout (both)
//!   dims                     -> n_cells
//!   cell_size_m, origin_m    -> cell_size_m, origin_m
//!   fluid_fraction           -> fluid_fraction_cell         i + nx (j + ny k)
//!   aperture_x               -> aperture_face_x             i + (nx+1) (j + ny k),  i <= nx
//!   aperture_y               -> aperture_face_y             i + nx (j + (ny+1) k),  j <= ny
//!   aperture_z               -> aperture_face_z             i + nx (j + ny k),      k <= nz
//!   wall_distance_m          -> wall_distance_cell_m        distance to the walls only, > 0 in fluid
//!   face_patch_{x,y,z} on the six box sides -> boundary_patch[side]
//!                               side x: j + ny k;  side y: i + nx k;  side z: i + nx j
//!   patches (name, kind)     -> patches (PatchBc), same order: fluid patch id = geometry PatchId
//! ```
//!
//! - *Patch kinds.* A `wall` patch becomes [`PatchBc::Wall`]; every `inlet` patch gets
//!   [`OpenBoundaries::inlet`] and every `outlet` patch [`OpenBoundaries::outlet`]. The paper's
//!   pressure-driven mode (eq. A2) is [`OpenBoundaries::pressure_drop`]: inlets at ambient
//!   (0 Pa), outlets at `-dp`. A time profile `dp(t)` is then `FluidSolver::set_pressure_function`
//!   on the outlet ids.
//! - *Boundary faces.* A domain-boundary face with a patch tag (the geometry tags the open faces of
//!   inlet and outlet sides, aperture > 0) gets that patch; every other boundary face (a closed
//!   wall side of the box, or the solid part of an inlet side, both with aperture 0) gets the
//!   first wall patch (one is appended if the device has none). On closed faces the patch only
//!   decides the tangential wall treatment of the neighbouring velocities; the aperture 0 already
//!   keeps them shut.
//! - *Wall distance.* The geometry's distance to the wall surfaces, not to the inlet and outlet
//!   sections: the solver places the no-slip wall from it and SST uses it as `y`. The open ends are
//!   not walls, as they must not be.
//! - *Apertures on wall sides.* The geometry writes 0 on the faces of the closed box sides, where
//!   `FluidDomain::new_box` writes 1; the solver never opens a face on a wall patch, so the two
//!   mean the same (the test `adapter_reproduces_new_box_channel` steps both and compares).
//!
//! Not representable: inlet or outlet patches embedded inside the box (an STL device whose
//! inlets are triangles of its mesh, away from the box faces) have cut cells but no boundary
//! faces; the solver prescribes pressure and velocity on box faces only, so such a device is
//! rejected with the patch named, not run with its inlets silently closed.

use super::FluidError;
use super::domain::{FluidDomain, PatchBc, Side};
use crate::geometry::voxel::NO_PATCH;
use crate::geometry::{PatchKind, Voxels};

/// What the open patches of a device prescribe (one value per kind).
#[derive(Clone, Debug, PartialEq)]
pub struct OpenBoundaries {
    /// Condition on every `inlet` patch.
    pub inlet: PatchBc,
    /// Condition on every `outlet` patch.
    pub outlet: PatchBc,
}

impl OpenBoundaries {
    /// The paper's pressure-driven mode (eq. A2): inlets at ambient pressure (0 Pa), outlets at
    /// `-pressure_drop_pa`.
    pub fn pressure_drop(pressure_drop_pa: f64) -> OpenBoundaries {
        OpenBoundaries {
            inlet: PatchBc::Pressure { pressure_pa: 0.0 },
            outlet: PatchBc::Pressure { pressure_pa: -pressure_drop_pa },
        }
    }
}

impl FluidDomain {
    /// The fluid domain of a voxelised device (mapping in the module doc). Fluid patch ids are the
    /// geometry's `PatchId`s (`Device::patch_id(name)`); a `Wall` patch is appended when the device
    /// has none. Errors when the voxel arrays have the wrong sizes, a patch tag names no patch, or
    /// an inlet or outlet patch has no open face on the box (an embedded patch).
    pub fn from_voxels(voxels: &Voxels, open: &OpenBoundaries) -> Result<FluidDomain, FluidError> {
        let bad = |m: String| Err(FluidError::InvalidDomain(m));
        let [nx, ny, nz] = voxels.dims;
        let cells = nx * ny * nz;
        let sizes = [(nx + 1) * ny * nz, nx * (ny + 1) * nz, nx * ny * (nz + 1)];
        if voxels.fluid_fraction.len() != cells || voxels.wall_distance_m.len() != cells {
            return bad(format!(
                "voxels: {cells} cells but fluid_fraction has {} and wall_distance_m {} entries",
                voxels.fluid_fraction.len(),
                voxels.wall_distance_m.len()
            ));
        }
        let apertures = [&voxels.aperture_x, &voxels.aperture_y, &voxels.aperture_z];
        let tags = [&voxels.face_patch_x, &voxels.face_patch_y, &voxels.face_patch_z];
        for a in 0..3 {
            if apertures[a].len() != sizes[a] || tags[a].len() != sizes[a] {
                return bad(format!(
                    "voxels: {} faces normal to axis {a} but aperture has {} and face_patch {} entries",
                    sizes[a],
                    apertures[a].len(),
                    tags[a].len()
                ));
            }
        }

        let mut patches: Vec<PatchBc> = voxels
            .patches
            .iter()
            .map(|p| match p.kind {
                PatchKind::Wall => PatchBc::Wall,
                PatchKind::Inlet => open.inlet.clone(),
                PatchKind::Outlet => open.outlet.clone(),
            })
            .collect();
        let wall = match voxels.patches.iter().position(|p| p.kind == PatchKind::Wall) {
            Some(w) => w as u16,
            None => {
                patches.push(PatchBc::Wall);
                (patches.len() - 1) as u16
            }
        };
        if patches.len() > u16::MAX as usize {
            return bad(format!("{} patches; at most {} fit a patch id", patches.len(), u16::MAX));
        }

        // Boundary faces of each side, in the FluidDomain's side layout.
        let mut open_faces = vec![0usize; voxels.patches.len()];
        let mut boundary_patch: [Vec<u16>; 6] = Default::default();
        for side in Side::ALL {
            let a = side.axis();
            let mut dims = voxels.dims;
            dims[a] += 1;
            let at = if side.is_max() { voxels.dims[a] } else { 0 };
            let (t1, t2) = match a {
                0 => (1, 2),
                1 => (0, 2),
                _ => (0, 1),
            };
            let (n1, n2) = (voxels.dims[t1], voxels.dims[t2]);
            let mut out = Vec::with_capacity(n1 * n2);
            // side x: j + ny k; side y: i + nx k; side z: i + nx j (t1 fastest)
            for c2 in 0..n2 {
                for c1 in 0..n1 {
                    let mut c = [0usize; 3];
                    c[a] = at;
                    c[t1] = c1;
                    c[t2] = c2;
                    let f = c[0] + dims[0] * (c[1] + dims[1] * c[2]);
                    let tag = tags[a][f];
                    let id = if tag == NO_PATCH {
                        wall
                    } else if (tag as usize) < voxels.patches.len() {
                        if apertures[a][f] > 0.0 {
                            open_faces[tag as usize] += 1;
                        }
                        tag
                    } else {
                        return bad(format!(
                            "face {c:?} normal to axis {a} names patch {tag}, but the device has {}",
                            voxels.patches.len()
                        ));
                    };
                    out.push(id);
                }
            }
            boundary_patch[side.index()] = out;
        }
        for (p, patch) in voxels.patches.iter().enumerate() {
            if patch.kind != PatchKind::Wall && open_faces[p] == 0 {
                return bad(format!(
                    "{:?} patch `{}` has no open face on the domain box (an embedded patch): the fluid \
                     solver prescribes inlet and outlet conditions on box faces only",
                    patch.kind, patch.name
                ));
            }
        }

        let domain = FluidDomain {
            n_cells: voxels.dims,
            cell_size_m: voxels.cell_size_m,
            origin_m: voxels.origin_m,
            periodic: [false; 3],
            fluid_fraction_cell: voxels.fluid_fraction.clone(),
            aperture_face_x: voxels.aperture_x.clone(),
            aperture_face_y: voxels.aperture_y.clone(),
            aperture_face_z: voxels.aperture_z.clone(),
            wall_distance_cell_m: voxels.wall_distance_m.clone(),
            boundary_patch,
            patches,
        };
        domain.validate()?;
        Ok(domain)
    }
}
