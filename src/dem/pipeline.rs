//! The DEM step: neighbour search, contacts, velocity Verlet.
//!
//! ## Integration (velocity Verlet, as LAMMPS `fix nve/sphere`)
//! ```text
//! v += F/m dt/2,  ω += T/I dt/2          (half kick with the force of the previous step)
//! x += v dt                              (drift)
//! F, T = contacts(x, v, ω) + m g         (forces at the new positions, half-step velocities)
//! v += F/m dt/2,  ω += T/I dt/2          (second half kick)
//! ```
//! Forces depend on velocities (damping, friction direction): they see the half-step velocities for
//! the spring increments (the exact mean velocity over the drift) and the end-of-step prediction
//! `v + F_old/m dt/2` for rates, which keeps the scheme second order for the dissipative forces
//! (the plain half-step velocity, as in LAMMPS/LIGGGHTS, is first order: -2.5 % on e = 0.1 at
//! dt = t_c/100). Orientation is not tracked (spheres). The first step after particles were added computes the
//! forces once before the first half kick (LAMMPS `setup()`), with the springs not advanced.
//!
//! ## Neighbour search
//! A Verlet list (pairs closer than `r_i + r_j + skin`) built from a cell list with cells of the
//! largest diameter plus the skin over the particles' bounding box (counting sort, so each cell
//! lists its particles in index order; particle i tests the 27 cells around its own against
//! `j > i`). The list is rebuilt when a particle has moved more than half the skin since the
//! last build, or when particles were added or removed. The same list holds, per particle, the
//! walls within `r + skin` (LIGGGHTS' wall neighbour lists), so that a particle does not test
//! every wall every step.
//!
//! ## Determinism
//! Particles are processed in fixed chunks of [`CHUNK`] indices (the chunking does not depend on
//! the number of threads); each chunk lists its contacts sorted by `(i, j)` and by `(i, wall)`,
//! and evaluates them in parallel across chunks. The forces are then summed in that order —
//! with one thread by the pass itself as it goes (one sweep over the particles, no contact
//! buffers), gathered per particle in parallel with more (the same additions in the same order
//! per particle, see `compute_forces`) — so the floating-point sums, and therefore
//! the whole trajectory, are bitwise identical for any thread count. Each pair force is applied as `+f` to i and `-f` to j, so momentum is
//! conserved to round-off.
//!
//! ## Contact history
//! Keyed by sorted id pairs `(id_i, id_j)`, `id_i < id_j`, and by `(id, wall index)` for walls;
//! stored as sorted vectors, read by a merge cursor per chunk (the contacts of a chunk come in
//! key order), rebuilt every step with the contacts that
//! have positive overlap (a contact that opens forgets its springs).

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::contact::*;
use super::particles::{ParticleId, ParticleSet};
use super::stats::CollisionStatistics;
use super::walls::WallSet;
use crate::Vec3;

/// Particles per work chunk (fixed: determinism must not depend on the thread count).
pub const CHUNK: usize = 128;

/// Contact history, keyed by sorted particle ids (and particle id, wall index for walls).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ContactHistory {
    /// Sorted by key, `key.0 < key.1`.
    pub particle_pairs: Vec<((ParticleId, ParticleId), ContactState)>,
    /// Sorted by key.
    pub particle_walls: Vec<((ParticleId, usize), ContactState)>,
}

impl ContactHistory {
    pub fn particle_pair(&self, a: ParticleId, b: ParticleId) -> Option<&ContactState> {
        let key = if a < b { (a, b) } else { (b, a) };
        self.particle_pairs
            .binary_search_by(|e| e.0.cmp(&key))
            .ok()
            .map(|k| &self.particle_pairs[k].1)
    }

    pub fn particle_wall(&self, id: ParticleId, wall: usize) -> Option<&ContactState> {
        self.particle_walls
            .binary_search_by(|e| e.0.cmp(&(id, wall)))
            .ok()
            .map(|k| &self.particle_walls[k].1)
    }
}

/// The DEM state: everything a checkpoint needs.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DemState {
    pub particles: ParticleSet,
    pub history: ContactHistory,
    /// Collisions since the last `take_interval()`.
    pub collisions: CollisionStatistics,
    pub time_s: f64,
    pub steps: u64,
}

impl DemState {
    pub fn new(particles: ParticleSet) -> Self {
        Self {
            particles,
            ..Self::default()
        }
    }
}

/// Parameters of the DEM step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DemParams {
    pub dt_s: f64,
    pub gravity_m_s2: Vec3,
    pub model: ContactModel,
    pub materials: MaterialTable,
    /// A particle faster than this stops the run with [`DemError::AbsurdSpeed`] (m/s).
    pub max_speed_m_s: f64,
    /// Verlet skin of the neighbour list as a fraction of the largest diameter; the list is
    /// rebuilt when a particle has moved more than half the skin.
    pub neighbour_skin_fraction: f64,
}

impl DemParams {
    /// Defaults: no gravity change from the given one, `max_speed_m_s` = 100, skin 0.1 diameter.
    pub fn new(
        dt_s: f64,
        gravity_m_s2: Vec3,
        model: ContactModel,
        materials: MaterialTable,
    ) -> Self {
        Self {
            dt_s,
            gravity_m_s2,
            model,
            materials,
            max_speed_m_s: 100.0,
            neighbour_skin_fraction: 0.1,
        }
    }
}

