//! The simulation step as a list of named stages (DESIGN.md §3).
//!
//! A scene switches off what it does not need; the [`Schedule`] of a case lists the stages it
//! needs, in step order. `dpisim run` refuses a case whose schedule contains a stage that is not
//! implemented yet, naming each missing stage: it never produces a partial result that looks like
//! a whole one.

use std::fmt;

use crate::case::{Case, CouplingMode};

/// The stages of one step, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stage {
    /// Boundary value at t from the profile or the live input; dose-protector state.
    Drive,
    /// Momentum predictor, pressure projection, turbulence update.
    Fluid,
    /// Fluid quantities at the particles; drag, lift, pressure-gradient and viscous forces.
    CouplingToParticles,
    /// DEM sub-steps: neighbour search, contacts, integration, collision statistics.
    Dem,
    /// Particle volume and momentum deposited on the grid, smoothed (4-way only).
    CouplingToFluid,
    /// Fine tracers with drag, gravity, stochastic dispersion and wall rebound.
    Tracers,
    /// Outlet crossings, emitted mass, pressure drop, flow rate, probes.
    Observe,
    /// A frame handed to the enabled sinks through a bounded channel.
    Publish,
}

impl Stage {
    pub fn name(self) -> &'static str {
        match self {
            Stage::Drive => "drive",
            Stage::Fluid => "fluid",
            Stage::CouplingToParticles => "coupling (fluid to particles)",
            Stage::Dem => "dem",
            Stage::CouplingToFluid => "coupling (particles to fluid)",
            Stage::Tracers => "tracers",
            Stage::Observe => "observe",
            Stage::Publish => "publish",
        }
    }

    /// Whether the stage exists in this build; the ones that do not say which work item adds
    /// them.
    pub fn availability(self) -> Availability {
        match self {
            Stage::Drive | Stage::Observe => Availability::Implemented,
            Stage::Fluid => Availability::Missing("the fluid solver (RANS k-omega SST) is not implemented yet"),
            Stage::CouplingToParticles | Stage::CouplingToFluid => {
                Availability::Missing("fluid-particle coupling is not implemented yet")
            }
            Stage::Dem => Availability::Missing("the DEM stage is not wired into `dpisim run` yet"),
            Stage::Tracers => Availability::Missing("the fine-particle tracers are not implemented yet"),
            Stage::Publish => Availability::Missing("the zenoh / ROS 2 / rerun sinks are not implemented yet"),
        }
    }
}

impl fmt::Display for Stage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Availability {
    Implemented,
    Missing(&'static str),
}

/// The stages a case needs, in step order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Schedule {
    pub stages: Vec<Stage>,
}

impl Schedule {
    pub fn for_case(case: &Case) -> Self {
        let fluid = case.fluid.enabled;
        let carriers = case.carriers.enabled;
        let streaming = case.stream.zenoh.enabled || case.stream.ros2.enabled || case.output.rerun;
        let mut stages = vec![Stage::Drive];
        if fluid {
            stages.push(Stage::Fluid);
        }
        if fluid && carriers {
            stages.push(Stage::CouplingToParticles);
        }
        if carriers {
            stages.push(Stage::Dem);
        }
        if fluid && carriers && case.coupling.mode == CouplingMode::FourWay {
            stages.push(Stage::CouplingToFluid);
        }
        if fluid && case.fines.enabled {
            stages.push(Stage::Tracers);
        }
        stages.push(Stage::Observe);
        if streaming {
            stages.push(Stage::Publish);
        }
        Self { stages }
    }

    /// The stages this build cannot run yet, with the reason.
    pub fn missing(&self) -> Vec<(Stage, &'static str)> {
        self.stages
            .iter()
            .filter_map(|s| match s.availability() {
                Availability::Missing(why) => Some((*s, why)),
                Availability::Implemented => None,
            })
            .collect()
    }
}
