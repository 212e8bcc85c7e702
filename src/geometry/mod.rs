//! Geometry: the device the air flows through, as a signed distance, and its discretisation.
//!
//! A [`Device`] is a fluid region given by a signed distance `d(x)` (metres, negative inside the
//! fluid) with a patch label on every surface point, its list of named patches (each a wall,
//! an inlet or an outlet) and a domain box. It comes either from the parametric test rig
//! ([`rig`], DESIGN.md §5: CSG of exact primitives, [`sdf`]) or from a user's STL ([`mesh`]).
//! From it:
//!
//! - [`Device::write_stl`]: a closed, consistently oriented multi-solid STL, one solid per patch
//!   (marching tetrahedra, [`export`]), e.g. for OpenFOAM's snappyHexMesh;
//! - [`Device::voxelise`]: the embedded-boundary data of the Cartesian fluid grid
//!   ([`voxel`]): cell fluid fractions, face apertures, wall distance and normal, patch tags.
//!
//! ```text
//! let device = geometry::build(&case.geometry, case_dir)?;   // GeometryConfig, base dir
//! device.write_stl(Path::new("device.stl"), 0.25e-3)?;      // multi-solid ASCII, metres
//! let voxels = device.voxelise(case.geometry.cell_size_mm * 1e-3)?;
//! println!("{}", voxels.report());                          // Display + Serialize
//! voxels.write_sections_png(Path::new("sections.png"))?;
//! let mesh = geometry::read_stl(path, StlUnit::Millimetre)?; // checked closed and oriented
//! ```
//!
//! The fluid region is `body ∩ domain box`: for the rig the inlet channels and the plenum run
//! through the box faces, which carry the inlet and outlet labels; for an STL device the box
//! encloses the mesh with a margin and its faces are closed walls (the inlets and outlets are
//! then triangles of the mesh, i.e. embedded patches of cut cells).

pub mod config;
pub mod export;
pub mod mesh;
pub mod rig;
pub mod sdf;
pub(crate) mod sections;
pub mod voxel;

use std::path::Path;

use serde::Serialize;

pub use config::{GeometryConfig, GeometrySource, StlConfig, StlPatchFile, StlUnit, TestRigConfig};
pub use mesh::{Mesh, MeshSdf, read_stl};
pub use rig::RigDimensions;
pub use sdf::{Aabb, FrustumLabels, PatchId, Sample, Shape};
pub use voxel::{PatchReport, VoxelReport, Voxels};

use crate::Vec3;
use crate::case::Problems;

/// Errors of the geometry module; each names the file or key, what was expected and what found.
#[derive(Debug, thiserror::Error)]
pub enum GeometryError {
    #[error("{file}: {source}")]
    Io { file: String, source: std::io::Error },
    #[error("STL file {file}: {problem}")]
    Stl { file: String, problem: String },
    #[error("invalid geometry configuration:\n{0}")]
    Invalid(Problems),
    #[error("{key}: expected {expected}, found {found}")]
    Value { key: String, expected: String, found: String },
    #[error("{file}: cannot write the PNG: {problem}")]
    Png { file: String, problem: String },
}

/// What a patch is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PatchKind {
    Wall,
    Inlet,
    Outlet,
}

/// A named patch of the fluid surface.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Patch {
    pub name: String,
    pub kind: PatchKind,
}

/// The solid body the fluid lies in (before cutting by the domain box).
#[derive(Debug, Clone)]
pub enum Body {
    /// CSG tree of exact primitives (the test rig); all its surfaces are walls.
    Csg(Shape),
    /// Closed triangle mesh with patch labels.
    Mesh(Box<MeshSdf>),
}

impl Body {
    pub fn eval(&self, p: &Vec3) -> Sample {
        match self {
            Body::Csg(s) => s.eval(p),
            Body::Mesh(m) => m.eval(p),
        }
    }

    /// Distance to the walls only (not to inlet and outlet surfaces), positive in the fluid,
    /// metres. For the rig, `-d_body` (every body surface is a wall; the channel and plenum caps
    /// lie beyond the domain by more than its diagonal); exact away from the junctions of parts,
    /// a lower bound where parts of the union overlap. For a mesh, the distance to the nearest
    /// wall triangle with the sign of the mesh's signed distance.
    pub fn wall_distance(&self, p: &Vec3) -> f64 {
        match self {
            Body::Csg(s) => -s.eval(p).distance_m,
            Body::Mesh(m) => {
                let s = m.eval(p).distance_m;
                let w = m.wall_distance(p);
                if s < 0.0 { w } else { -w }
            }
        }
    }
}