/// What one step did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepInfo {
    /// Time at the end of the step (s).
    pub time_s: f64,
    pub particle_particle_contacts: usize,
    pub particle_wall_contacts: usize,
    pub particle_particle_started: usize,
    pub particle_wall_started: usize,
    /// Largest overlap divided by the smaller radius of its contact.
    pub max_overlap_ratio: f64,
    /// Whether the neighbour list was rebuilt in this step.
    pub neighbour_list_rebuilt: bool,
}

#[derive(Debug, Error, PartialEq)]
pub enum DemError {
    #[error("non-finite force or torque on particle {id} at ({:.6e}, {:.6e}, {:.6e}) m, t = {time_s:.9e} s", position.x, position.y, position.z)]
    NonFiniteForce {
        id: ParticleId,
        position: Vec3,
        time_s: f64,
    },
    #[error("particle {id} at ({:.6e}, {:.6e}, {:.6e}) m moves at {speed_m_s:.3e} m/s (limit {limit_m_s} m/s), t = {time_s:.9e} s", position.x, position.y, position.z)]
    AbsurdSpeed {
        id: ParticleId,
        position: Vec3,
        speed_m_s: f64,
        limit_m_s: f64,
        time_s: f64,
    },
    #[error(
        "time step {dt_s:.3e} s is too large for the materials: Rayleigh time {rayleigh_time_s:.3e} s, Hertz time {hertz_time_s:.3e} s, allowed {max_fraction} of the smaller"
    )]
    TimeStepTooLarge {
        dt_s: f64,
        rayleigh_time_s: f64,
        hertz_time_s: f64,
        max_fraction: f64,
    },
    #[error("DEM parameter {name} must be finite and non-negative, found {value}")]
    InvalidParameter { name: &'static str, value: f64 },
    #[error("time step must be positive and finite, found {dt_s} s")]
    InvalidTimeStep { dt_s: f64 },
    #[error("particle {id} has material {material}, the table has {materials} materials")]
    UnknownMaterial {
        id: ParticleId,
        material: usize,
        materials: usize,
    },
    #[error(
        "particles spread over {extent_m:?} m need {cells} neighbour cells (limit {limit}); a particle has escaped the domain"
    )]
    DomainTooLarge {
        extent_m: [f64; 3],
        cells: usize,
        limit: usize,
    },
}

#[derive(Clone, Copy, Debug)]
struct PairContact {
    i: usize,
    j: usize,
    forces: ContactForces,
    state: ContactState,
    is_new: bool,
    overlap_ratio: f64,
}

#[derive(Clone, Copy, Debug)]
struct WallContact {
    i: usize,
    wall: usize,
    forces: ContactForces,
    state: ContactState,
    is_new: bool,
    overlap_ratio: f64,
}

#[derive(Default)]
struct ChunkBuffers {
    pairs: Vec<PairContact>,
    walls: Vec<WallContact>,
    /// `pair_first[l]..pair_first[l + 1]` indexes `pairs` for the chunk's l-th particle; the
    /// same for walls (used by the parallel gather).
    pair_first: Vec<u32>,
    wall_first: Vec<u32>,
}

/// Where a contact pass hands its contacts, in (i, j) and (i, wall) order.
trait ContactSink {
    fn pair(&mut self, c: &PairContact);
    fn wall(&mut self, c: &WallContact);
    /// After particle i's pair contacts.
    fn pairs_done(&mut self) {}
    /// After particle i's wall contacts.
    fn walls_done(&mut self) {}
}

/// One chunk's buffers (the parallel pass).
impl ContactSink for ChunkBuffers {
    #[inline(always)]
    fn pair(&mut self, c: &PairContact) {
        self.pairs.push(*c);
    }
    #[inline(always)]
    fn wall(&mut self, c: &WallContact) {
        self.walls.push(*c);
    }
    #[inline(always)]
    fn pairs_done(&mut self) {
        self.pair_first.push(self.pairs.len() as u32);
    }
    #[inline(always)]
    fn walls_done(&mut self) {
        self.wall_first.push(self.walls.len() as u32);
    }
}

/// The serial end of a pass: the new history, the statistics and, with `forces`, the force and
/// torque sums (`+f` on i, `-f` on j), in contact order.
struct HistorySink<'a> {
    forces: Option<(&'a mut [Vec3], &'a mut [Vec3])>,
    ids: &'a [ParticleId],
    new_pairs: &'a mut Vec<((ParticleId, ParticleId), ContactState)>,
    new_walls: &'a mut Vec<((ParticleId, usize), ContactState)>,
    /// Where the started collisions are recorded (none at set-up).
    collisions: Option<&'a mut CollisionStatistics>,
    info: &'a mut StepInfo,
}

