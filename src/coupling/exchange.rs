//! The exchange workspace: the solid fraction of the particles on the cells, the forces of the
//! fluid on the particles, and their reaction on the fluid's faces (module doc of `coupling`).

use rayon::prelude::*;

use super::CouplingError;
use super::laws::{self, Air, DragLaw};
use crate::Vec3;
use crate::case::{CouplingConfig, CouplingMode, DragModel, LiftModel};
use crate::dem::ParticleSet;
use crate::fluid::{FluidDomain, FluidParams, FluidSolver, FluidState};

/// Lower bound of the fluid fraction `n` handed to the drag laws and used to turn the
/// superficial velocity into the interstitial one. Below random close packing (`n ~ 0.36`), so a
/// physical packed bed is never clipped; it guards against over-deposition where a carrier is
/// not small against a cell (a 355 um carrier in a 300 um cell holds 0.87 of it), which would
/// otherwise send `n` to zero or below and the closures (`eps^-1.65`, `1 / eps^5`) to infinity.
pub const FLUID_FRACTION_MIN: f64 = 0.3;

/// Convergence control of the implicit smoothing `(I - l_s^2 lap) phi = phi_raw`.
#[derive(Clone, Debug, PartialEq)]
pub struct SmoothingParams {
    /// Stop when `||r||_2 <= relative_tolerance ||b||_2`. Default 1e-6: the smoothed field to about 1e-6 of its size, far below the model error, at half the iterations of 1e-10 (measured on the 60/0.3 case); conservation does not depend on it (the flux form).
    pub relative_tolerance: f64,
    /// Default 500.
    pub max_iterations: usize,
}

impl Default for SmoothingParams {
    fn default() -> Self {
        SmoothingParams { relative_tolerance: 1e-6, max_iterations: 500 }
    }
}

/// Diagnostics of the last `update_fluid_fraction`, `to_particles` and `to_fluid`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ExchangeReport {
    /// Largest cell solid fraction after smoothing, before the clip at `1 - FLUID_FRACTION_MIN`.
    pub max_solid_fraction: f64,
    /// Total volume of the particles (m^3).
    pub particle_volume_m3: f64,
    /// `sum_c phi_c V_c` over the fluid cells after smoothing (m^3): equals `particle_volume_m3`
    /// unless particles lie outside the fluid (`particles_outside_fluid`).
    pub deposited_volume_m3: f64,
    /// Particles with no fluid cell around their centre (no volume deposited).
    pub particles_outside_fluid: usize,
    /// Cells whose fluid fraction was clipped at `FLUID_FRACTION_MIN`.
    pub clipped_cells: usize,
    /// Iterations and relative residual of the smoothing solve (0 when off).
    pub smoothing_iterations: usize,
    pub smoothing_residual: f64,
    /// Sum of the fluid forces on the particles (N), `to_particles`.
    pub force_on_particles_n: Vec3,
    /// Momentum given to the fluid per unit time, `sum_f rho h^3 (s_f - beta_f u_f)` at the face
    /// velocities of the state passed to `to_fluid` (N); zero in one-way coupling.
    pub momentum_source_n: Vec3,
}

/// What the exchange keeps per particle from `to_particles` (for the reaction and diagnostics).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ParticleExchange {
    /// Fluid fraction `n` at the centre.
    pub fluid_fraction: f64,
    /// Interstitial fluid velocity at the centre, `U / n` (m/s).
    pub fluid_velocity_m_s: Vec3,
    /// Drag coefficient `beta_p` (kg/s): `F_drag = beta_p (u_f - u_p)`.
    pub drag_coefficient_kg_s: f64,
    /// The particle velocity the drag was evaluated with (m/s).
    pub particle_velocity_m_s: Vec3,
    /// Lift, pressure-gradient and viscous forces (N).
    pub other_force_n: Vec3,
    /// The total, as written to `external_force` (N).
    pub force_n: Vec3,
    /// Interpolation weights on the face grid of each axis (renormalised over active faces).
    stencil_face: [Stencil; 3],
}

/// Eight points of a trilinear stencil; the weights sum to 1, or are all 0 (no valid point).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Stencil {
    index: [u32; 8],
    weight: [f64; 8],
}

