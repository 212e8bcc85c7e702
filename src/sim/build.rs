//! Case -> the parts of a run, once: one `Drive` (which every stage borrows, so a live input
//! drives the fluid and the particles alike), one device, one voxelisation.
//!
//! The device is built only for a scene that has one (fluid, carriers or fines); the drive-only
//! scene runs on the lumped device model and needs none.

use std::path::Path;
use std::sync::Arc;

use crate::case::Case;
use crate::geometry::Device;
use crate::profile::Drive;

use super::{FluidScene, Schedule, SimError, Stage};

/// What `build` makes of a case.
pub struct Built {
    pub drive: Drive,
    /// The device, when a stage needs it.
    pub device: Option<Arc<Device>>,
    /// The air flow, when the schedule has the fluid stage.
    pub fluid: Option<FluidScene>,
}

/// Builds the drive, the device and (with a fluid) the voxels and the fluid solver of `case`.
pub fn build(case: &Case, base_dir: &Path, schedule: &Schedule) -> Result<Built, SimError> {
    let mut drive = crate::profile::build(&case.drive, base_dir)?;
    drive.extend_horizon(case.case.end_time_s);
    let has = |s: Stage| schedule.stages.contains(&s);
    let device = if has(Stage::Fluid) || has(Stage::Dem) || has(Stage::Tracers) {
        let geo = |e: crate::geometry::GeometryError| SimError::Geometry(e.to_string());
        Some(Arc::new(crate::geometry::build(&case.geometry, base_dir).map_err(geo)?))
    } else {
        None
    };
    let fluid = match (&device, has(Stage::Fluid)) {
        (Some(device), true) => {
            let mut problems = crate::case::Problems::default();
            case.output.validate_probes("output", device, &mut problems);
            if !problems.is_empty() {
                return Err(SimError::Fluid(problems.to_string()));
            }
            let voxels = device
                .voxelise(case.geometry.cell_size_mm * 1e-3)
                .map_err(|e| SimError::Geometry(e.to_string()))?;
            Some(FluidScene::new(case, &voxels, &drive)?)
        }
        _ => None,
    };
    Ok(Built { drive, device, fluid })
}