impl ContactSink for HistorySink<'_> {
    #[inline(always)]
    fn pair(&mut self, c: &PairContact) {
        if let Some((force, torque)) = &mut self.forces {
            force[c.i] += c.forces.force_i;
            force[c.j] -= c.forces.force_i;
            torque[c.i] += c.forces.torque_i;
            torque[c.j] += c.forces.torque_j;
        }
        self.new_pairs
            .push(((self.ids[c.i], self.ids[c.j]), c.state));
        self.info.max_overlap_ratio = self.info.max_overlap_ratio.max(c.overlap_ratio);
        if c.is_new {
            self.info.particle_particle_started += 1;
            if let Some(stats) = &mut self.collisions {
                stats.particle_particle.record(c.forces.approach_speed);
            }
        }
    }
    #[inline(always)]
    fn wall(&mut self, c: &WallContact) {
        if let Some((force, torque)) = &mut self.forces {
            force[c.i] += c.forces.force_i;
            torque[c.i] += c.forces.torque_i;
        }
        self.new_walls.push(((self.ids[c.i], c.wall), c.state));
        self.info.max_overlap_ratio = self.info.max_overlap_ratio.max(c.overlap_ratio);
        if c.is_new {
            self.info.particle_wall_started += 1;
            if let Some(stats) = &mut self.collisions {
                stats.particle_wall.record(c.forces.approach_speed);
            }
        }
    }
}

/// Where [`contact_pass`] puts the contacts: straight into the sums (one thread) or into the
/// chunks' buffers (in parallel).
enum Target<'s, 'a> {
    Serial(&'s mut HistorySink<'a>),
    Chunks(&'s mut [ChunkBuffers]),
}

/// Cell list over the bounding box of the particles.
#[derive(Default)]
struct CellGrid {
    origin: Vec3,
    inv_cell: f64,
    dims: [usize; 3],
    /// `cell_start[c]..cell_start[c+1]` indexes `sorted`.
    cell_start: Vec<usize>,
    sorted: Vec<usize>,
    cell_of: Vec<usize>,
}

impl CellGrid {
    fn build(&mut self, particles: &ParticleSet, cell: f64) -> Result<(), DemError> {
        let n = particles.len();
        let mut lo = Vec3::repeat(f64::INFINITY);
        let mut hi = Vec3::repeat(f64::NEG_INFINITY);
        for p in &particles.position {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        let cell = if cell > 0.0 { cell } else { 1.0 };
        self.origin = lo;
        self.inv_cell = 1.0 / cell;
        let extent = hi - lo;
        let mut total: usize = 1;
        let limit = 64 * n + (1 << 22);
        for a in 0..3 {
            let d = (extent[a] * self.inv_cell).floor();
            let d = if d.is_finite() && d < 1e12 {
                d as usize + 1
            } else {
                usize::MAX / 4
            };
            self.dims[a] = d;
            total = total.saturating_mul(d);
        }
        if total > limit {
            return Err(DemError::DomainTooLarge {
                extent_m: [extent.x, extent.y, extent.z],
                cells: total,
                limit,
            });
        }
        self.cell_start.clear();
        self.cell_start.resize(total + 1, 0);
        self.cell_of.clear();
        for p in &particles.position {
            let c = self.cell_index(&self.cell_coords(p));
            self.cell_of.push(c);
            self.cell_start[c + 1] += 1;
        }
        for c in 0..total {
            self.cell_start[c + 1] += self.cell_start[c];
        }
        self.sorted.clear();
        self.sorted.resize(n, 0);
        // Fill with a moving cursor per cell; reuse the counts by walking back afterwards.
        let mut cursor = self.cell_start.clone();
        for (i, &c) in self.cell_of.iter().enumerate() {
            self.sorted[cursor[c]] = i;
            cursor[c] += 1;
        }
        Ok(())
    }

    #[inline]
    fn cell_coords(&self, p: &Vec3) -> [usize; 3] {
        let r = (p - self.origin) * self.inv_cell;
        [
            (r.x as usize).min(self.dims[0] - 1),
            (r.y as usize).min(self.dims[1] - 1),
            (r.z as usize).min(self.dims[2] - 1),
        ]
    }

    #[inline]
    fn cell_index(&self, c: &[usize; 3]) -> usize {
        (c[2] * self.dims[1] + c[1]) * self.dims[0] + c[0]
    }

    /// Appends to `out` the indices `j > i` in the 27 cells around particle i (unsorted).
    #[inline]
    fn candidates(&self, i: usize, p: &Vec3, out: &mut Vec<usize>) {
        let c = self.cell_coords(p);
        let range = |k: usize, d: usize| k.saturating_sub(1)..=(k + 1).min(d - 1);
        for z in range(c[2], self.dims[2]) {
            for y in range(c[1], self.dims[1]) {
                for x in range(c[0], self.dims[0]) {
                    let cell = self.cell_index(&[x, y, z]);
                    for &j in &self.sorted[self.cell_start[cell]..self.cell_start[cell + 1]] {
                        if j > i {
                            out.push(j);
                        }
                    }
                }
            }
        }
    }
}

/// Per-chunk output of a neighbour-list build: counts and entries of the particle and wall lists.
#[derive(Default)]
struct ChunkLists {
    pair_counts: Vec<usize>,
    pairs: Vec<usize>,
    wall_counts: Vec<usize>,
    walls: Vec<usize>,
    candidates: Vec<usize>,
}

/// Verlet neighbour list: for each particle i the indices `j > i` (sorted) within
/// `r_i + r_j + skin`, and the walls within `r_i + skin`, when it was built. Valid while no
/// particle and no wall has moved more than skin/2 (then no pair or particle-wall gap can have
/// closed by more than the skin). For walls this assumes a 1-Lipschitz signed distance (a true
/// distance, as planes, the closures of the tests and a fine [`SampledSdf`](super::SampledSdf)
/// are); a wall whose shape changes in place needs [`DemPipeline::invalidate_neighbours`].
#[derive(Default)]
struct NeighbourList {
    grid: CellGrid,
    /// `offsets[i]..offsets[i+1]` indexes `neighbours`.
    offsets: Vec<usize>,
    neighbours: Vec<usize>,
    /// `wall_offsets[i]..wall_offsets[i+1]` indexes `walls` (wall indices, increasing).
    wall_offsets: Vec<usize>,
    walls: Vec<usize>,
    reference_positions: Vec<Vec3>,
    reference_wall_displacements: Vec<Vec3>,
    ids: Vec<ParticleId>,
    skin_m: f64,
    chunk_lists: Vec<ChunkLists>,
    builds: u64,
}

impl NeighbourList {
    fn is_valid(&self, particles: &ParticleSet, walls: &WallSet, skin_m: f64) -> bool {
        if self.ids != particles.id
            || self.skin_m != skin_m
            || self.builds == 0
            || self.reference_wall_displacements.len() != walls.len()
        {
            return false;
        }
        let limit = 0.25 * skin_m * skin_m;
        let walls_moved = walls
            .walls
            .iter()
            .zip(&self.reference_wall_displacements)
            .any(|(w, d0)| {
                let moved2 = (w.displacement_m - d0).norm_squared();
                moved2.is_nan() || moved2 >= limit
            });
        if walls_moved {
            return false;
        }
        let max_disp2 = particles
            .position
            .par_iter()
            .zip(self.reference_positions.par_iter())
            .map(|(x, x0)| (x - x0).norm_squared())
            .reduce(|| 0.0, f64::max);
        max_disp2 < limit
    }

