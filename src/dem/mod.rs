//! Carrier particles: soft-sphere DEM (Hertz-Mindlin with tangential history, rolling friction,
//! optional simplified JKR cohesion), walls from signed distances, Verlet/cell-list neighbour
//! search, collision statistics, poly-disperse sizes, dose filling (issue 5; paper §2.2.2,
//! Table 3).
//!
//! The pieces, rapier-style (state apart from workspace):
//! - state: [`ParticleSet`] (struct of arrays with stable ids, including the coupling's
//!   `external_force`), [`ContactHistory`] (tangential and rolling springs keyed by sorted id
//!   pairs), [`CollisionStatistics`], bundled in [`DemState`] — plain serialisable data, a
//!   checkpoint (restart from a clone is bitwise; through serde_json see the note in the tests);
//! - workspace: [`DemPipeline`] (neighbour list, contact buffers), whose [`DemPipeline::step`]
//!   advances a state by one velocity-Verlet step;
//! - configuration: [`DemParams`] with the [`ContactModel`] (one closed enum per mechanism:
//!   normal, damping, tangential, rolling, cohesion, attraction) and the [`MaterialTable`] (every
//!   material pair, so particle-particle and particle-wall parameters differ freely);
//! - geometry: [`WallSet`] of planes, closures or any [`WallSdf`] (e.g. a [`SampledSdf`] grid),
//!   optionally translating;
//! - time step: [`estimate_time_step`], [`check_time_step`] (Rayleigh and Hertz times);
//! - filling: [`insert_without_overlap`], [`settle`], [`bed_report`]; sizes: [`SizeDistribution`]
//!   (default: the paper's dose as a truncated log-normal by number, see [`sizes`]) with the
//!   seeded [`SplitMix64`].
//!
//! The contact laws and their equations are documented in [`contact`]; the time-step limits in
//! [`timestep`]; the integrator, neighbour search and determinism in [`pipeline`]; the verification
//! tests (with their measured errors) in `tests/dem.rs`.
//!
//! References: Di Renzo & Di Maio, Chem. Eng. Sci. 59 (2004) 525 (Hertz-Mindlin in DEM);
//! Tsuji, Tanaka & Ishida, Powder Technol. 71 (1992) 239 (damping ∝ δ^{1/4});
//! Thornton, Cummins & Cleary, Powder Technol. 233 (2013) 30 (restitution of clipped contacts);
//! Ai, Chen, Rotter & Ooi, Powder Technol. 206 (2011) 269 (CDT, EPSD rolling resistance);
//! Chung & Ooi, Granular Matter 13 (2011) 643 (verification tests);
//! LIGGGHTS documentation, `gran model hertz`, `tangential history`, `rolling_friction cdt/epsd`,
//! `cohesion sjkr` (damping from restitution); Johnson, Contact Mechanics (1985).

pub mod bench;
pub mod contact;
pub mod fill;
pub mod particles;
pub mod pipeline;
pub mod sizes;
pub mod stats;
pub mod timestep;
pub mod walls;

pub use contact::{
    CohesionModel, ContactModel, ContactState, DampingModel, InteractionProperties,
    MIN_RESTITUTION, Material, MaterialError, MaterialTable, NormalAttraction, NormalModel,
    PairCoefficients, RollingModel, TangentialModel, clipped_hertz_damping_factor,
    clipped_hertz_restitution,
};
pub use fill::{
    BedReport, DoseAmount, FillError, Insertion, InsertionRegion, SettleCriterion, SettleReport,
    bed_report, insert_without_overlap, settle,
};
pub use particles::{ParticleId, ParticleSet, SphereSpec};
pub use pipeline::{ContactHistory, DemError, DemParams, DemPipeline, DemState, StepInfo};
pub use sizes::{SizeDistribution, SizeWeighting, SplitMix64};
pub use stats::{CollisionStatistics, ImpactTally};
pub use timestep::{
    TimeStepEstimate, check_time_step, estimate_time_step, hertz_contact_time_s,
    hertz_max_overlap_m, rayleigh_time_s,
};
pub use walls::{SampledSdf, Wall, WallSdf, WallSet, WallShape};