impl Stencil {
    /// Multiplies each weight by `scale(index)` and renormalises; all zero if nothing is left.
    fn reweighted(mut self, scale: impl Fn(usize) -> f64) -> Stencil {
        let mut sum = 0.0;
        for (w, &i) in self.weight.iter_mut().zip(&self.index) {
            if *w != 0.0 {
                *w *= scale(i as usize);
            }
            sum += *w;
        }
        if sum > 0.0 {
            self.weight.iter_mut().for_each(|w| *w /= sum);
        } else {
            self.weight = [0.0; 8];
        }
        self
    }

    fn is_empty(&self) -> bool {
        self.weight.iter().all(|w| *w == 0.0)
    }

    fn apply(&self, values: &[f64]) -> f64 {
        self.index.iter().zip(&self.weight).filter(|(_, w)| **w != 0.0).map(|(i, w)| w * values[*i as usize]).sum()
    }
}

/// A lattice of points `origin + h (c + offset)`: the cell centres (offset 1/2 on each axis) or
/// the faces of one axis (offset 0 along it). `count` is the number of distinct points per axis
/// (a periodic axis's mirror face is face 0), `dims` the storage extent.
#[derive(Clone, Copy, Debug)]
struct Lattice {
    dims: [usize; 3],
    count: [usize; 3],
    offset: [f64; 3],
    periodic: [bool; 3],
    origin: Vec3,
    h: f64,
}

impl Lattice {
    fn cells(d: &FluidDomain) -> Lattice {
        Lattice { dims: d.n_cells, count: d.n_cells, offset: [0.5; 3], periodic: d.periodic, origin: d.origin_m, h: d.cell_size_m }
    }

    fn faces(d: &FluidDomain, axis: usize) -> Lattice {
        let dims = d.face_dims(axis);
        let mut count = d.n_cells;
        let mut offset = [0.5; 3];
        offset[axis] = 0.0;
        if !d.periodic[axis] {
            count[axis] += 1;
        }
        Lattice { dims, count, offset, periodic: d.periodic, origin: d.origin_m, h: d.cell_size_m }
    }

    fn index(&self, c: [usize; 3]) -> usize {
        c[0] + self.dims[0] * (c[1] + self.dims[1] * c[2])
    }

    /// Coordinate `x` along `axis` wrapped (periodic) or None outside.
    fn wrap(&self, axis: usize, x: isize) -> Option<usize> {
        let n = self.count[axis] as isize;
        if self.periodic[axis] {
            Some(x.rem_euclid(n) as usize)
        } else if (0..n).contains(&x) {
            Some(x as usize)
        } else {
            None
        }
    }

    /// The trilinear (cloud-in-cell) weights of `p` on the eight surrounding points; points
    /// outside a non-periodic box get weight 0 (renormalising then holds the last value
    /// constant over the outer half cell).
    fn stencil(&self, p: &Vec3) -> Stencil {
        let mut base = [0isize; 3];
        let mut frac = [0.0; 3];
        for d in 0..3 {
            let s = (p[d] - self.origin[d]) / self.h - self.offset[d];
            let b = s.floor();
            base[d] = b as isize;
            frac[d] = s - b;
        }
        let mut st = Stencil::default();
        for corner in 0..8 {
            let mut c = [0usize; 3];
            let mut w = 1.0;
            let mut inside = true;
            for d in 0..3 {
                let up = (corner >> d) & 1;
                match self.wrap(d, base[d] + up as isize) {
                    Some(x) => c[d] = x,
                    None => inside = false,
                }
                w *= if up == 1 { frac[d] } else { 1.0 - frac[d] };
            }
            if inside {
                st.index[corner] = self.index(c) as u32;
                st.weight[corner] = w;
            }
        }
        st
    }
}

/// The fluid-particle exchange: scratch sized once for its domain (state apart from workspace:
/// it holds no state that a checkpoint needs; everything is recomputed from the particles and
/// the fluid at each call).
pub struct Exchange {
    config: CouplingConfig,
    smoothing: SmoothingParams,
    cells: Lattice,
    faces: [Lattice; 3],
    /// Fluid volume of each cell, `h^3 fluid_fraction_cell` (m^3).
    fluid_volume_cell_m3: Vec<f64>,
    /// Per cell and axis: the cell across its upper face along the axis and that face's
    /// aperture (0 where there is none: a box side, a wall, a cell without fluid, itself).
    link_cell: [Vec<(u32, f64)>; 3],
    solid_fraction_raw_cell: Vec<f64>,
    solid_fraction_cell: Vec<f64>,
    fluid_fraction_cell: Vec<f64>,
    /// Conjugate-gradient scratch: r, z, p, q and the Jacobi diagonal.
    cg: [Vec<f64>; 5],
    particles: Vec<ParticleExchange>,
    explicit_face_m_s2: [Vec<f64>; 3],
    implicit_face_per_s: [Vec<f64>; 3],
    density_kg_m3: f64,
    report: ExchangeReport,
}