    fn build(
        &mut self,
        particles: &ParticleSet,
        walls: &WallSet,
        skin_m: f64,
    ) -> Result<(), DemError> {
        let n = particles.len();
        self.grid
            .build(particles, 2.0 * particles.max_radius() + skin_m)?;
        let n_chunks = n.div_ceil(CHUNK);
        if self.chunk_lists.len() < n_chunks {
            self.chunk_lists.resize_with(n_chunks, Default::default);
        }
        let grid = &self.grid;
        self.chunk_lists[..n_chunks]
            .par_iter_mut()
            .enumerate()
            .for_each(|(c, out)| {
                out.pair_counts.clear();
                out.pairs.clear();
                out.wall_counts.clear();
                out.walls.clear();
                for i in c * CHUNK..((c + 1) * CHUNK).min(n) {
                    let xi = particles.position[i];
                    let ri = particles.radius[i];
                    out.candidates.clear();
                    grid.candidates(i, &xi, &mut out.candidates);
                    out.candidates.sort_unstable();
                    let before = out.pairs.len();
                    for &j in &out.candidates {
                        let reach = ri + particles.radius[j] + skin_m;
                        if (xi - particles.position[j]).norm_squared() < reach * reach {
                            out.pairs.push(j);
                        }
                    }
                    out.pair_counts.push(out.pairs.len() - before);
                    let before = out.walls.len();
                    for (w, wall) in walls.walls.iter().enumerate() {
                        // A NaN distance keeps the wall in the list (the contact reports it).
                        let d = wall.distance_and_normal(&xi).0;
                        if d.is_nan() || d < ri + skin_m {
                            out.walls.push(w);
                        }
                    }
                    out.wall_counts.push(out.walls.len() - before);
                }
            });
        self.offsets.clear();
        self.offsets.push(0);
        self.neighbours.clear();
        self.wall_offsets.clear();
        self.wall_offsets.push(0);
        self.walls.clear();
        for out in &self.chunk_lists[..n_chunks] {
            for &k in &out.pair_counts {
                let last = *self.offsets.last().unwrap_or(&0);
                self.offsets.push(last + k);
            }
            self.neighbours.extend_from_slice(&out.pairs);
            for &k in &out.wall_counts {
                let last = *self.wall_offsets.last().unwrap_or(&0);
                self.wall_offsets.push(last + k);
            }
            self.walls.extend_from_slice(&out.walls);
        }
        self.reference_positions.clear();
        self.reference_positions
            .extend_from_slice(&particles.position);
        self.reference_wall_displacements.clear();
        self.reference_wall_displacements
            .extend(walls.walls.iter().map(|w| w.displacement_m));
        self.ids.clear();
        self.ids.extend_from_slice(&particles.id);
        self.skin_m = skin_m;
        self.builds += 1;
        Ok(())
    }

    #[inline]
    fn of(&self, i: usize) -> &[usize] {
        &self.neighbours[self.offsets[i]..self.offsets[i + 1]]
    }

