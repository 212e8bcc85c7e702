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
//! - [`fluid`]: incompressible RANS (k-omega SST) on the cut-cell MAC grid.
//! - [`dem`]: the carriers' soft-sphere DEM (Hertz-Mindlin, rolling friction, device walls).
//! - [`coupling`]: the four-way fluid-particle exchange (model A: fluid fraction, drag, lift).
//! - [`tracers`]: the fines as one-way Lagrangian tracers with turbulent dispersion.
//! - [`sim`]: the simulation, its stage schedule and the step.
//! - [`observe`]: diagnostics, the paper's analytic estimates, the relaxation fit.
//! - [`io`]: outputs (summary.json, series.csv, PNG), live input, the streaming and recording sinks.
//! - [`validate`]: the headline claims checked against their tolerances (`dpisim validate`).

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
pub mod validate;

/// Vectors and points in metres (SI inside).
pub type Vec3 = nalgebra::Vector3<f64>;