impl Exchange {
    /// The workspace for `domain` with `config` (validated here: `smoothing_length_um >= 0`).
    pub fn new(domain: &FluidDomain, config: &CouplingConfig) -> Result<Exchange, CouplingError> {
        if !(config.smoothing_length_um >= 0.0 && config.smoothing_length_um.is_finite()) {
            return Err(CouplingError::InvalidInput(format!("smoothing_length_um = {} must be >= 0", config.smoothing_length_um)));
        }
        domain.validate()?;
        let cells = Lattice::cells(domain);
        let faces = [0, 1, 2].map(|a| Lattice::faces(domain, a));
        let n = domain.n_cells_total();
        let h = domain.cell_size_m;
        let fluid_volume_cell_m3: Vec<f64> = domain.fluid_fraction_cell.iter().map(|f| f * h * h * h).collect();
        let link_cell = [0, 1, 2].map(|a| {
            let mut links = vec![(0u32, 0.0); n];
            let aperture = domain.aperture(a);
            for k in 0..cells.count[2] {
                for j in 0..cells.count[1] {
                    for i in 0..cells.count[0] {
                        let c = [i, j, k];
                        let here = cells.index(c);
                        let mut up = c;
                        let Some(x) = cells.wrap(a, c[a] as isize + 1) else { continue };
                        up[a] = x;
                        let there = cells.index(up);
                        // the face between `here` and `there`: index c[a] + 1 on the face grid, or
                        // face 0 across a periodic seam
                        let mut f = c;
                        f[a] = if x == c[a] + 1 { x } else { 0 };
                        let open = if there != here && fluid_volume_cell_m3[here] > 0.0 && fluid_volume_cell_m3[there] > 0.0 {
                            aperture[faces[a].index(f)]
                        } else {
                            0.0
                        };
                        links[here] = (there as u32, open);
                    }
                }
            }
            links
        });
        let face_size = |a: usize| domain.face_dims(a).iter().product::<usize>();
        Ok(Exchange {
            config: config.clone(),
            smoothing: SmoothingParams::default(),
            cells,
            faces,
            fluid_volume_cell_m3,
            link_cell,
            solid_fraction_raw_cell: vec![0.0; n],
            solid_fraction_cell: vec![0.0; n],
            fluid_fraction_cell: vec![1.0; n],
            cg: std::array::from_fn(|_| vec![0.0; n]),
            particles: Vec::new(),
            explicit_face_m_s2: [0, 1, 2].map(|a| vec![0.0; face_size(a)]),
            implicit_face_per_s: [0, 1, 2].map(|a| vec![0.0; face_size(a)]),
            density_kg_m3: 0.0,
            report: ExchangeReport::default(),
        })
    }

    pub fn set_smoothing_params(&mut self, params: SmoothingParams) {
        self.smoothing = params;
    }

    pub fn config(&self) -> &CouplingConfig {
        &self.config
    }

    /// Solid fraction per cell after smoothing (before the clip).
    pub fn solid_fraction_cell(&self) -> &[f64] {
        &self.solid_fraction_cell
    }

    /// Fluid fraction `n` per cell, in `[FLUID_FRACTION_MIN, 1]`; 1 in cells without fluid.
    pub fn fluid_fraction_cell(&self) -> &[f64] {
        &self.fluid_fraction_cell
    }

    /// Fluid volume of each cell (m^3).
    pub fn fluid_volume_cell_m3(&self) -> &[f64] {
        &self.fluid_volume_cell_m3
    }

    /// Per-particle results of the last `to_particles`, in storage order.
    pub fn particles(&self) -> &[ParticleExchange] {
        &self.particles
    }

    pub fn report(&self) -> &ExchangeReport {
        &self.report
    }