    #[inline]
    fn walls_of(&self, i: usize) -> &[usize] {
        &self.walls[self.wall_offsets[i]..self.wall_offsets[i + 1]]
    }
}

/// Scratch of the DEM step (no state: a checkpoint does not need it; a fresh pipeline rebuilds
/// its neighbour list and gives bitwise the same results, since the list only bounds the search).
#[derive(Default)]
pub struct DemPipeline {
    neighbours: NeighbourList,
    chunks: Vec<ChunkBuffers>,
    velocity_pred: Vec<Vec3>,
    omega_pred: Vec<Vec3>,
    new_pairs: Vec<((ParticleId, ParticleId), ContactState)>,
    new_walls: Vec<((ParticleId, usize), ContactState)>,
    /// Per particle j, the pair contacts `(chunk, index)` in which it is the second body, in
    /// contact order: `reverse[reverse_start[j]..reverse_start[j + 1]]` (parallel gather).
    reverse_start: Vec<u32>,
    reverse: Vec<(u32, u32)>,
}

struct PassInput<'a> {
    particles: &'a ParticleSet,
    history: &'a ContactHistory,
    walls: &'a WallSet,
    materials: &'a MaterialTable,
    neighbours: &'a NeighbourList,
    /// End-of-step predictions `v + F_old/m dt/2`, `ω + T_old/I dt/2`, per particle.
    velocity_pred: &'a [Vec3],
    omega_pred: &'a [Vec3],
    dt_increment_s: f64,
}

impl DemPipeline {
    pub fn new() -> Self {
        Self::default()
    }

    /// Forces a neighbour-list rebuild at the next step (needed only when a wall's shape was
    /// changed in place; particle insertion/removal and wall translation are detected).
    pub fn invalidate_neighbours(&mut self) {
        self.neighbours.builds = 0;
    }

    /// Advances the state by `params.dt_s`. On error the state is left as it was at the failing
    /// evaluation, for inspection.
    pub fn step(
        &mut self,
        state: &mut DemState,
        walls: &WallSet,
        params: &DemParams,
    ) -> Result<StepInfo, DemError> {
        let dt = params.dt_s;
        if !(dt.is_finite() && dt > 0.0) {
            return Err(DemError::InvalidTimeStep { dt_s: dt });
        }
        for (name, value) in [
            ("neighbour_skin_fraction", params.neighbour_skin_fraction),
            ("max_speed_m_s", params.max_speed_m_s),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(DemError::InvalidParameter { name, value });
            }
        }
        if let Some(i) = state
            .particles
            .material
            .iter()
            .position(|&m| m >= params.materials.len())
        {
            return Err(DemError::UnknownMaterial {
                id: state.particles.id[i],
                material: state.particles.material[i],
                materials: params.materials.len(),
            });
        }
        let n = state.particles.len();
        self.velocity_pred.resize(n, Vec3::zeros());
        self.omega_pred.resize(n, Vec3::zeros());
        if state.particles.forces_stale() {
            // Set-up: the "predictions" are the current velocities (no increment).
            self.velocity_pred
                .copy_from_slice(&state.particles.velocity);
            self.omega_pred
                .copy_from_slice(&state.particles.angular_velocity);
            self.compute_forces(state, walls, params, 0.0, false)?;
            state.particles.mark_forces_current();
        }
        kick_drift_predict(
            &mut state.particles,
            dt,
            &mut self.velocity_pred,
            &mut self.omega_pred,
        );
        let mut info = self.compute_forces(state, walls, params, dt, true)?;
        kick(&mut state.particles, dt);
        state.time_s += dt;
        state.steps += 1;
        info.time_s = state.time_s;
        let p = &state.particles;
        let limit2 = params.max_speed_m_s * params.max_speed_m_s;
        if let Some(i) = p.velocity.iter().position(|v| {
            let s = v.norm_squared();
            s.is_nan() || s > limit2
        }) {
            return Err(DemError::AbsurdSpeed {
                id: p.id[i],
                position: p.position[i],
                speed_m_s: p.velocity[i].norm(),
                limit_m_s: params.max_speed_m_s,
                time_s: state.time_s,
            });
        }
        Ok(info)
    }

