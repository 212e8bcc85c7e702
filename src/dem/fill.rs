//! Filling: a dose of carriers inserted without overlaps into a region, settled under gravity
//! until its kinetic energy is below a threshold, and the settled bed reported (count, fill
//! height, solid fraction, maximum overlap, coordination).
//!
//! Insertion is random sequential addition: each particle draws a diameter from the size
//! distribution, then up to `max_attempts_per_particle` uniform positions in the region (the
//! sphere entirely inside), and takes the first that overlaps no particle already present. The
//! check is against all present particles (O(N²): fine for doses of ~1000 particles). The same
//! seed gives the same dose and positions (see [`SplitMix64`]).
//!
//! The region is a closed set of shapes for now (box, upright cylinder); the real dose cup comes
//! from the geometry module later, with its walls as a [`WallSdf`](super::WallSdf).

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::particles::{ParticleSet, SphereSpec};
use super::pipeline::{DemError, DemParams, DemPipeline, DemState, StepInfo};
use super::sizes::{SizeDistribution, SplitMix64};
use super::walls::WallSet;
use crate::Vec3;

/// Where particles are inserted.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum InsertionRegion {
    /// Axis-aligned box `[lo, hi]`.
    Box { lo: Vec3, hi: Vec3 },
    /// Upright cylinder (axis +z) from `base_centre` up by `height_m`.
    Cylinder {
        base_centre: Vec3,
        radius_m: f64,
        height_m: f64,
    },
}

impl InsertionRegion {
    /// A uniform random centre such that a sphere of radius `r` lies inside; `None` if it cannot.
    fn sample_centre(&self, r: f64, rng: &mut SplitMix64) -> Option<Vec3> {
        match *self {
            InsertionRegion::Box { lo, hi } => {
                let (a, b) = (lo + Vec3::repeat(r), hi - Vec3::repeat(r));
                if (0..3).any(|k| a[k] > b[k]) {
                    return None;
                }
                Some(Vec3::new(
                    a.x + rng.next_f64() * (b.x - a.x),
                    a.y + rng.next_f64() * (b.y - a.y),
                    a.z + rng.next_f64() * (b.z - a.z),
                ))
            }
            InsertionRegion::Cylinder {
                base_centre,
                radius_m,
                height_m,
            } => {
                let (rho_max, h) = (radius_m - r, height_m - 2.0 * r);
                if rho_max < 0.0 || h < 0.0 {
                    return None;
                }
                // Uniform in the disc: radius sqrt(u).
                let rho = rho_max * rng.next_f64().sqrt();
                let phi = 2.0 * PI * rng.next_f64();
                let z = r + h * rng.next_f64();
                Some(base_centre + Vec3::new(rho * phi.cos(), rho * phi.sin(), z))
            }
        }
    }
}

/// How much to insert.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum DoseAmount {
    /// Particles until the total mass first reaches this (kg).
    Mass {
        kilograms: f64,
    },
    Count {
        particles: usize,
    },
}

/// What to insert, and where.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Insertion {
    pub region: InsertionRegion,
    pub sizes: SizeDistribution,
    pub amount: DoseAmount,
    pub density_kg_m3: f64,
    pub material: usize,
    pub seed: u64,
    pub max_attempts_per_particle: usize,
}

#[derive(Debug, Error, PartialEq)]
pub enum FillError {
    #[error(
        "could not place particle {placed} (diameter {diameter_m:.3e} m) without overlap after {attempts} attempts: the insertion region is too small for the dose"
    )]
    RegionFull {
        placed: usize,
        diameter_m: f64,
        attempts: usize,
    },
    #[error(
        "the bed did not settle: kinetic energy {kinetic_energy_j:.3e} J above the threshold {threshold_j:.3e} J after {steps} steps"
    )]
    NotSettled {
        kinetic_energy_j: f64,
        threshold_j: f64,
        steps: u64,
    },
    #[error(transparent)]
    Dem(#[from] DemError),
}

/// Inserts the dose into `particles` (appended, new ids); returns how many were inserted.
pub fn insert_without_overlap(
    particles: &mut ParticleSet,
    insertion: &Insertion,
) -> Result<usize, FillError> {
    let mut rng = SplitMix64::new(insertion.seed);
    let mut placed = 0usize;
    let mut mass = 0.0;
    loop {
        let done = match insertion.amount {
            DoseAmount::Mass { kilograms } => mass >= kilograms,
            DoseAmount::Count { particles: n } => placed >= n,
        };
        if done {
            return Ok(placed);
        }
        let d = insertion.sizes.sample(&mut rng);
        let r = 0.5 * d;
        let mut found = None;
        for _ in 0..insertion.max_attempts_per_particle {
            let Some(c) = insertion.region.sample_centre(r, &mut rng) else {
                break;
            };
            let free = particles
                .position
                .iter()
                .zip(&particles.radius)
                .all(|(x, &rx)| {
                    let reach = r + rx;
                    (x - c).norm_squared() >= reach * reach
                });
            if free {
                found = Some(c);
                break;
            }
        }
        let Some(c) = found else {
            return Err(FillError::RegionFull {
                placed,
                diameter_m: d,
                attempts: insertion.max_attempts_per_particle,
            });
        };
        particles.add_sphere(SphereSpec::at_rest(
            c,
            r,
            insertion.density_kg_m3,
            insertion.material,
        ));
        mass += insertion.density_kg_m3 * PI / 6.0 * d.powi(3);
        placed += 1;
    }
}