    /// The solid fraction of the particles on the cells and the fluid fraction `n`
    /// (module doc: cloud-in-cell on the cell centres weighted by fluid volume, implicit
    /// smoothing, clip). Serial, in particle order (deterministic).
    pub fn update_fluid_fraction(&mut self, particles: &ParticleSet) -> Result<&ExchangeReport, CouplingError> {
        self.solid_fraction_raw_cell.fill(0.0);
        let mut particle_volume = 0.0;
        let mut outside = 0;
        for (p, r) in particles.position.iter().zip(&particles.radius) {
            let volume = 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
            particle_volume += volume;
            let volumes = &self.fluid_volume_cell_m3;
            // weights proportional to w_c V_c: phi_c += V_s w_c V_c / (sum_k w_k V_k) / V_c
            let st = self.cells.stencil(p).reweighted(|c| volumes[c]);
            if st.is_empty() {
                outside += 1;
                continue;
            }
            for (&c, &w) in st.index.iter().zip(&st.weight) {
                if w != 0.0 {
                    self.solid_fraction_raw_cell[c as usize] += volume * w / volumes[c as usize];
                }
            }
        }
        let (iterations, residual) = self.smooth()?;
        let mut max_solid = 0.0f64;
        let mut deposited = 0.0;
        let mut clipped = 0;
        for c in 0..self.solid_fraction_cell.len() {
            let v = self.fluid_volume_cell_m3[c];
            let phi = self.solid_fraction_cell[c];
            if v > 0.0 {
                max_solid = max_solid.max(phi);
                deposited += phi * v;
                let n = 1.0 - phi;
                if n < FLUID_FRACTION_MIN {
                    clipped += 1;
                }
                self.fluid_fraction_cell[c] = n.clamp(FLUID_FRACTION_MIN, 1.0);
            } else {
                self.fluid_fraction_cell[c] = 1.0;
            }
        }
        self.report.max_solid_fraction = max_solid;
        self.report.particle_volume_m3 = particle_volume;
        self.report.deposited_volume_m3 = deposited;
        self.report.particles_outside_fluid = outside;
        self.report.clipped_cells = clipped;
        self.report.smoothing_iterations = iterations;
        self.report.smoothing_residual = residual;
        Ok(&self.report)
    }

    /// `y = M x` with `M = diag(V) + l^2 h L`, `L` the aperture-weighted graph Laplacian.
    fn smoothing_operator(links: &[Vec<(u32, f64)>; 3], volume: &[f64], k: f64, x: &[f64], y: &mut [f64]) {
        for c in 0..x.len() {
            y[c] = volume[c] * x[c];
        }
        for links in links {
            for (c, &(nb, open)) in links.iter().enumerate() {
                if open > 0.0 {
                    let flux = k * open * (x[c] - x[nb as usize]);
                    y[c] += flux;
                    y[nb as usize] -= flux;
                }
            }
        }
    }