    /// Forces and torques at the current positions and velocities (gravity and the external force
    /// included), stored in the particle set; the history is replaced by that of the touching
    /// contacts. `self.velocity_pred`, `self.omega_pred` must hold the end-of-step predictions
    /// (written by `kick_drift_predict`; the velocities themselves at set-up).
    fn compute_forces(
        &mut self,
        state: &mut DemState,
        walls: &WallSet,
        params: &DemParams,
        dt_increment_s: f64,
        record: bool,
    ) -> Result<StepInfo, DemError> {
        let n = state.particles.len();
        let skin_m = params.neighbour_skin_fraction * 2.0 * state.particles.max_radius();
        let mut rebuilt = false;
        if n > 0 && !self.neighbours.is_valid(&state.particles, walls, skin_m) {
            self.neighbours.build(&state.particles, walls, skin_m)?;
            rebuilt = true;
        }
        let n_chunks = n.div_ceil(CHUNK);
        if self.chunks.len() < n_chunks {
            self.chunks.resize_with(n_chunks, ChunkBuffers::default);
        }
        // Accumulation in (i, j) order: bitwise independent of the thread count. With one thread,
        // one serial sweep over the particles evaluates the contacts and adds their forces at
        // once (no contact buffers). With more, the contacts are evaluated per chunk into
        // buffers and the forces gathered per particle in parallel: particle k adds its contacts
        // as the second body j (by increasing i, through a reverse list), then its own pair
        // contacts (by increasing j), then its walls, starting from gravity plus the external
        // force — the order in which the serial sweep adds them, so both give the same bits; the
        // history and the statistics are then collected serially from the buffers.
        let g = params.gravity_m_s2;
        self.new_pairs.clear();
        self.new_walls.clear();
        let mut info = StepInfo {
            neighbour_list_rebuilt: rebuilt,
            ..StepInfo::default()
        };
        let p = &mut state.particles;
        let mut force = std::mem::take(&mut p.force);
        let mut torque = std::mem::take(&mut p.torque);
        let serial = rayon::current_num_threads() == 1;
        if serial {
            for i in 0..n {
                force[i] = g * p.mass[i] + p.external_force[i];
                torque[i] = Vec3::zeros();
            }
        }
        {
            let mut sink = HistorySink {
                forces: serial.then_some((&mut force[..], &mut torque[..])),
                ids: &state.particles.id,
                new_pairs: &mut self.new_pairs,
                new_walls: &mut self.new_walls,
                collisions: record.then_some(&mut state.collisions),
                info: &mut info,
            };
            // The particle set without its forces and torques (taken out above; the pass does
            // not read them).
            let input = PassInput {
                particles: &state.particles,
                history: &state.history,
                walls,
                materials: &params.materials,
                neighbours: &self.neighbours,
                velocity_pred: &self.velocity_pred,
                omega_pred: &self.omega_pred,
                dt_increment_s,
            };
            if serial {
                dispatch(&params.model, &input, Target::Serial(&mut sink));
            } else {
                dispatch(
                    &params.model,
                    &input,
                    Target::Chunks(&mut self.chunks[..n_chunks]),
                );
                for chunk in &self.chunks[..n_chunks] {
                    for c in &chunk.pairs {
                        sink.pair(c);
                    }
                    for c in &chunk.walls {
                        sink.wall(c);
                    }
                }
            }
        }
        let p = &mut state.particles;
        p.force = force;
        p.torque = torque;
        if !serial {
            self.gather_forces_parallel(p, g, n_chunks);
        }
        info.particle_particle_contacts = self.new_pairs.len();
        info.particle_wall_contacts = self.new_walls.len();
        std::mem::swap(&mut state.history.particle_pairs, &mut self.new_pairs);
        std::mem::swap(&mut state.history.particle_walls, &mut self.new_walls);

        if let Some(i) = (0..n).find(|&i| {
            !(p.force[i].iter().all(|x| x.is_finite()) && p.torque[i].iter().all(|x| x.is_finite()))
        }) {
            return Err(DemError::NonFiniteForce {
                id: p.id[i],
                position: p.position[i],
                time_s: state.time_s + dt_increment_s,
            });
        }
        Ok(info)
    }
}

impl DemPipeline {
    /// Forces and torques (gravity and the external force included) gathered per particle in
    /// parallel, in the order of the serial sweep (see `compute_forces`).
    fn gather_forces_parallel(&mut self, p: &mut ParticleSet, g: Vec3, n_chunks: usize) {
        let n = p.len();
        let chunks = &self.chunks[..n_chunks];
        self.reverse_start.clear();
        self.reverse_start.resize(n + 1, 0);
        let mut total_pairs = 0usize;
        for chunk in chunks {
            total_pairs += chunk.pairs.len();
            for c in &chunk.pairs {
                self.reverse_start[c.j + 1] += 1;
            }
        }
        for k in 0..n {
            self.reverse_start[k + 1] += self.reverse_start[k];
        }
        self.reverse.clear();
        self.reverse.resize(total_pairs, (0, 0));
        // Fill with a cursor per particle, in contact order (so by increasing i for each j).
        let mut cursor = std::mem::take(&mut self.reverse_start);
        for (ci, chunk) in chunks.iter().enumerate() {
            for (e, c) in chunk.pairs.iter().enumerate() {
                let slot = &mut cursor[c.j];
                self.reverse[*slot as usize] = (ci as u32, e as u32);
                *slot += 1;
            }
        }
        // `cursor[k]` is now the end of k's range, the start of k + 1's.
        cursor.rotate_right(1);
        cursor[0] = 0;
        self.reverse_start = cursor;
        let (reverse_start, reverse) = (&self.reverse_start, &self.reverse);
        let (mass, external) = (&p.mass, &p.external_force);
        p.force
            .par_iter_mut()
            .zip(p.torque.par_iter_mut())
            .enumerate()
            .with_min_len(CHUNK)
            .for_each(|(k, (f, t))| {
                let mut force = g * mass[k] + external[k];
                let mut torque = Vec3::zeros();
                for &(ci, e) in &reverse[reverse_start[k] as usize..reverse_start[k + 1] as usize] {
                    let c = &chunks[ci as usize].pairs[e as usize];
                    force -= c.forces.force_i;
                    torque += c.forces.torque_j;
                }
                let chunk = &chunks[k / CHUNK];
                let l = k % CHUNK;
                for c in
                    &chunk.pairs[chunk.pair_first[l] as usize..chunk.pair_first[l + 1] as usize]
                {
                    force += c.forces.force_i;
                    torque += c.forces.torque_i;
                }
                for c in
                    &chunk.walls[chunk.wall_first[l] as usize..chunk.wall_first[l + 1] as usize]
                {
                    force += c.forces.force_i;
                    torque += c.forces.torque_i;
                }
                *f = force;
                *t = torque;
            });
    }
}

