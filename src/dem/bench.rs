//! A throughput benchmark: a box of N poly-disperse carriers (Table 3 materials), on a cubic
//! lattice at the largest diameter with random velocities of 0.5 m/s, colliding with each other
//! and the box walls under gravity. Reports particle-steps per second of [`DemPipeline::step`].
//! Run it inside a `rayon::ThreadPool` to choose the thread count.
//!
//! The scenes stay those of the LIGGGHTS peer runs (`cases/peers/liggghts`) and of the measured
//! benchmarks: diameters uniform by number in 212–355 um (not the log-normal default of
//! [`SizeDistribution`]) and LIGGGHTS' damping with the clipped force
//! ([`DampingModel::LiggghtsBeta`], `limitForce on`; realised restitution 0.55 for 0.5).

use std::time::Instant;

use super::DemError;
use super::contact::*;
use super::particles::{ParticleSet, SphereSpec};
use super::pipeline::{DemParams, DemPipeline, DemState};
use super::sizes::{SizeDistribution, SplitMix64};
use super::timestep::estimate_time_step;
use super::walls::WallSet;
use crate::Vec3;

/// Result of [`run_steps`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BenchResult {
    pub particles: usize,
    pub steps: usize,
    pub dt_s: f64,
    pub wall_time_s: f64,
    pub particle_steps_per_second: f64,
    /// Mean particle-particle contacts per particle over the timed steps.
    pub mean_contacts_per_particle: f64,
    /// Neighbour-list rebuilds during the timed steps.
    pub neighbour_list_rebuilds: usize,
}

/// The paper's materials (Table 3): particles 5 MPa, walls 10 MPa, ν = 0.45, e = 0.5,
/// μ_s = μ_r = 0.8. Material 0 is the particle, 1 the wall.
pub fn paper_materials() -> MaterialTable {
    let props = InteractionProperties {
        restitution: 0.5,
        sliding_friction: 0.8,
        rolling_friction: 0.8,
        cohesion_energy_density_j_m3: 0.0,
    };
    MaterialTable::new(
        vec![
            Material {
                young_modulus_pa: 5e6,
                poisson_ratio: 0.45,
            },
            Material {
                young_modulus_pa: 10e6,
                poisson_ratio: 0.45,
            },
        ],
        &[(0, 0, props), (0, 1, props), (1, 1, props)],
    )
    .expect("the paper's materials are valid")
}

/// A granular gas: N carriers on a cubic lattice at the largest diameter (`side³` sites filled in
/// order) in a closed box, random velocities of 0.5 m/s, gravity, the paper's materials and
/// dt = 0.2 × min(Rayleigh, Hertz at 2 m/s). Few contacts (~0.2 per particle).
pub fn gas_box_scene(n: usize, seed: u64) -> (DemState, WallSet, DemParams) {
    let side = (n as f64).cbrt().ceil() as usize;
    lattice_scene(n, [side, side, side], 0.5, seed)
}

/// A dense bed: N carriers on a lattice `m × m × 8` (layers of `m²` sites), given random
/// velocities of 0.5 m/s and settled by [`settle_bed`] in a closed box (the box height keeps the
/// lattice height).
pub fn settled_bed_scene(n: usize, seed: u64) -> Result<(DemState, WallSet, DemParams), DemError> {
    let (mut state, walls, params) = bed_box_scene(n, seed);
    settle_bed(&mut state, &walls, &params)?;
    Ok((state, walls, params))
}

/// The bed scene before settling.
pub fn bed_box_scene(n: usize, seed: u64) -> (DemState, WallSet, DemParams) {
    let layers = 8usize.min(n.max(1));
    let m = ((n as f64 / layers as f64).sqrt().ceil() as usize).max(1);
    lattice_scene(n, [m, m, layers], 0.5, seed)
}

/// 6000 steps under 20 g, then 3000 under the scene's gravity.
pub fn settle_bed(
    state: &mut DemState,
    walls: &WallSet,
    params: &DemParams,
) -> Result<(), DemError> {
    let mut pipeline = DemPipeline::new();
    let mut strong = params.clone();
    strong.gravity_m_s2 = params.gravity_m_s2 * 20.0;
    for _ in 0..6000 {
        pipeline.step(state, walls, &strong)?;
    }
    for _ in 0..3000 {
        pipeline.step(state, walls, params)?;
    }
    Ok(())
}

fn lattice_scene(
    n: usize,
    sites: [usize; 3],
    speed_m_s: f64,
    seed: u64,
) -> (DemState, WallSet, DemParams) {
    let density = 1525.0;
    let sizes = SizeDistribution::uniform_by_number(212e-6, 355e-6);
    let mut rng = SplitMix64::new(seed);
    let spacing = sizes.max_diameter_m;
    let mut particles = ParticleSet::new();
    'fill: for z in 0..sites[2] {
        for y in 0..sites[1] {
            for x in 0..sites[0] {
                if particles.len() == n {
                    break 'fill;
                }
                let pos = Vec3::new(x as f64 + 0.5, y as f64 + 0.5, z as f64 + 0.5) * spacing;
                let mut dir = Vec3::new(
                    rng.next_f64() - 0.5,
                    rng.next_f64() - 0.5,
                    rng.next_f64() - 0.5,
                );
                if dir.norm() == 0.0 {
                    dir = Vec3::x();
                }
                let mut s = SphereSpec::at_rest(pos, 0.5 * sizes.sample(&mut rng), density, 0);
                s.velocity = dir.normalize() * speed_m_s;
                particles.add_sphere(s);
            }
        }
    }
    let hi = Vec3::new(sites[0] as f64, sites[1] as f64, sites[2] as f64) * spacing;
    let walls = WallSet::closed_box(Vec3::zeros(), hi, 1);
    let materials = paper_materials();
    let est = estimate_time_step(
        &materials,
        0,
        1,
        0.5 * sizes.min_diameter_m,
        density,
        2.0,
        0.2,
    );
    let mut params = DemParams::new(
        est.recommended_dt_s,
        Vec3::new(0.0, 0.0, -9.81),
        ContactModel {
            damping: DampingModel::LiggghtsBeta,
            ..ContactModel::default()
        },
        materials,
    );
    params.max_speed_m_s = 50.0;
    (DemState::new(particles), walls, params)
}

/// Times `steps` steps of a scene (in the current rayon pool).
pub fn run_steps(
    state: &mut DemState,
    walls: &WallSet,
    params: &DemParams,
    steps: usize,
) -> Result<BenchResult, DemError> {
    let n = state.particles.len();
    let mut pipeline = DemPipeline::new();
    let (mut contacts, mut rebuilds) = (0usize, 0usize);
    let t0 = Instant::now();
    for _ in 0..steps {
        let info = pipeline.step(state, walls, params)?;
        contacts += info.particle_particle_contacts;
        rebuilds += usize::from(info.neighbour_list_rebuilt);
    }
    let wall = t0.elapsed().as_secs_f64();
    Ok(BenchResult {
        particles: n,
        steps,
        dt_s: params.dt_s,
        wall_time_s: wall,
        particle_steps_per_second: (n * steps) as f64 / wall,
        mean_contacts_per_particle: 2.0 * contacts as f64 / (steps * n.max(1)) as f64,
        neighbour_list_rebuilds: rebuilds,
    })
}