    /// Solves `(V + l^2 h L) x = V phi_raw` by Jacobi-preconditioned CG, then sets
    /// `phi = phi_raw - l^2 h L x / V`, which is conservative for any iterate `x`.
    fn smooth(&mut self) -> Result<(usize, f64), CouplingError> {
        let l = self.config.smoothing_length_um * 1e-6;
        let any = self.solid_fraction_raw_cell.iter().any(|p| *p != 0.0);
        if l == 0.0 || !any {
            self.solid_fraction_cell.copy_from_slice(&self.solid_fraction_raw_cell);
            return Ok((0, 0.0));
        }
        let k = l * l * self.cells.h;
        let volume = &self.fluid_volume_cell_m3;
        let n = volume.len();
        let [r, z, p, q, diag] = &mut self.cg;
        diag.copy_from_slice(volume);
        for links in &self.link_cell {
            for (c, &(nb, open)) in links.iter().enumerate() {
                if open > 0.0 {
                    diag[c] += k * open;
                    diag[nb as usize] += k * open;
                }
            }
        }
        let x = &mut self.solid_fraction_cell;
        let b = &self.solid_fraction_raw_cell;
        x.copy_from_slice(b);
        Self::smoothing_operator(&self.link_cell, volume, k, x, q);
        let mut b_norm2 = 0.0;
        for c in 0..n {
            r[c] = if volume[c] > 0.0 { volume[c] * b[c] - q[c] } else { 0.0 };
            b_norm2 += (volume[c] * b[c]).powi(2);
        }
        let b_norm = b_norm2.sqrt();
        let precondition = |r: &[f64], z: &mut [f64]| {
            for c in 0..n {
                z[c] = if diag[c] > 0.0 { r[c] / diag[c] } else { 0.0 };
            }
        };
        precondition(r, z);
        p.copy_from_slice(z);
        let mut rz: f64 = r.iter().zip(z.iter()).map(|(a, b)| a * b).sum();
        let mut iterations = 0;
        let mut residual = r.iter().map(|v| v * v).sum::<f64>().sqrt() / b_norm;
        while residual > self.smoothing.relative_tolerance {
            if iterations == self.smoothing.max_iterations {
                return Err(CouplingError::SmoothingNoConvergence { residual, iterations });
            }
            Self::smoothing_operator(&self.link_cell, volume, k, p, q);
            let pq: f64 = p.iter().zip(q.iter()).map(|(a, b)| a * b).sum();
            let alpha = rz / pq;
            for c in 0..n {
                x[c] += alpha * p[c];
                r[c] -= alpha * q[c];
            }
            precondition(r, z);
            let rz_new: f64 = r.iter().zip(z.iter()).map(|(a, b)| a * b).sum();
            let beta = rz_new / rz;
            rz = rz_new;
            for c in 0..n {
                p[c] = z[c] + beta * p[c];
            }
            iterations += 1;
            residual = r.iter().map(|v| v * v).sum::<f64>().sqrt() / b_norm;
        }
        // conservative form: phi = phi_raw - k L x / V (the fluxes cancel in pairs)
        q.copy_from_slice(b);
        for links in &self.link_cell {
            for (c, &(nb, open)) in links.iter().enumerate() {
                if open > 0.0 {
                    let flux = k * open * (x[c] - x[nb as usize]);
                    q[c] -= flux / volume[c];
                    q[nb as usize] += flux / volume[nb as usize];
                }
            }
        }
        x.copy_from_slice(q);
        Ok((iterations, residual))
    }

    /// The fluid forces on the particles: updates the fluid fraction, then for each particle
    /// the drag of `config.drag` and the forces the config switches on, written to
    /// `particles.external_force` (N). Parallel over particles; each particle's result depends
    /// on nothing else, so it is independent of the thread count.
    pub fn to_particles(
        &mut self,
        solver: &FluidSolver,
        state: &FluidState,
        params: &FluidParams,
        particles: &mut ParticleSet,
    ) -> Result<&ExchangeReport, CouplingError> {
        solver.check_sizes(state)?;
        self.update_fluid_fraction(particles)?;
        self.density_kg_m3 = params.density_kg_m3;
        let air = Air { density_kg_m3: params.density_kg_m3, viscosity_pa_s: params.viscosity_pa_s };
        match self.config.drag {
            DragModel::DiFelice => self.particle_forces::<laws::DiFelice>(solver, state, &air, particles),
            DragModel::Gidaspow => self.particle_forces::<laws::Gidaspow>(solver, state, &air, particles),
            DragModel::KochHill => self.particle_forces::<laws::KochHill>(solver, state, &air, particles),
            DragModel::SchillerNaumann => self.particle_forces::<laws::SchillerNaumann>(solver, state, &air, particles),
        }
        let mut total = Vec3::zeros();
        for (i, e) in self.particles.iter().enumerate() {
            if !(e.force_n.iter().all(|v| v.is_finite()) && e.drag_coefficient_kg_s.is_finite()) {
                let p = particles.position[i];
                return Err(CouplingError::NonFinite { quantity: "fluid force", index: i, position_m: [p.x, p.y, p.z] });
            }
            particles.external_force[i] = e.force_n;
            total += e.force_n;
        }
        self.report.force_on_particles_n = total;
        Ok(&self.report)
    }