/// First half kick `v += F/m dt/2`, `ω += T/I dt/2`, drift `x += v dt`, and the end-of-step
/// predictions `v + F/m dt/2`, `ω + T/I dt/2` from the same (previous) force, for the force
/// pass (see the module docs), in one parallel pass.
fn kick_drift_predict(p: &mut ParticleSet, dt: f64, v_pred: &mut [Vec3], w_pred: &mut [Vec3]) {
    let h = 0.5 * dt;
    let (force, torque, mass, inertia) = (&p.force, &p.torque, &p.mass, &p.moment_of_inertia);
    p.position
        .par_iter_mut()
        .zip(p.velocity.par_iter_mut())
        .zip(p.angular_velocity.par_iter_mut())
        .zip(v_pred.par_iter_mut().zip(w_pred.par_iter_mut()))
        .enumerate()
        .with_min_len(256)
        .for_each(|(i, (((x, v), w), (vp, wp)))| {
            let dv = force[i] * (h / mass[i]);
            let dw = torque[i] * (h / inertia[i]);
            *v += dv;
            *w += dw;
            *x += *v * dt;
            *vp = *v + dv;
            *wp = *w + dw;
        });
}

/// Second half kick `v += F/m dt/2`, `ω += T/I dt/2`.
fn kick(p: &mut ParticleSet, dt: f64) {
    let h = 0.5 * dt;
    let (force, torque, mass, inertia) = (&p.force, &p.torque, &p.mass, &p.moment_of_inertia);
    p.velocity
        .par_iter_mut()
        .zip(p.angular_velocity.par_iter_mut())
        .enumerate()
        .with_min_len(256)
        .for_each(|(i, (v, w))| {
            *v += force[i] * (h / mass[i]);
            *w += torque[i] * (h / inertia[i]);
        });
}

/// `match` once on the model, then run the pass monomorphised for the chosen laws.
fn dispatch(model: &ContactModel, input: &PassInput, target: Target<'_, '_>) {
    match model.normal {
        NormalModel::Hertz => dispatch_rolling(
            HertzLaw {
                damping: HertzDamping::of(model),
            },
            model,
            input,
            target,
        ),
        NormalModel::Hooke {
            characteristic_speed_m_s,
        } => dispatch_rolling(
            HookeLaw {
                characteristic_speed_m_s,
            },
            model,
            input,
            target,
        ),
    }
}

fn dispatch_rolling<N: NormalLaw>(
    n: N,
    model: &ContactModel,
    input: &PassInput,
    target: Target<'_, '_>,
) {
    match model.rolling {
        RollingModel::None => dispatch_cohesion(n, NoRolling, model, input, target),
        RollingModel::Cdt => dispatch_cohesion(n, CdtRolling, model, input, target),
        RollingModel::Epsd {
            viscous_damping_ratio,
        } => dispatch_cohesion(
            n,
            EpsdRolling {
                viscous_damping_ratio,
            },
            model,
            input,
            target,
        ),
    }
}

fn dispatch_cohesion<N: NormalLaw, R: RollingLaw>(
    n: N,
    r: R,
    model: &ContactModel,
    input: &PassInput,
    target: Target<'_, '_>,
) {
    match model.cohesion {
        CohesionModel::None => dispatch_attraction(n, r, NoCohesion, model, input, target),
        CohesionModel::SimplifiedJkr => {
            dispatch_attraction(n, r, SjkrCohesion, model, input, target)
        }
    }
}

fn dispatch_attraction<N: NormalLaw, R: RollingLaw, C: CohesionLaw>(
    normal: N,
    rolling: R,
    cohesion: C,
    model: &ContactModel,
    input: &PassInput,
    target: Target<'_, '_>,
) {
    match model.attraction {
        NormalAttraction::ClippedAtZero => contact_pass(
            &Kernel {
                normal,
                rolling,
                cohesion,
                attraction: Clipped,
            },
            input,
            target,
        ),
        NormalAttraction::Allowed => contact_pass(
            &Kernel {
                normal,
                rolling,
                cohesion,
                attraction: Unclipped,
            },
            input,
            target,
        ),
    }
}

fn contact_pass<N: NormalLaw, R: RollingLaw, C: CohesionLaw, A: AttractionLaw>(
    kernel: &Kernel<N, R, C, A>,
    input: &PassInput,
    target: Target<'_, '_>,
) {
    let n = input.particles.position.len();
    // The contacts of a range of particles come in increasing key order, like the old history:
    // one binary search per range, then a merge cursor.
    let cursors = |first: usize| {
        let id = input.particles.id[first];
        (
            input
                .history
                .particle_pairs
                .partition_point(|e| e.0 < (id, 0)),
            input
                .history
                .particle_walls
                .partition_point(|e| e.0 < (id, 0)),
        )
    };
    match target {
        Target::Serial(sink) => {
            if n > 0 {
                let (mut pair_cursor, mut wall_cursor) = cursors(0);
                for i in 0..n {
                    contacts_of(kernel, input, i, &mut pair_cursor, &mut wall_cursor, sink);
                }
            }
        }
        Target::Chunks(chunks) => {
            chunks
                .par_iter_mut()
                .enumerate()
                .for_each(|(chunk_index, buf)| {
                    buf.pairs.clear();
                    buf.walls.clear();
                    buf.pair_first.clear();
                    buf.wall_first.clear();
                    buf.pair_first.push(0);
                    buf.wall_first.push(0);
                    let start = chunk_index * CHUNK;
                    let end = (start + CHUNK).min(n);
                    if start >= end {
                        return;
                    }
                    let (mut pair_cursor, mut wall_cursor) = cursors(start);
                    for i in start..end {
                        contacts_of(kernel, input, i, &mut pair_cursor, &mut wall_cursor, buf);
                    }
                })
        }
    }
}

