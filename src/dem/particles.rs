//! Particle storage: struct of arrays with stable ids (LAMMPS `x`, `v`, `omega`, `radius`, ...).
//!
//! Invariant: ids are strictly increasing along the storage order. New particles get the next id
//! and are appended; removal keeps the order of the others. Sorting contacts by storage index is
//! therefore the same as sorting them by id, which is what makes contact order (and the contact
//! history, keyed by sorted id pairs) deterministic.
//!
//! `force` and `torque` are part of the state: velocity Verlet starts a step with a half kick from
//! the force of the end of the previous step, so a checkpoint that dropped them would not restart
//! bit-for-bit.

use serde::{Deserialize, Serialize};

use crate::Vec3;

/// Stable particle identifier (never reused within a set).
pub type ParticleId = u64;

/// One sphere to insert (SI units).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SphereSpec {
    pub position: Vec3,
    pub velocity: Vec3,
    pub angular_velocity: Vec3,
    pub radius_m: f64,
    pub density_kg_m3: f64,
    /// Index into the [`MaterialTable`](super::MaterialTable).
    pub material: usize,
}

impl SphereSpec {
    /// A sphere at rest.
    pub fn at_rest(position: Vec3, radius_m: f64, density_kg_m3: f64, material: usize) -> Self {
        Self {
            position,
            velocity: Vec3::zeros(),
            angular_velocity: Vec3::zeros(),
            radius_m,
            density_kg_m3,
            material,
        }
    }
}

/// Carrier particles as struct of arrays. Plain, serialisable state.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ParticleSet {
    pub id: Vec<ParticleId>,
    /// Centre position (m).
    pub position: Vec<Vec3>,
    /// Centre velocity (m/s).
    pub velocity: Vec<Vec3>,
    /// Angular velocity (rad/s).
    pub angular_velocity: Vec<Vec3>,
    /// Total force of the last force evaluation, gravity included (N).
    pub force: Vec<Vec3>,
    /// Total torque of the last force evaluation (N m).
    pub torque: Vec<Vec3>,
    /// Force from outside the DEM (fluid drag, lift, pressure gradient: the coupling writes it,
    /// typically once per fluid step, and it is held over the DEM sub-steps) (N). Included in
    /// `force` at every evaluation.
    pub external_force: Vec<Vec3>,
    /// Radius (m).
    pub radius: Vec<f64>,
    /// Mass (kg).
    pub mass: Vec<f64>,
    /// Moment of inertia of a solid sphere, 2/5 m r^2 (kg m^2).
    pub moment_of_inertia: Vec<f64>,
    /// Material index into the material table.
    pub material: Vec<usize>,
    next_id: ParticleId,
    /// True when particles were added since the last force evaluation: the pipeline then computes
    /// forces before the first half kick (LAMMPS `setup()`).
    forces_stale: bool,
}

impl ParticleSet {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn len(&self) -> usize {
        self.id.len()
    }

    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }

    /// Appends a solid sphere and returns its id.
    pub fn add_sphere(&mut self, spec: SphereSpec) -> ParticleId {
        let id = self.next_id;
        self.next_id += 1;
        let volume = 4.0 / 3.0 * std::f64::consts::PI * spec.radius_m.powi(3);
        let mass = spec.density_kg_m3 * volume;
        self.id.push(id);
        self.position.push(spec.position);
        self.velocity.push(spec.velocity);
        self.angular_velocity.push(spec.angular_velocity);
        self.force.push(Vec3::zeros());
        self.torque.push(Vec3::zeros());
        self.external_force.push(Vec3::zeros());
        self.radius.push(spec.radius_m);
        self.mass.push(mass);
        self.moment_of_inertia
            .push(0.4 * mass * spec.radius_m * spec.radius_m);
        self.material.push(spec.material);
        self.forces_stale = true;
        id
    }

    /// Keeps the particles for which `keep(index)` is true, preserving order (and so the id
    /// ordering invariant).
    pub fn retain(&mut self, mut keep: impl FnMut(usize) -> bool) {
        let flags: Vec<bool> = (0..self.len()).map(&mut keep).collect();
        fn filter<T>(v: &mut Vec<T>, flags: &[bool]) {
            let mut k = 0;
            v.retain(|_| {
                let f = flags[k];
                k += 1;
                f
            });
        }
        filter(&mut self.id, &flags);
        filter(&mut self.position, &flags);
        filter(&mut self.velocity, &flags);
        filter(&mut self.angular_velocity, &flags);
        filter(&mut self.force, &flags);
        filter(&mut self.torque, &flags);
        filter(&mut self.external_force, &flags);
        filter(&mut self.radius, &flags);
        filter(&mut self.mass, &flags);
        filter(&mut self.moment_of_inertia, &flags);
        filter(&mut self.material, &flags);
        // The forces are not recomputed: a removed particle's push on a neighbour it touched is
        // still in that neighbour's force for the next half kick (an O(dt) impulse, once). A
        // recomputation would instead break the bitwise continuity with a run that never held
        // the particle.
    }

    /// Storage index of a particle id (binary search: ids are sorted).
    pub fn index_of(&self, id: ParticleId) -> Option<usize> {
        self.id.binary_search(&id).ok()
    }

    pub fn max_radius(&self) -> f64 {
        self.radius.iter().copied().fold(0.0, f64::max)
    }

    /// Total linear momentum (kg m/s).
    pub fn linear_momentum(&self) -> Vec3 {
        self.velocity
            .iter()
            .zip(&self.mass)
            .fold(Vec3::zeros(), |acc, (v, m)| acc + v * *m)
    }

    /// Translational kinetic energy (J).
    pub fn translational_kinetic_energy(&self) -> f64 {
        (0..self.len())
            .map(|i| 0.5 * self.mass[i] * self.velocity[i].norm_squared())
            .sum()
    }

    /// Translational plus rotational kinetic energy (J).
    pub fn kinetic_energy(&self) -> f64 {
        (0..self.len())
            .map(|i| {
                0.5 * self.mass[i] * self.velocity[i].norm_squared()
                    + 0.5 * self.moment_of_inertia[i] * self.angular_velocity[i].norm_squared()
            })
            .sum()
    }

    pub(crate) fn forces_stale(&self) -> bool {
        self.forces_stale
    }

    pub(crate) fn mark_forces_current(&mut self) {
        self.forces_stale = false;
    }
}