/// A device: fluid signed distance, patches and domain (see the module doc).
#[derive(Debug, Clone)]
pub struct Device {
    pub body: Body,
    /// Nominal domain box (the grid rounds it up to whole cells).
    pub domain: Aabb,
    /// Labels of the domain-box faces (-x, +x, -y, +y, -z, +z).
    pub domain_labels: [PatchId; 6],
    pub patches: Vec<Patch>,
    /// The rig's dimensions, for analytic values (`None` for an STL device).
    pub rig: Option<RigDimensions>,
}

/// Builds the device of a `[geometry]` section; `base_dir` is the case file's folder.
pub fn build(cfg: &GeometryConfig, base_dir: &Path) -> Result<Device, GeometryError> {
    let mut problems = Problems::default();
    cfg.validate("geometry", base_dir, &mut problems);
    if !problems.is_empty() {
        return Err(GeometryError::Invalid(problems));
    }
    match cfg.source {
        GeometrySource::TestRig => {
            let (shape, domain, dims) = rig::rig_shape(&cfg.rig);
            let patches = vec![
                Patch { name: "wall".into(), kind: PatchKind::Wall },
                Patch { name: "inlet_1".into(), kind: PatchKind::Inlet },
                Patch { name: "inlet_2".into(), kind: PatchKind::Inlet },
                Patch { name: "outlet".into(), kind: PatchKind::Outlet },
            ];
            Ok(Device { body: Body::Csg(shape), domain, domain_labels: rig::DOMAIN_LABELS, patches, rig: Some(dims) })
        }
        GeometrySource::Stl => {
            let stl = &cfg.stl;
            let mut mesh = Mesh::default();
            let mut merge = mesh::VertexMerge::default();
            let label = match &stl.path {
                Some(p) => {
                    let path = base_dir.join(p);
                    mesh::read_into(&path, stl.unit, None, &mut mesh, &mut merge)?;
                    path.display().to_string()
                }
                None => {
                    let mut names = Vec::new();
                    for f in &stl.files {
                        let path = base_dir.join(&f.path);
                        mesh::read_into(&path, stl.unit, Some(&f.patch), &mut mesh, &mut merge)?;
                        names.push(path.display().to_string());
                    }
                    names.join(" + ")
                }
            };
            mesh.weld(stl.merge_tolerance_um * 1e-6);
            mesh.check_closed(&label)?;
            for (key, list) in [("geometry.stl.inlets", &stl.inlets), ("geometry.stl.outlets", &stl.outlets)] {
                for name in list {
                    if !mesh.patch_names.contains(name) {
                        return Err(GeometryError::Value {
                            key: key.into(),
                            expected: format!("patch names present in {label} ({})", mesh.patch_names.join(", ")),
                            found: name.clone(),
                        });
                    }
                }
            }
            let patches: Vec<Patch> = mesh
                .patch_names
                .iter()
                .map(|n| {
                    let kind = if stl.inlets.contains(n) {
                        PatchKind::Inlet
                    } else if stl.outlets.contains(n) {
                        PatchKind::Outlet
                    } else {
                        PatchKind::Wall
                    };
                    Patch { name: n.clone(), kind }
                })
                .collect();
            // Domain: the mesh's box with a margin of two cells (at least 0.5 mm), closed faces.
            let mut wall_id = patches.iter().position(|p| p.kind == PatchKind::Wall).map(|i| i as PatchId);
            let mut patches = patches;
            if wall_id.is_none() {
                patches.push(Patch { name: "wall".into(), kind: PatchKind::Wall });
                wall_id = Some((patches.len() - 1) as PatchId);
            }
            let margin = (2.0 * cfg.cell_size_mm * 1e-3).max(0.5e-3);
            let b = mesh.bounds();
            let domain = Aabb::new(b.min - Vec3::repeat(margin), b.max + Vec3::repeat(margin));
            let is_wall: Vec<bool> = patches.iter().map(|p| p.kind == PatchKind::Wall).collect();
            let sdf = MeshSdf::new(mesh, &is_wall);
            Ok(Device { body: Body::Mesh(Box::new(sdf)), domain, domain_labels: [wall_id.unwrap_or(0); 6], patches, rig: None })
        }
    }
}