    fn particle_forces<L: DragLaw>(&mut self, solver: &FluidSolver, state: &FluidState, air: &Air, particles: &ParticleSet) {
        let view = FieldView { cells: &self.cells, faces: &self.faces, solver, state, fluid_fraction: &self.fluid_fraction_cell };
        let config = &self.config;
        (0..particles.len())
            .into_par_iter()
            .map(|i| {
                let p = particles.position[i];
                let d = 2.0 * particles.radius[i];
                let volume = std::f64::consts::PI * d.powi(3) / 6.0;
                let stencil_face = [0, 1, 2].map(|a| view.face_stencil(a, &p));
                let n = view.fluid_fraction_at(&p);
                let superficial = Vec3::from_fn(|a, _| stencil_face[a].apply(state.velocity(a)));
                let fluid_velocity = superficial / n;
                let u_p = particles.velocity[i];
                let slip = fluid_velocity - u_p;
                let beta = L::coefficient_kg_s(&slip, d, n, air);
                let mut other = Vec3::zeros();
                if config.lift == LiftModel::SaffmanMei || config.magnus_lift {
                    let vorticity = view.vorticity_at(&p) / n;
                    if config.lift == LiftModel::SaffmanMei {
                        other += laws::saffman_mei_lift_n(&slip, &vorticity, d, air);
                    }
                    if config.magnus_lift {
                        other += laws::magnus_lift_n(&slip, &vorticity, &particles.angular_velocity[i], d, air);
                    }
                }
                if config.pressure_gradient_force {
                    other -= view.pressure_gradient_at(&p) * volume;
                }
                if config.viscous_force {
                    let lap = Vec3::from_fn(|a, _| view.laplacian_at(a, &stencil_face[a]));
                    other += lap * (volume * air.viscosity_pa_s / n);
                }
                let mut force = slip * beta + other;
                // a component with no unknown face around the particle exchanges nothing
                for a in 0..3 {
                    if stencil_face[a].is_empty() {
                        force[a] = 0.0;
                        other[a] = 0.0;
                    }
                }
                ParticleExchange {
                    fluid_fraction: n,
                    fluid_velocity_m_s: fluid_velocity,
                    drag_coefficient_kg_s: beta,
                    particle_velocity_m_s: u_p,
                    other_force_n: other,
                    force_n: force,
                    stencil_face,
                }
            })
            .collect_into_vec(&mut self.particles);
    }

    /// The reaction of the last `to_particles` on the fluid, semi-implicit in the drag: per face
    /// `beta_f = sum_p w_pf beta_p / (n_p rho h^3)` and
    /// `s_f = sum_p w_pf (beta_p u_p - F_other,p) / (rho h^3)`, handed to
    /// `solver.set_momentum_source`. Serial, in particle order. `state` gives the face velocities
    /// at which the report's `momentum_source_n` is evaluated. One-way coupling clears the
    /// sources.
    pub fn to_fluid(&mut self, solver: &mut FluidSolver, state: &FluidState) -> Result<&ExchangeReport, CouplingError> {
        solver.check_sizes(state)?;
        for a in 0..3 {
            self.explicit_face_m_s2[a].fill(0.0);
            self.implicit_face_per_s[a].fill(0.0);
        }
        let mut total = Vec3::zeros();
        if self.config.mode == CouplingMode::FourWay && !self.particles.is_empty() {
            let h = self.cells.h;
            let mass_per_face = self.density_kg_m3 * h * h * h;
            for e in &self.particles {
                let implicit = e.drag_coefficient_kg_s / e.fluid_fraction;
                for a in 0..3 {
                    let explicit = e.drag_coefficient_kg_s * e.particle_velocity_m_s[a] - e.other_force_n[a];
                    let st = &e.stencil_face[a];
                    for (&f, &w) in st.index.iter().zip(&st.weight) {
                        if w != 0.0 {
                            self.explicit_face_m_s2[a][f as usize] += w * explicit;
                            self.implicit_face_per_s[a][f as usize] += w * implicit;
                        }
                    }
                }
            }
            for a in 0..3 {
                let u = state.velocity(a);
                for f in 0..u.len() {
                    self.explicit_face_m_s2[a][f] /= mass_per_face;
                    self.implicit_face_per_s[a][f] /= mass_per_face;
                    total[a] += mass_per_face * (self.explicit_face_m_s2[a][f] - self.implicit_face_per_s[a][f] * u[f]);
                }
            }
        }
        for a in 0..3 {
            solver.set_momentum_source(a, &self.explicit_face_m_s2[a], &self.implicit_face_per_s[a])?;
        }
        self.report.momentum_source_n = total;
        Ok(&self.report)
    }
}

/// Read access to the fields for the per-particle interpolations.
struct FieldView<'a> {
    cells: &'a Lattice,
    faces: &'a [Lattice; 3],
    solver: &'a FluidSolver,
    state: &'a FluidState,
    fluid_fraction: &'a [f64],
}