/// The contacts of particle i (pairs `j > i` by increasing j, then walls by increasing index),
/// handed to `sink` in that order; `pair_cursor`, `wall_cursor`: merge cursors into the old
/// history, at or before i's first key.
#[inline(always)]
fn contacts_of<N: NormalLaw, R: RollingLaw, C: CohesionLaw, A: AttractionLaw, S: ContactSink>(
    kernel: &Kernel<N, R, C, A>,
    input: &PassInput,
    i: usize,
    pair_cursor: &mut usize,
    wall_cursor: &mut usize,
    sink: &mut S,
) {
    let p = input.particles;
    let dt = input.dt_increment_s;
    let v_pred = |i: usize| input.velocity_pred[i];
    let w_pred = |i: usize| input.omega_pred[i];
    let old_pairs = &input.history.particle_pairs;
    let old_walls = &input.history.particle_walls;
    let xi = p.position[i];
    let ri = p.radius[i];
    for &j in input.neighbours.of(i) {
        let rj = p.radius[j];
        let d_vec = xi - p.position[j];
        let dist2 = d_vec.norm_squared();
        let r_sum = ri + rj;
        if dist2 >= r_sum * r_sum || dist2 == 0.0 {
            continue;
        }
        let dist = dist2.sqrt();
        let overlap = r_sum - dist;
        let (mi, mj) = (p.mass[i], p.mass[j]);
        let rolling_inertia = 1.0
            / (1.0 / (p.moment_of_inertia[i] + mi * ri * ri)
                + 1.0 / (p.moment_of_inertia[j] + mj * rj * rj));
        let a_sq = (r_sum * r_sum - dist2) * (dist2 - (ri - rj) * (ri - rj)) / (4.0 * dist2);
        let geom = ContactGeometry {
            normal: d_vec / dist,
            overlap,
            contact_area: std::f64::consts::PI * a_sq.max(0.0),
            r_eff: ri * rj / r_sum,
            m_eff: mi * mj / (mi + mj),
            lever_i: ri - 0.5 * overlap,
            lever_j: rj - 0.5 * overlap,
            rolling_inertia,
        };
        let kin = ContactKinematics {
            velocity_rel: p.velocity[i] - p.velocity[j],
            omega_i: p.angular_velocity[i],
            omega_j: p.angular_velocity[j],
            velocity_rel_pred: v_pred(i) - v_pred(j),
            omega_i_pred: w_pred(i),
            omega_j_pred: w_pred(j),
        };
        let key = (p.id[i], p.id[j]);
        while *pair_cursor < old_pairs.len() && old_pairs[*pair_cursor].0 < key {
            *pair_cursor += 1;
        }
        let (mut cstate, is_new) = match old_pairs.get(*pair_cursor) {
            Some(e) if e.0 == key => (e.1, false),
            _ => (ContactState::default(), true),
        };
        let coeff = input.materials.pair(p.material[i], p.material[j]);
        let forces = kernel.evaluate(coeff, &geom, &kin, &mut cstate, dt);
        sink.pair(&PairContact {
            i,
            j,
            forces,
            state: cstate,
            is_new,
            overlap_ratio: overlap / ri.min(rj),
        });
    }
    sink.pairs_done();
    for &w in input.neighbours.walls_of(i) {
        let wall = &input.walls.walls[w];
        let (d, normal) = wall.distance_and_normal(&xi);
        if d >= ri {
            continue;
        }
        let overlap = ri - d;
        let mi = p.mass[i];
        let geom = ContactGeometry {
            normal,
            overlap,
            contact_area: std::f64::consts::PI * (ri * ri - d * d).max(0.0),
            r_eff: ri,
            m_eff: mi,
            lever_i: ri - 0.5 * overlap,
            lever_j: 0.0,
            rolling_inertia: p.moment_of_inertia[i] + mi * ri * ri,
        };
        let kin = ContactKinematics {
            velocity_rel: p.velocity[i] - wall.velocity_m_s,
            omega_i: p.angular_velocity[i],
            omega_j: Vec3::zeros(),
            velocity_rel_pred: v_pred(i) - wall.velocity_m_s,
            omega_i_pred: w_pred(i),
            omega_j_pred: Vec3::zeros(),
        };
        let key = (p.id[i], w);
        while *wall_cursor < old_walls.len() && old_walls[*wall_cursor].0 < key {
            *wall_cursor += 1;
        }
        let (mut cstate, is_new) = match old_walls.get(*wall_cursor) {
            Some(e) if e.0 == key => (e.1, false),
            _ => (ContactState::default(), true),
        };
        let coeff = input.materials.pair(p.material[i], wall.material);
        let forces = kernel.evaluate(coeff, &geom, &kin, &mut cstate, dt);
        sink.wall(&WallContact {
            i,
            wall: w,
            forces,
            state: cstate,
            is_new,
            overlap_ratio: overlap / ri,
        });
    }
    sink.walls_done();
}