impl Device {
    /// Fluid signed distance in the nominal domain: `max(d_body, d_box)`.
    pub fn fluid(&self, p: &Vec3) -> Sample {
        self.fluid_in(p, &self.domain)
    }

    /// Fluid signed distance with the body cut by `domain` (the faces labelled as the domain's).
    pub fn fluid_in(&self, p: &Vec3, domain: &Aabb) -> Sample {
        let b = self.body.eval(p);
        let (d, face) = sdf::box_distance(domain, p);
        if d > b.distance_m { Sample { distance_m: d, patch: self.domain_labels[face] } } else { b }
    }

    /// Index of a patch by name.
    pub fn patch_id(&self, name: &str) -> Option<PatchId> {
        self.patches.iter().position(|p| p.name == name).map(|i| i as PatchId)
    }

    /// Exact fluid volume in the nominal domain, m³: the rig's formula ([`rig`]), or for an STL
    /// device the enclosed volume of its (closed) mesh.
    pub fn analytic_fluid_volume_m3(&self) -> Option<f64> {
        self.analytic_fluid_volume_in_m3(&self.domain)
    }

    /// Exact fluid volume of the body cut by `domain`, m³ (for a mesh: its enclosed volume when
    /// the box contains it, `None` otherwise).
    pub fn analytic_fluid_volume_in_m3(&self, domain: &Aabb) -> Option<f64> {
        match (&self.body, &self.rig) {
            (_, Some(r)) => r.fluid_volume_in_m3(domain),
            (Body::Mesh(m), None) => {
                let b = m.mesh.bounds();
                (domain.contains(&b.min) && domain.contains(&b.max)).then(|| m.mesh.signed_volume_m3())
            }
            (Body::Csg(_), None) => None,
        }
    }

    /// Exact area of an inlet or outlet patch, m²: the rig's channel and plenum cross-sections,
    /// or for an STL device the area of the patch's triangles.
    pub fn analytic_patch_area_m2(&self, patch: PatchId) -> Option<f64> {
        let kind = self.patches.get(patch as usize)?.kind;
        if kind == PatchKind::Wall {
            return None;
        }
        match (&self.body, &self.rig) {
            (_, Some(r)) => match patch {
                rig::INLET_1 | rig::INLET_2 => Some(r.inlet_area_m2()),
                rig::OUTLET => Some(r.outlet_area_m2()),
                _ => None,
            },
            (Body::Mesh(m), None) => m.mesh.patch_areas_m2().get(patch as usize).copied(),
            (Body::Csg(_), None) => None,
        }
    }

    /// Closed, outward triangle mesh of the fluid surface at grid spacing `resolution_m`, one
    /// patch label per triangle.
    pub fn surface_mesh(&self, resolution_m: f64) -> Result<Mesh, GeometryError> {
        check_spacing("resolution_m", resolution_m, &self.domain)?;
        let names = self.patches.iter().map(|p| p.name.clone()).collect();
        Ok(export::marching_tetrahedra(&|p| self.fluid(p).distance_m, &|p| self.fluid(p).patch, &self.domain, resolution_m, names))
    }

    /// Writes the fluid surface as an ASCII STL with one solid per patch, in metres.
    pub fn write_stl(&self, path: &Path, resolution_m: f64) -> Result<(), GeometryError> {
        self.surface_mesh(resolution_m)?.write_ascii_multi_solid(path)
    }

    /// Embedded-boundary data on a grid of cubic cells of edge `cell_size_m` (see [`voxel`]).
    pub fn voxelise(&self, cell_size_m: f64) -> Result<Voxels, GeometryError> {
        check_spacing("cell_size_m", cell_size_m, &self.domain)?;
        Ok(voxel::voxelise(self, cell_size_m))
    }
}

/// A grid spacing must be positive and give at most 2^31 nodes over the domain.
fn check_spacing(key: &str, h: f64, domain: &Aabb) -> Result<(), GeometryError> {
    let n = if h.is_finite() && h > 0.0 { (0..3).map(|i| domain.extent()[i] / h + 3.0).product::<f64>() } else { f64::INFINITY };
    if n.is_nan() || n >= 2.0e9 {
        return Err(GeometryError::Value {
            key: key.into(),
            expected: "a positive spacing giving at most 2e9 grid points over the domain".into(),
            found: format!("{h} m ({n:.3e} points)"),
        });
    }
    Ok(())
}