impl FieldView<'_> {
    /// Trilinear weights of `p` on the unknown faces of `axis`, renormalised.
    fn face_stencil(&self, axis: usize, p: &Vec3) -> Stencil {
        self.faces[axis].stencil(p).reweighted(|f| if self.solver.is_active_face(axis, f) { 1.0 } else { 0.0 })
    }

    /// `n` at `p`, trilinear over the cells with fluid, renormalised (1 where there are none).
    fn fluid_fraction_at(&self, p: &Vec3) -> f64 {
        let d = self.solver.domain();
        let st = self.cells.stencil(p).reweighted(|c| if d.fluid_fraction_cell[c] > 0.0 { 1.0 } else { 0.0 });
        if st.is_empty() { 1.0 } else { st.apply(self.fluid_fraction).clamp(FLUID_FRACTION_MIN, 1.0) }
    }

    fn velocity_at(&self, p: &Vec3) -> Vec3 {
        Vec3::from_fn(|a, _| self.face_stencil(a, p).apply(self.state.velocity(a)))
    }

    /// `curl U` at `p` by central differences of the interpolated field over `h`.
    fn vorticity_at(&self, p: &Vec3) -> Vec3 {
        let h = self.cells.h;
        let mut grad = [[0.0; 3]; 3]; // grad[d][a] = dU_a / dx_d
        for (d, row) in grad.iter_mut().enumerate() {
            let mut e = Vec3::zeros();
            e[d] = 0.5 * h;
            let du = (self.velocity_at(&(p + e)) - self.velocity_at(&(p - e))) / h;
            *row = [du.x, du.y, du.z];
        }
        Vec3::new(grad[1][2] - grad[2][1], grad[2][0] - grad[0][2], grad[0][1] - grad[1][0])
    }

    /// `grad p` at `p`: component `a` interpolated from `(p_hi - p_lo) / h` on the faces of `a`
    /// that are unknowns with a cell on both sides (renormalised over those).
    fn pressure_gradient_at(&self, p: &Vec3) -> Vec3 {
        let h = self.cells.h;
        let pc = &self.state.p_cell_pa;
        Vec3::from_fn(|a, _| {
            let lat = &self.faces[a];
            let cells_of = |f: usize| {
                let c = [f % lat.dims[0], (f / lat.dims[0]) % lat.dims[1], f / (lat.dims[0] * lat.dims[1])];
                let lo = self.cells.wrap(a, c[a] as isize - 1)?;
                let hi = self.cells.wrap(a, c[a] as isize)?;
                let (mut cl, mut ch) = (c, c);
                cl[a] = lo;
                ch[a] = hi;
                Some((self.cells.index(cl), self.cells.index(ch)))
            };
            let st = lat.stencil(p).reweighted(|f| if self.solver.is_active_face(a, f) && cells_of(f).is_some() { 1.0 } else { 0.0 });
            st.index
                .iter()
                .zip(&st.weight)
                .filter(|(_, w)| **w != 0.0)
                .map(|(&f, w)| {
                    let (lo, hi) = cells_of(f as usize).expect("kept faces have two cells");
                    w * (pc[hi] - pc[lo]) / h
                })
                .sum()
        })
    }

    /// `lap U_a` interpolated with the face stencil: the 7-point Laplacian of the stored face
    /// values (a face that is not an unknown holds its wall or patch value), zero gradient past
    /// a non-periodic box side.
    fn laplacian_at(&self, axis: usize, st: &Stencil) -> f64 {
        let lat = &self.faces[axis];
        let u = self.state.velocity(axis);
        let h2 = self.cells.h * self.cells.h;
        let mut sum = 0.0;
        for (&f, &w) in st.index.iter().zip(&st.weight) {
            if w == 0.0 {
                continue;
            }
            let f = f as usize;
            let c = [f % lat.dims[0], (f / lat.dims[0]) % lat.dims[1], f / (lat.dims[0] * lat.dims[1])];
            let mut lap = 0.0;
            for d in 0..3 {
                for step in [-1isize, 1] {
                    if let Some(x) = lat.wrap(d, c[d] as isize + step) {
                        let mut q = c;
                        q[d] = x;
                        lap += u[lat.index(q)] - u[f];
                    }
                }
            }
            sum += w * lap / h2;
        }
        sum
    }
}
