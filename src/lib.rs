//! dpisim: a live CFD-DEM simulator of dry powder inhalers.
//!
//! The physics follows Ponzini et al., "Coupled CFD-DEM model for dry powder inhalers
//! simulation", Powder Technology 385 (2021) 199–226. The module map (see ARCHITECTURE.md):
//!
//! - [`case`]: the case-file schema (TOML), defaults, validation, `--set` overrides.
//! - [`geometry`]: signed-distance primitives and CSG, the parametric test rig, STL import and
//!   export, voxelisation onto the Cartesian grid.
//! - [`profile`]: inhalation profiles (paper eqs. A1, A2, ramps, CSV series, patient presets) and
//!   the lumped device model dp = (R Q)^2 (+ inertance).
//! - [`fluid`], [`dem`], [`coupling`], [`tracers`]: the solvers (filled by later stages).
//! - [`sim`]: the simulation, its stage schedule and the step.
//! - [`observe`]: diagnostics.
//! - [`io`]: outputs (summary.json, series.csv, PNG) and, later, streaming sinks.

pub mod case;
pub mod coupling;
pub mod dem;
pub mod fluid;
pub mod geometry;
pub mod io;
pub mod observe;
pub mod profile;
pub mod sim;
pub mod tracers;

/// Vectors and points in metres (SI inside).
pub type Vec3 = nalgebra::Vector3<f64>;