/// When a bed counts as settled.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SettleCriterion {
    /// Settled when the translational kinetic energy is below
    /// `relative_kinetic_energy × Σ m_i g d_i`: the energy of lifting every particle by its own
    /// diameter, times this fraction (default 1e-4: a mean speed of ~sqrt(2e-4 g d) ≈ 0.7 mm/s for
    /// 280 um carriers). Rotation is left out on purpose: none of the contact laws resists
    /// twisting (spin about the contact normal; CDT and EPSD act on rolling only, as in
    /// LIGGGHTS), so a particle resting on the floor can keep spinning about the vertical
    /// forever without moving (seen: one of 515 carriers at 219 rad/s, 3.9e-12 J, above the
    /// threshold of 3e-12 J on its own).
    pub relative_kinetic_energy: f64,
    /// Give up after this many steps.
    pub max_steps: u64,
    /// Check the criterion every this many steps (and only after at least this many).
    pub check_every: u64,
}

impl Default for SettleCriterion {
    fn default() -> Self {
        Self {
            relative_kinetic_energy: 1e-4,
            max_steps: 2_000_000,
            check_every: 500,
        }
    }
}

/// Result of [`settle`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SettleReport {
    pub steps: u64,
    /// Translational kinetic energy at the end (J).
    pub kinetic_energy_j: f64,
    pub threshold_j: f64,
    /// The last step's information (contacts, maximum overlap).
    pub last_step: StepInfo,
}

/// Steps until the criterion holds.
pub fn settle(
    pipeline: &mut DemPipeline,
    state: &mut DemState,
    walls: &WallSet,
    params: &DemParams,
    criterion: &SettleCriterion,
) -> Result<SettleReport, FillError> {
    let g = params.gravity_m_s2.norm();
    let p = &state.particles;
    let threshold = criterion.relative_kinetic_energy
        * (0..p.len())
            .map(|i| p.mass[i] * g * 2.0 * p.radius[i])
            .sum::<f64>();
    let mut steps = 0;
    loop {
        let last = pipeline.step(state, walls, params)?;
        steps += 1;
        if steps % criterion.check_every.max(1) == 0 {
            let ke = state.particles.translational_kinetic_energy();
            if ke < threshold {
                return Ok(SettleReport {
                    steps,
                    kinetic_energy_j: ke,
                    threshold_j: threshold,
                    last_step: last,
                });
            }
            if steps >= criterion.max_steps {
                return Err(FillError::NotSettled {
                    kinetic_energy_j: ke,
                    threshold_j: threshold,
                    steps,
                });
            }
        }
    }
}

/// Description of a settled bed on a horizontal floor.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BedReport {
    pub particles: usize,
    pub mass_kg: f64,
    /// Highest particle top above the floor (m).
    pub fill_height_m: f64,
    /// Particle volume / (cross-section × fill height).
    pub solid_fraction_below_fill_height: f64,
    /// Solid fraction of the horizontal slab from one largest diameter above the floor to two
    /// below the fill height (exact sphere-slab volumes), away from the floor and the rough top
    /// (but not from the side walls). `None` if the bed is too shallow for such a slab.
    pub solid_fraction_core: Option<f64>,
    /// Largest overlap divided by the smaller diameter of its contact.
    pub max_overlap_over_diameter: f64,
    /// Mean number of particle-particle contacts per particle.
    pub coordination_number: f64,
}

/// Volume of the part of a sphere (centre height z, radius r) between heights a < b.
fn sphere_slab_volume(z: f64, r: f64, a: f64, b: f64) -> f64 {
    let lo = (a - z).max(-r);
    let hi = (b - z).min(r);
    if hi <= lo {
        return 0.0;
    }
    let f = |t: f64| r * r * t - t * t * t / 3.0;
    PI * (f(hi) - f(lo))
}

/// Reports the bed in `state` on the floor `z = floor_z_m` in a container of horizontal
/// cross-section `cross_section_m2`; `last_step` is the information of the last step (overlaps,
/// contacts).
pub fn bed_report(
    state: &DemState,
    floor_z_m: f64,
    cross_section_m2: f64,
    last_step: &StepInfo,
) -> BedReport {
    let p = &state.particles;
    let n = p.len();
    let fill = p
        .position
        .iter()
        .zip(&p.radius)
        .map(|(x, r)| x.z + r - floor_z_m)
        .fold(0.0, f64::max);
    let volume: f64 = p.radius.iter().map(|r| 4.0 / 3.0 * PI * r.powi(3)).sum();
    let d_max = 2.0 * p.max_radius();
    let (a, b) = (floor_z_m + d_max, floor_z_m + fill - 2.0 * d_max);
    let core = (b > a).then(|| {
        let v: f64 = (0..n)
            .map(|i| sphere_slab_volume(p.position[i].z, p.radius[i], a, b))
            .sum();
        v / (cross_section_m2 * (b - a))
    });
    BedReport {
        particles: n,
        mass_kg: p.mass.iter().sum(),
        fill_height_m: fill,
        solid_fraction_below_fill_height: volume / (cross_section_m2 * fill),
        solid_fraction_core: core,
        max_overlap_over_diameter: 0.5 * last_step.max_overlap_ratio,
        coordination_number: 2.0 * last_step.particle_particle_contacts as f64 / n.max(1) as f64,
    }
}
