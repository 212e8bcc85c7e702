//! Verification of the laminar fluid core against laws with known solutions.
//!
//! Each test states its law, why its tolerance is what it is, and how it fails if the code is
//! wrong. The embedded walls are given by signed distance functions and turned into fluid
//! fractions and face apertures here by sub-sampling (`embed`), deliberately placed off the grid
//! lines so that the cut-cell treatment is what is tested, not a staircase that happens to fit.
//! Measured errors and orders (printed with `--nocapture`) are quoted in the test headers; the
//! finer grids of the convergence studies are `#[ignore]` tests.

use dpisim::Vec3;
use dpisim::fluid::{
    FluidDomain, FluidError, FluidParams, FluidSolver, FluidState, KOmegaSst, Limiter, PatchBc, PoissonParams, PoissonSolver, Projection, Side, SstConstants,
    TurbulenceState,
    SteadyParams, StepInfo,
};

// ----- helpers ---------------------------------------------------------------------------------

/// Fills fluid fractions (8^3 samples per cell), face apertures (16^2 samples per face) and the
/// signed distance at cell centres from `sdf` (positive in the fluid).
fn embed(d: &mut FluidDomain, sdf: &dyn Fn(Vec3) -> f64) {
    let h = d.cell_size_m;
    let n = d.n_cells;
    const SC: usize = 8;
    const SF: usize = 16;
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                let c = d.cell_index(i, j, k);
                let x0 = d.origin_m + Vec3::new(i as f64, j as f64, k as f64) * h;
                d.wall_distance_cell_m[c] = sdf(d.cell_centre_m(i, j, k));
                let mut inside = 0;
                for a in 0..SC {
                    for b in 0..SC {
                        for e in 0..SC {
                            let s = Vec3::new(a as f64 + 0.5, b as f64 + 0.5, e as f64 + 0.5) * (h / SC as f64);
                            if sdf(x0 + s) > 0.0 {
                                inside += 1;
                            }
                        }
                    }
                }
                d.fluid_fraction_cell[c] = inside as f64 / (SC * SC * SC) as f64;
            }
        }
    }
    for axis in 0..3 {
        let dims = d.face_dims(axis);
        let (t1, t2) = ((axis + 1) % 3, (axis + 2) % 3);
        let mut ap = vec![0.0; dims.iter().product()];
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let c = d.face_centre_m(axis, [i, j, k]);
                    let mut inside = 0;
                    for a in 0..SF {
                        for b in 0..SF {
                            let mut p = c;
                            p[t1] += ((a as f64 + 0.5) / SF as f64 - 0.5) * h;
                            p[t2] += ((b as f64 + 0.5) / SF as f64 - 0.5) * h;
                            if sdf(p) > 0.0 {
                                inside += 1;
                            }
                        }
                    }
                    ap[i + dims[0] * (j + dims[1] * k)] = inside as f64 / (SF * SF) as f64;
                }
            }
        }
        match axis {
            0 => d.aperture_face_x = ap,
            1 => d.aperture_face_y = ap,
            _ => d.aperture_face_z = ap,
        }
    }
}

/// Steps until `t_end` (s); returns the last step's info, the number of steps and the total
/// pressure iterations.
fn run_until(solver: &mut FluidSolver, state: &mut FluidState, params: &FluidParams, t_end: f64) -> (StepInfo, usize, usize) {
    let mut p = params.clone();
    let mut last = None;
    let (mut steps, mut iterations) = (0, 0);
    while state.time_s < t_end * (1.0 - 1e-12) {
        p.dt_max_s = params.dt_max_s.min(t_end - state.time_s);
        let info = solver.step(state, &p).expect("fluid step");
        steps += 1;
        iterations += info.pressure_iterations;
        last = Some(info);
    }
    (last.expect("at least one step"), steps, iterations)
}

fn observed_order(e_coarse: f64, e_fine: f64, ratio: f64) -> f64 {
    (e_coarse / e_fine).ln() / ratio.ln()
}

/// Air-like fluid with density 1 (kinematic viscosity = dynamic viscosity).
fn params_nu(nu: f64) -> FluidParams {
    FluidParams {
        density_kg_m3: 1.0,
        viscosity_pa_s: nu,
        dt_max_s: 1.0,
        pressure: PoissonParams { relative_tolerance: 1e-10, ..Default::default() },
        ..Default::default()
    }
}

// ----- plane Poiseuille ------------------------------------------------------------------------

/// A channel of height H between walls at y0 + 0.7 h and y0 + 0.7 h + H (both cutting cells,
/// at fractions 0.3 and 0.7), periodic in x (2 cells) and z (1 cell), driven by a body force g.
/// Returns (flow rate per unit width / analytic g H^3 / (12 nu) - 1).
fn plane_poiseuille_error(cells_across: usize, pressure_driven: bool) -> f64 {
    let height = 1e-3;
    let nu = 1.5e-5;
    let h = height / cells_across as f64;
    let u_max = 0.05;
    let g = 8.0 * nu * u_max / (height * height);
    let nx = if pressure_driven { 6 } else { 2 };
    let mut d = FluidDomain::new_box([nx, cells_across + 2, 1], h, Vec3::zeros());
    d.periodic = [!pressure_driven, false, true];
    let y_lo = 0.7 * h;
    let y_hi = y_lo + height;
    embed(&mut d, &|x: Vec3| (x.y - y_lo).min(y_hi - x.y));
    let mut params = params_nu(nu);
    let length = nx as f64 * h;
    if pressure_driven {
        let dp = g * length; // rho = 1
        let inlet = d.add_patch(PatchBc::Pressure { pressure_pa: dp });
        let outlet = d.add_patch(PatchBc::Pressure { pressure_pa: 0.0 });
        d.set_side(Side::XMin, inlet);
        d.set_side(Side::XMax, outlet);
    } else {
        params.body_acceleration_m_s2 = Vec3::new(g, 0.0, 0.0);
    }
    let mut solver = FluidSolver::new(&d).unwrap();
    let mut state = FluidState::at_rest(&d);
    run_until(&mut solver, &mut state, &params, 1.6 * height * height / nu);
    let q = solver.plane_flux_m3_s(&state, 0, 0) / h; // per unit width (nz = 1)
    let q_exact = g * height.powi(3) / (12.0 * nu);
    q / q_exact - 1.0
}

/// Law: steady plane Poiseuille flow, q = H^3 (dp/L) / (12 mu) per unit width, here with the
/// walls cutting cells at fractions 0.3 and 0.7 (not grid-aligned). Tolerance 2% at 10 cells
/// across (the target); measured +0.52% at 10 cells, +0.13% at 20, order 1.97 (the test
/// asks for at least 1.7). Fails if apertures do not weight
/// the flux, if the wall distance is not used in the wall shear (a staircase wall is first
/// order with errors of ~10% here), or if the body force or time stepping is wrong.
#[test]
fn plane_poiseuille_flow_rate_with_walls_off_grid() {
    let e10 = plane_poiseuille_error(10, false);
    let e20 = plane_poiseuille_error(20, false);
    let order = observed_order(e10.abs(), e20.abs(), 2.0);
    println!("plane Poiseuille (body force): error {e10:+.3e} at 10 cells, {e20:+.3e} at 20, order {order:.2}");
    assert!(e10.abs() < 0.02, "error {e10} at 10 cells across");
    assert!(order > 1.7, "observed order {order}");
}

/// Larger study for the record (VALIDATION): 10, 20, 40, 80 cells across.
#[test]
#[ignore]
fn plane_poiseuille_convergence_study() {
    let mut prev = None;
    for n in [10, 20, 40, 80] {
        let e = plane_poiseuille_error(n, false);
        match prev {
            Some(p) => println!("{n:3} cells: error {e:+.3e}, order {:.2}", observed_order(f64::abs(p), e.abs(), 2.0)),
            None => println!("{n:3} cells: error {e:+.3e}"),
        }
        prev = Some(e);
    }
}

/// Law: the same Poiseuille flow rate, q = H^3 dp / (12 mu L), driven by a pressure drop between
/// a pressure inlet (x = 0) and outlet (x = L) instead of a body force: the paper's driving mode.
/// The fully developed profile is an exact steady discrete solution (uniform in x, linear p), so
/// the error must equal the body-force case's (2% tolerance; measured as above). Fails if the
/// boundary pressure is not half a cell from the cell centre in the gradient or in the Poisson
/// operator (a 1/(2 N_x) error in the effective length, 8% here), or if the pressure side
/// imposes a wrong tangential condition.
#[test]
fn pressure_driven_channel_flow_rate_matches_poiseuille() {
    let e = plane_poiseuille_error(10, true);
    let e_body = plane_poiseuille_error(10, false);
    println!("plane Poiseuille (pressure inlet/outlet): error {e:+.3e}, body-force {e_body:+.3e}");
    assert!(e.abs() < 0.02, "error {e}");
    assert!((e - e_body).abs() < 1e-4, "pressure-driven {e} vs body-force {e_body}");
}

// ----- start-up of channel flow ----------------------------------------------------------------

/// Law: start-up of plane Poiseuille flow from rest under a sudden constant pressure gradient
/// (here a body force g), the Fourier series
///   q(t) = g H^3 / (12 nu) - sum_{n odd} 8 g H^3 / (nu pi^4 n^4) exp(-n^2 pi^2 nu t / H^2).
/// Checked at t nu / H^2 = 0.02, 0.05, 0.1, 0.2, 0.5 with 20 cells across and the walls off the
/// grid. Tolerance 1% of the steady flow rate: the steady discretisation error at 20 cells is
/// 0.13% (test above) and the time error of the second-order scheme at dt = 0.2 h^2/nu is far
/// smaller; a first-order or wrongly split time integration, or a wrong viscous coefficient,
/// shows up as a wrong rate of approach. Measured: largest error 1.25e-3 (at the latest time,
/// i.e. the steady discretisation error).
#[test]
fn channel_start_up_follows_fourier_series() {
    let cells = 20;
    let height = 1e-3;
    let nu = 1.5e-5;
    let h = height / cells as f64;
    let g = 0.5;
    let mut d = FluidDomain::new_box([2, cells + 2, 1], h, Vec3::zeros());
    d.periodic = [true, false, true];
    let y_lo = 0.7 * h;
    let y_hi = y_lo + height;
    embed(&mut d, &|x: Vec3| (x.y - y_lo).min(y_hi - x.y));
    let mut params = params_nu(nu);
    params.body_acceleration_m_s2 = Vec3::new(g, 0.0, 0.0);
    let mut solver = FluidSolver::new(&d).unwrap();
    let mut state = FluidState::at_rest(&d);
    let q_steady = g * height.powi(3) / (12.0 * nu);
    let series = |t: f64| {
        let mut q = q_steady;
        for n in (1..200).step_by(2) {
            let n = n as f64;
            q -= 8.0 * g * height.powi(3) / (nu * std::f64::consts::PI.powi(4) * n.powi(4))
                * (-(n * std::f64::consts::PI).powi(2) * nu * t / (height * height)).exp();
        }
        q
    };
    let mut worst: f64 = 0.0;
    for tau in [0.02, 0.05, 0.1, 0.2, 0.5] {
        let t = tau * height * height / nu;
        run_until(&mut solver, &mut state, &params, t);
        let q = solver.plane_flux_m3_s(&state, 0, 0) / h;
        let err = (q - series(t)) / q_steady;
        println!("start-up t nu/H^2 = {tau}: q/q_s = {:.5}, series {:.5}, error {err:+.2e}", q / q_steady, series(t) / q_steady);
        worst = worst.max(err.abs());
    }
    assert!(worst < 0.01, "largest error {worst} of the steady flow rate");
}

// ----- Hagen-Poiseuille ------------------------------------------------------------------------

/// Pipe of radius R along x (periodic, 2 cells) with its axis off the cell centres and edges,
/// driven by g from rest; calls `probe(t nu / R^2, Q / Q_steady)` at the given times and returns
/// Q / (pi R^4 g / (8 nu)) - 1 at the last one.
fn pipe_flow(cells_across_diameter: f64, times_nu_t_r2: &[f64], probe: &mut dyn FnMut(f64, f64)) -> f64 {
    let radius = 0.5e-3;
    let nu = 1.5e-5;
    let h = 2.0 * radius / cells_across_diameter;
    let n = (cells_across_diameter.ceil() as usize) + 2;
    let g = 8.0 * nu * 0.05 / (radius * radius);
    let mut d = FluidDomain::new_box([2, n, n], h, Vec3::zeros());
    d.periodic = [true, false, false];
    let centre = Vec3::new(0.0, 0.5 * n as f64 * h + 0.13 * h, 0.5 * n as f64 * h - 0.29 * h);
    embed(&mut d, &|x: Vec3| radius - ((x.y - centre.y).powi(2) + (x.z - centre.z).powi(2)).sqrt());
    let mut params = params_nu(nu);
    params.body_acceleration_m_s2 = Vec3::new(g, 0.0, 0.0);
    let mut solver = FluidSolver::new(&d).unwrap();
    let mut state = FluidState::at_rest(&d);
    let q_exact = std::f64::consts::PI * radius.powi(4) * g / (8.0 * nu);
    let mut ratio = 0.0;
    for tau in times_nu_t_r2 {
        run_until(&mut solver, &mut state, &params, tau * radius * radius / nu);
        ratio = solver.plane_flux_m3_s(&state, 0, 0) / q_exact;
        probe(*tau, ratio);
    }
    ratio - 1.0
}

/// Steady pipe flow: the slowest mode decays as exp(-j01^2 nu t / R^2), j01^2 = 5.78, so
/// t = 2.5 R^2/nu leaves 5e-7 of the start-up transient.
fn pipe_error(cells_across_diameter: f64) -> f64 {
    pipe_flow(cells_across_diameter, &[2.5], &mut |_, _| {})
}

/// Law: Hagen-Poiseuille, Q = pi R^4 dp / (8 mu L), in a round pipe given by its SDF, so that
/// every wall cell is cut at a different fraction. Tolerance 2% at 10.6 cells across the
/// diameter (the target). Measured +0.149%; the ignored study gives +0.063% at 21.2 and
/// +0.016% at 42.4 cells (orders 1.23 and 1.94: the cut pattern of a curved wall changes with
/// h, so the error is not a smooth function of h; 1.59 over the factor 4). Fails if apertures or wall distances are wrong anywhere on the circle, e.g. a
/// staircase pipe misses its area by up to a cell ring (~20% in Q here).
#[test]
fn hagen_poiseuille_flow_rate_in_round_pipe() {
    let e = pipe_error(10.6);
    println!("Hagen-Poiseuille: error {e:+.3e} at 10.6 cells across");
    assert!(e.abs() < 0.02, "error {e}");
}

#[test]
#[ignore]
fn hagen_poiseuille_convergence_study() {
    let mut prev: Option<f64> = None;
    for n in [10.6, 21.2, 42.4] {
        let e = pipe_error(n);
        match prev {
            Some(p) => println!("{n:5} cells: error {e:+.3e}, order {:.2}", observed_order(p.abs(), e.abs(), 2.0)),
            None => println!("{n:5} cells: error {e:+.3e}"),
        }
        prev = Some(e);
    }
}

/// Law: start-up of Hagen-Poiseuille flow from rest under a sudden constant pressure gradient
/// (Szymanski 1932): Q(t)/Q_s = 1 - sum_n 32 / j_n^4 exp(-j_n^2 nu t / R^2), j_n the zeros of
/// J0 (the first ten tabulated, McMahon's expansion beyond). Checked at nu t / R^2 = 0.02, 0.05,
/// 0.1, 0.2, 0.5 in the SDF pipe at 10.6 cells across the diameter. Tolerance 1% of Q_s: the
/// steady error at this grid is 0.15% (test above); a wrong time integration of the wall shear
/// (the only term that matters early, when the flow is a plug with thin wall layers) shows as a
/// wrong early rise. Measured: largest error 1.34e-3 of Q_s.
#[test]
fn pipe_start_up_follows_bessel_series() {
    const J0_ZEROS: [f64; 10] = [
        2.404825557695773, 5.520078110286311, 8.653727912911013, 11.791534439014281, 14.930917708487787,
        18.071063967910923, 21.21163662987926, 24.352471530749302, 27.493479132040254, 30.634606468431976,
    ];
    let zero = |n: usize| {
        if n < 10 {
            J0_ZEROS[n]
        } else {
            let b = (n as f64 + 0.75) * std::f64::consts::PI; // McMahon: (m - 1/4) pi, m = n + 1
            b + 1.0 / (8.0 * b) - 31.0 / (384.0 * b.powi(3))
        }
    };
    let series = |tau: f64| 1.0 - (0..2000).map(|n| 32.0 / zero(n).powi(4) * (-zero(n).powi(2) * tau).exp()).sum::<f64>();
    let mut worst: f64 = 0.0;
    pipe_flow(10.6, &[0.02, 0.05, 0.1, 0.2, 0.5], &mut |tau, q| {
        let err = q - series(tau);
        println!("pipe start-up nu t/R^2 = {tau}: Q/Q_s = {q:.5}, series {:.5}, error {err:+.2e}", series(tau));
        worst = worst.max(err.abs());
    });
    assert!(worst < 0.01, "largest error {worst} of the steady flow rate");
}

// ----- Taylor-Green vortex ---------------------------------------------------------------------

/// 2D Taylor-Green vortex on [0, 2 pi]^2 (periodic, one periodic cell in z):
/// u = sin x cos y F(t), v = -cos x sin y F(t), F = exp(-2 nu t); kinetic energy ~ exp(-4 nu t).
/// Returns (L2 error of u and v at t_end relative to the L2 norm of the exact field,
/// kinetic-energy decay rate / (4 nu) - 1, solver, state).
fn taylor_green(n: usize, nu: f64, t_end: f64, dt_fixed: Option<f64>, limiter: Limiter, projection: Projection) -> (f64, f64, FluidState) {
    let two_pi = 2.0 * std::f64::consts::PI;
    let h = two_pi / n as f64;
    let mut d = FluidDomain::new_box([n, n, 1], h, Vec3::zeros());
    d.periodic = [true, true, true];
    let mut solver = FluidSolver::new(&d).unwrap();
    let mut state = FluidState::at_rest(&d);
    let fill = |state: &mut FluidState, f: f64| {
        for j in 0..n {
            for i in 0..=n {
                let (x, y) = (i as f64 * h, (j as f64 + 0.5) * h);
                state.u_face_x[i + (n + 1) * j] = x.sin() * y.cos() * f;
            }
        }
        for j in 0..=n {
            for i in 0..n {
                let (x, y) = ((i as f64 + 0.5) * h, j as f64 * h);
                state.v_face_y[i + n * j] = -x.cos() * y.sin() * f;
            }
        }
    };
    fill(&mut state, 1.0);
    let mut params = params_nu(nu);
    params.limiter = limiter;
    params.projection = projection;
    if let Some(dt) = dt_fixed {
        params.dt_max_s = dt;
        params.cfl = 10.0;
        params.diffusion_number = 10.0;
    }
    let e0 = solver.kinetic_energy_j(&state, 1.0);
    run_until(&mut solver, &mut state, &params, t_end);
    let e1 = solver.kinetic_energy_j(&state, 1.0);
    let rate = -(e1 / e0).ln() / t_end;
    let mut exact = FluidState::at_rest(&d);
    fill(&mut exact, (-2.0 * nu * t_end).exp());
    (relative_l2_xy(&state, &exact), rate / (4.0 * nu) - 1.0, state)
}

/// ||u - u_ref|| / ||u_ref|| over the x and y face velocities of two states on one grid.
fn relative_l2_xy(s: &FluidState, reference: &FluidState) -> f64 {
    let mut num = 0.0;
    let mut den = 0.0;
    for a in 0..2 {
        for (x, y) in s.velocity(a).iter().zip(reference.velocity(a)) {
            num += (x - y).powi(2);
            den += y * y;
        }
    }
    (num / den).sqrt()
}

/// Law: the Taylor-Green vortex decays as exp(-2 nu t) in velocity, exp(-4 nu t) in kinetic
/// energy (nu = 0.05, t = 1, Re = 20). Tolerances: decay rate within 2% at 32^2 (the discrete
/// Laplacian alone is 1 - h^2/12 = 0.3% slow; the limiter adds dissipation at the extrema);
/// observed spatial order of the velocity error between 32^2 and 64^2 at least 1.8. Measured,
/// van Leer: L2 errors 9.4e-3, 1.45e-3, 1.74e-4 at 16, 32, 64 (orders 2.7, 3.1: at these grids
/// the limiter's clipping of the extrema dominates and shrinks faster than h^2; the viscous and
/// pressure errors, O(h^2), take over beyond 128), decay-rate errors +8.5%, +1.0%, +0.10%;
/// Koren: 7.9e-4, 6.9e-5 at 32, 64 (order 3.5), decay-rate errors +0.54%, +0.03%. Fails if viscosity, advection or the projection is inconsistent (the vortex is a
/// steady Euler solution whose advection is balanced by pressure: a wrong projection or a
/// non-conservative advection leaves errors of O(1) order).
#[test]
fn taylor_green_energy_decay_and_spatial_order() {
    let nu = 0.05;
    let (e16, r16, _) = taylor_green(16, nu, 1.0, None, Limiter::VanLeer, Projection::EachStage);
    let (e32, r32, _) = taylor_green(32, nu, 1.0, None, Limiter::VanLeer, Projection::EachStage);
    let (e64, r64, _) = taylor_green(64, nu, 1.0, None, Limiter::VanLeer, Projection::EachStage);
    let o1 = observed_order(e16, e32, 2.0);
    let o2 = observed_order(e32, e64, 2.0);
    println!(
        "Taylor-Green (van Leer): L2 error {e16:.3e} / {e32:.3e} / {e64:.3e} at 16/32/64, orders {o1:.2}, {o2:.2}; \
         decay-rate error {r16:+.2e} / {r32:+.2e} / {r64:+.2e}"
    );
    let (k32, kr32, _) = taylor_green(32, nu, 1.0, None, Limiter::Koren, Projection::EachStage);
    let (k64, kr64, _) = taylor_green(64, nu, 1.0, None, Limiter::Koren, Projection::EachStage);
    println!(
        "Taylor-Green (Koren): L2 error {k32:.3e} / {k64:.3e}, order {:.2}; decay-rate error {kr32:+.2e} / {kr64:+.2e}",
        observed_order(k32, k64, 2.0)
    );
    assert!(r32.abs() < 0.02, "decay rate error {r32} at 32^2");
    assert!(o2 > 1.8, "spatial order {o2}");
    assert!(observed_order(k32, k64, 2.0) > 1.8, "spatial order with Koren");
}

/// Law: the time integration is second order, with either projection scheme. On the 32^2
/// Taylor-Green grid, steps of fixed dt = 0.08, 0.04, 0.02 (Courant 0.4 to 0.1) against a
/// dt = 0.005 reference of the same scheme on the same grid; the observed order of the velocity
/// difference must be at least 1.8. Measured, both stages projected: differences 5.1e-6,
/// 1.25e-6, 2.9e-7, orders 2.02 and 2.09; projected after the corrector only
/// (`Projection::Final`): 2.56e-3, 6.16e-4, 1.45e-4, orders 2.05 and 2.09 (second order, with a
/// ~500 times larger constant: the unprojected predictor). A
/// first-order splitting (e.g. forgetting the pressure increment of stage 1 in stage 2, or the
/// Heun average) gives 1.
#[test]
fn taylor_green_time_order_is_two() {
    let nu = 0.05;
    for projection in [Projection::EachStage, Projection::Final] {
        let (_, _, reference) = taylor_green(32, nu, 1.0, Some(0.005), Limiter::VanLeer, projection);
        let errs: Vec<f64> = [0.08, 0.04, 0.02]
            .iter()
            .map(|dt| relative_l2_xy(&taylor_green(32, nu, 1.0, Some(*dt), Limiter::VanLeer, projection).2, &reference))
            .collect();
        let o1 = observed_order(errs[0], errs[1], 2.0);
        let o2 = observed_order(errs[1], errs[2], 2.0);
        println!(
            "Taylor-Green time ({projection:?}): errors {:.3e} / {:.3e} / {:.3e} at dt 0.08/0.04/0.02, orders {o1:.2}, {o2:.2}",
            errs[0], errs[1], errs[2]
        );
        assert!(o2 > 1.8, "time order {o2} ({projection:?})");
    }
}

// ----- lid-driven cavity -----------------------------------------------------------------------

/// Reference profiles of Ghia, Ghia & Shin (1982), read from tests/data (copied verbatim from the
/// project's shared reference folder, so a fresh clone has them); rows
/// that the file header names as a misprint ("... at x=0.9063 is a known misprint") are skipped
/// for the Reynolds number the header names.
fn ghia(file: &str, column: &str) -> Vec<(f64, f64)> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let text = std::fs::read_to_string(dir.join(file)).expect("Ghia file");
    let header = text.lines().next().unwrap_or("");
    let mut misprint: Option<(String, f64)> = None;
    if let Some(pos) = header.find("misprint") {
        let before = &header[..pos];
        let re = before.find("Re=").map(|p| before[p + 3..].split_whitespace().next().unwrap_or("").to_string());
        let x = before.rfind("x=").and_then(|p| before[p + 2..].split_whitespace().next().and_then(|v| v.parse::<f64>().ok()));
        if let (Some(re), Some(x)) = (re, x) {
            misprint = Some((re, x));
        }
    }
    let mut rdr = csv::ReaderBuilder::new().comment(Some(b'#')).from_reader(text.as_bytes());
    let headers = rdr.headers().unwrap().clone();
    let col = headers.iter().position(|h| h == column).expect("column");
    let mut out = Vec::new();
    for rec in rdr.records() {
        let rec = rec.unwrap();
        let x: f64 = rec[0].parse().unwrap();
        let v: f64 = rec[col].parse().unwrap();
        if let Some((re, xm)) = &misprint {
            if column.ends_with(&format!("re{re}")) && (x - xm).abs() < 1e-6 {
                continue;
            }
        }
        out.push((x, v));
    }
    out
}

fn interpolate(points: &[(f64, f64)], x: f64) -> f64 {
    for w in points.windows(2) {
        if x >= w[0].0 && x <= w[1].0 {
            let t = (x - w[0].0) / (w[1].0 - w[0].0);
            return w[0].1 + t * (w[1].1 - w[0].1);
        }
    }
    panic!("{x} outside the profile");
}

/// 2D cavity [0,1]^2 (one periodic cell in z), lid u = 1 at y = 1, nu = 1/Re, run to a steady
/// state. Pressure tolerance 1e-4 relative to each projection's right-hand side (the increment's:
/// the profiles agree with a 1e-6 run to the four digits quoted, at a third less cost). Returns (max, rms) deviation from Ghia of u on x = 1/2 and of v on y = 1/2.
fn cavity_vs_ghia(n: usize, re: u32) -> ((f64, f64), (f64, f64), f64) {
    let h = 1.0 / n as f64;
    let mut d = FluidDomain::new_box([n, n, 1], h, Vec3::zeros());
    d.periodic = [false, false, true];
    let lid = d.add_patch(PatchBc::Velocity { velocity_m_s: Vec3::new(1.0, 0.0, 0.0) });
    d.set_side(Side::YMax, lid);
    let params = FluidParams { pressure: PoissonParams { relative_tolerance: 1e-4, ..Default::default() }, ..params_nu(1.0 / re as f64) };
    let mut solver = FluidSolver::new(&d).unwrap();
    let mut state = FluidState::at_rest(&d);
    let clock = std::time::Instant::now();
    // steady when max|du/dt| < 1e-4 U^2/L (U = L = 1): the slowest mode then leaves < 1e-3 U
    let steady = SteadyParams { tolerance_per_s: 1e-4, max_steps: 100_000, max_time_s: 200.0 };
    let report = solver.run_to_steady(&mut state, &params, &steady).expect("steady cavity");
    let (steps, t) = (report.steps, report.time_s);
    println!(
        "cavity {n}^2 Re {re}: {steps} steps to t = {t:.1}, {:.2} s, {} levels",
        clock.elapsed().as_secs_f64(),
        solver.pressure_levels()
    );
    // u on x = 1/2: x-faces i = n/2 at y = (j + 1/2) h, with u = 0 at y = 0 and 1 at the lid.
    let mut u_line = vec![(0.0, 0.0)];
    for j in 0..n {
        u_line.push(((j as f64 + 0.5) * h, state.u_face_x[n / 2 + (n + 1) * j]));
    }
    u_line.push((1.0, 1.0));
    let mut v_line = vec![(0.0, 0.0)];
    for i in 0..n {
        v_line.push(((i as f64 + 0.5) * h, state.v_face_y[i + n * (n / 2)]));
    }
    v_line.push((1.0, 0.0));
    let stats = |line: &[(f64, f64)], reference: &[(f64, f64)]| {
        let devs: Vec<f64> = reference
            .iter()
            .filter(|(x, _)| *x > 0.0 && *x < 1.0)
            .map(|(x, v)| interpolate(line, *x) - v)
            .collect();
        let max = devs.iter().map(|d| d.abs()).fold(0.0, f64::max);
        let rms = (devs.iter().map(|d| d * d).sum::<f64>() / devs.len() as f64).sqrt();
        (max, rms)
    };
    let u_ref = ghia("ghia1982_u_vertical_centreline.csv", &format!("u_re{re}"));
    let v_ref = ghia("ghia1982_v_horizontal_centreline.csv", &format!("v_re{re}"));
    (stats(&u_line, &u_ref), stats(&v_line, &v_ref), t)
}

/// Law: the steady lid-driven cavity at Re = 100 (Ghia, Ghia & Shin 1982, their 129^2
/// multigrid solution, tables I and II) on a 48^2 grid. Tolerances: max deviation 0.02 and RMS
/// 0.01 of the lid speed on both centrelines (a second-order scheme at 48^2 lies within ~1% of
/// Ghia). Measured: u max 0.0049, RMS 0.0019; v max 0.0070, RMS 0.0038 (steady by t = 13.7). Fails on a wrong lid condition (moving wall half a cell above the
/// last u), on wrong corner or wall shear, on a projection that leaves divergence (the vortex
/// centre shifts), or on excessive numerical diffusion (first-order upwind at 48^2 misses the
/// minimum of u by ~0.03).
#[test]
fn lid_driven_cavity_re100_matches_ghia() {
    let ((u_max, u_rms), (v_max, v_rms), t) = cavity_vs_ghia(48, 100);
    println!("cavity Re 100, 48^2, steady at t = {t}: u max {u_max:.4} rms {u_rms:.4}; v max {v_max:.4} rms {v_rms:.4}");
    assert!(u_max < 0.02 && u_rms < 0.01, "u deviation max {u_max} rms {u_rms}");
    assert!(v_max < 0.02 && v_rms < 0.01, "v deviation max {v_max} rms {v_rms}");
}

/// Law: the steady lid-driven cavity at Re = 400 against Ghia et al. on 64^2 (the Re = 400
/// point at x = 0.9063 of table II is skipped: the file header names it a misprint). Same
/// tolerances as at Re = 100, max 0.02 and RMS 0.01: the thinner wall layers at Re = 400 are
/// resolved by 2-3 cells at 64^2, which a second-order scheme handles to ~1%. Measured: u max
/// 0.0089, RMS 0.0047; v max 0.0074, RMS 0.0044 (steady by t = 33); at 48^2 it would be u max
/// 0.0196, RMS 0.0100, v max 0.0193, RMS 0.0121, hence 64^2. At 128^2 (ignored test):
/// u max 0.0022, RMS 0.0013; v max 0.0040, RMS 0.0019.
#[test]
fn lid_driven_cavity_re400_matches_ghia() {
    let v_file = "ghia1982_v_horizontal_centreline.csv";
    assert_eq!(ghia(v_file, "v_re400").len() + 1, ghia(v_file, "v_re100").len(), "the misprinted row is skipped");
    let ((u_max, u_rms), (v_max, v_rms), t) = cavity_vs_ghia(64, 400);
    println!("cavity Re 400, 64^2, steady at t = {t}: u max {u_max:.4} rms {u_rms:.4}; v max {v_max:.4} rms {v_rms:.4}");
    assert!(u_max < 0.02 && u_rms < 0.01, "u deviation max {u_max} rms {u_rms}");
    assert!(v_max < 0.02 && v_rms < 0.01, "v deviation max {v_max} rms {v_rms}");
}

/// Re = 400 on 128^2, Ghia's own resolution (for the record; minutes).
#[test]
#[ignore]
fn lid_driven_cavity_re400_fine_grid() {
    let ((u_max, u_rms), (v_max, v_rms), t) = cavity_vs_ghia(128, 400);
    println!("cavity Re 400, 128^2, steady at t = {t}: u max {u_max:.4} rms {u_rms:.4}; v max {v_max:.4} rms {v_rms:.4}");
}

// ----- mass conservation -----------------------------------------------------------------------

/// A pressure-driven 2D channel (inlet at x = 0, outlet at x = L, walls off the grid) with a
/// cylinder in it whose SDF cuts cells at every fraction; returns solver, state, patch ids.
fn channel_with_cylinder() -> (FluidSolver, FluidState, FluidParams, u16, u16) {
    let (nx, ny) = (48, 18);
    let h = 1e-3 / 16.0;
    let mut d = FluidDomain::new_box([nx, ny, 1], h, Vec3::zeros());
    d.periodic = [false, false, true];
    let inlet = d.add_patch(PatchBc::Pressure { pressure_pa: 0.0 });
    let outlet = d.add_patch(PatchBc::Pressure { pressure_pa: 0.0 });
    d.set_side(Side::XMin, inlet);
    d.set_side(Side::XMax, outlet);
    let (y_lo, y_hi) = (0.6 * h, 0.6 * h + 1e-3);
    let centre = Vec3::new(15.3 * h, 9.1 * h, 0.0);
    let r = 3.7 * h;
    embed(&mut d, &|x: Vec3| {
        let channel = (x.y - y_lo).min(y_hi - x.y);
        let cylinder = ((x.x - centre.x).powi(2) + (x.y - centre.y).powi(2)).sqrt() - r;
        channel.min(cylinder)
    });
    let mut solver = FluidSolver::new(&d).unwrap();
    // outlet below ambient by a ramped dp(t): the paper's driving (eq. A2 shape, 2 Pa, 5 ms)
    solver.set_pressure_function(outlet, Box::new(|t: f64| -2.0 * (t / 5e-3).powi(2).min(1.0))).unwrap();
    let state = FluidState::at_rest(&d);
    let params = FluidParams {
        density_kg_m3: 1.16,
        viscosity_pa_s: 18.27e-6,
        dt_max_s: 1e-3,
        pressure: PoissonParams { relative_tolerance: 1e-10, ..Default::default() },
        ..Default::default()
    };
    (solver, state, params, inlet, outlet)
}

/// Law: mass conservation. After every projection the aperture-weighted net outflow of every
/// cell is zero to the Poisson tolerance, so the volume flux is the same through every plane
/// x = const, and inflow equals outflow. Tolerances: |div| h / max|u| < 1e-7 per cell and flux
/// mismatch < 1e-7 of the flow rate, for a Poisson tolerance 1e-10 (the residual is a
/// net face flux; the margin covers its distribution over the cells). Fails if the divergence
/// and the Poisson operator weight faces differently (a cut face counted open in one and not in
/// the other leaves O(1%) errors at the cylinder), or the projection uses a different gradient.
/// Measured after 150 steps (t = 4.65 ms, 0.86 m/s): worst |div| h/U 4.2e-10, inflow/outflow
/// mismatch 2e-14, plane fluxes 1.6e-13.
#[test]
fn mass_is_conserved_through_cut_cells() {
    let (mut solver, mut state, params, inlet, outlet) = channel_with_cylinder();
    let mut worst_div: f64 = 0.0;
    let mut info = None;
    for _ in 0..150 {
        let i = solver.step(&mut state, &params).unwrap();
        worst_div = worst_div.max(i.divergence_max_per_s * solver.domain().cell_size_m / i.max_face_speed_m_s);
        info = Some(i);
    }
    let info = info.unwrap();
    let q_in = -solver.boundary_flux_m3_s(&state, inlet);
    let q_out = solver.boundary_flux_m3_s(&state, outlet);
    let mut plane_mismatch: f64 = 0.0;
    for i in 0..=48 {
        plane_mismatch = plane_mismatch.max((solver.plane_flux_m3_s(&state, 0, i) - q_out).abs() / q_out);
    }
    println!(
        "mass: t = {:.2e} s, Q = {q_out:.4e} m^3/s per cell depth, max speed {:.3} m/s, worst |div| h/U {worst_div:.2e}, \
         in/out {:.2e}, planes {plane_mismatch:.2e}",
        info.time_s,
        info.max_face_speed_m_s,
        (q_in - q_out).abs() / q_out
    );
    assert!(q_out > 0.0, "flow goes from inlet to outlet");
    assert!(worst_div < 1e-7, "divergence {worst_div}");
    assert!((q_in - q_out).abs() < 1e-7 * q_out, "inflow {q_in} outflow {q_out}");
    assert!(plane_mismatch < 1e-7, "plane flux mismatch {plane_mismatch}");
    // the patches report their prescribed pressures
    assert_eq!(solver.patch_mean_pressure_pa(&state, inlet), 0.0);
    let p_out = -2.0 * (state.time_s / 5e-3).powi(2).min(1.0);
    assert!((solver.patch_mean_pressure_pa(&state, outlet) - p_out).abs() < 1e-12);
}

// ----- determinism, checkpoints, errors --------------------------------------------------------

fn small_cavity() -> (FluidSolver, FluidState, FluidParams) {
    let n = 24;
    let mut d = FluidDomain::new_box([n, n, 4], 1.0 / n as f64, Vec3::zeros());
    d.periodic = [false, false, true];
    let lid = d.add_patch(PatchBc::Velocity { velocity_m_s: Vec3::new(1.0, 0.0, 0.2) });
    d.set_side(Side::YMax, lid);
    let solver = FluidSolver::new(&d).unwrap();
    let state = FluidState::at_rest(&d);
    (solver, state, params_nu(0.01))
}

/// Invariant: the step does not depend on the number of threads (every parallel loop writes
/// disjoint outputs, reductions sum in a fixed order). Bitwise equality after 15 steps with
/// 1 and 3 threads (a grid of 2304 faces per plane, large enough that the kernels do run in
/// parallel). Fails on any order-dependent reduction.
#[test]
fn results_do_not_depend_on_thread_count() {
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let n = 40;
            let mut d = FluidDomain::new_box([n, n, 12], 1.0 / n as f64, Vec3::zeros());
            d.periodic = [false, false, true];
            let lid = d.add_patch(PatchBc::Velocity { velocity_m_s: Vec3::new(1.0, 0.0, 0.3) });
            d.set_side(Side::YMax, lid);
            let mut solver = FluidSolver::new(&d).unwrap();
            let mut state = FluidState::at_rest(&d);
            let params = params_nu(0.01);
            for _ in 0..15 {
                solver.step(&mut state, &params).unwrap();
            }
            state
        })
    };
    let a = run(1);
    let b = run(3);
    assert!(a.u_face_x.iter().any(|u| *u != 0.0));
    assert!(a == b, "states differ between 1 and 3 threads");
}

/// Invariant: the state is the checkpoint. Save -> restore into a fresh solver -> step gives
/// bitwise the same as stepping on. Fails if the solver carries state between steps. (The
/// copy is a clone: serde_json without its `float_roundtrip` feature does not parse every f64
/// back to the same bits, so a JSON checkpoint is not bitwise.)
#[test]
fn checkpoint_restore_gives_identical_steps() {
    let (mut solver, mut state, params) = small_cavity();
    for _ in 0..10 {
        solver.step(&mut state, &params).unwrap();
    }
    let saved = state.clone();
    for _ in 0..5 {
        solver.step(&mut state, &params).unwrap();
    }
    let (mut fresh, _, _) = small_cavity();
    let mut restored = saved;
    for _ in 0..5 {
        fresh.step(&mut restored, &params).unwrap();
    }
    assert!(state == restored);
}

/// NaN policy: a non-finite value stops the step with the field, its index and the time; it is
/// never carried on.
#[test]
fn non_finite_values_are_reported_with_field_and_place() {
    let (mut solver, mut state, params) = small_cavity();
    for _ in 0..3 {
        solver.step(&mut state, &params).unwrap();
    }
    let n = 24;
    let f = 5 + (n + 1) * (7 + n * 2);
    state.u_face_x[f] = f64::NAN;
    match solver.step(&mut state, &params) {
        Err(FluidError::NonFinite { field, index, time_s, .. }) => {
            assert_eq!(field, "u_face_x");
            assert_eq!(index, [5, 7, 2]);
            assert!(time_s > 0.0);
        }
        other => panic!("expected NonFinite, got {other:?}"),
    }
    let (mut solver, mut state, params) = small_cavity();
    solver.step(&mut state, &params).unwrap();
    state.p_cell_pa[3] = f64::INFINITY;
    assert!(matches!(solver.step(&mut state, &params), Err(FluidError::NonFinite { field: "p_cell_pa", index: [3, 0, 0], .. })));
}

/// The pressure solve reports failure as `NoConvergence { residual, iterations }` when it cannot
/// meet its tolerance within its iteration budget (here 1 iteration for 1e-14).
#[test]
fn pressure_solve_reports_no_convergence() {
    let (mut solver, mut state, mut params) = small_cavity();
    params.pressure = PoissonParams { relative_tolerance: 1e-14, max_iterations: 1, ..Default::default() };
    params.pressure_absolute_tolerance_relative_to_speed = 0.0;
    match solver.step(&mut state, &params) {
        Err(FluidError::NoConvergence { residual, iterations }) => {
            assert_eq!(iterations, 1);
            assert!(residual > 1e-14 && residual < 1.0);
        }
        other => panic!("expected NoConvergence, got {other:?}"),
    }
}

// ----- the Poisson solver alone ----------------------------------------------------------------

/// Law: MG-preconditioned CG solves the aperture-weighted Poisson equation to its tolerance,
/// with few iterations independent of the cut pattern. A 32 x 24 x 16 grid with random
/// apertures in [0.05, 1], a solid block (closed faces), a Dirichlet side (x-min) and a periodic
/// axis (z); b = K x_true with K written out independently here. Tolerance: relative residual
/// 1e-10 and then |x - x_true| < 1e-7 max|x_true| (the condition number of K at this size is
/// ~1e3-1e4); at most 40 iterations (a plain Jacobi-CG needs hundreds). Also the singular case
/// (no Dirichlet side) up to a constant, and a 33 x 25 x 16 grid, whose odd axes coarsen with a
/// one-child cell at their end (as the test rig's 28 x 73 x 26 does). Measured (Dirichlet,
/// singular): 10 and 10 iterations on 5 levels, 11 and 10 on 6 levels, error <= 2e-10. Fails on a wrong restriction/prolongation pairing (a
/// non-symmetric preconditioner stalls CG) or a wrong operator (the solution differs).
#[test]
fn multigrid_cg_solves_aperture_poisson() {
    for (n, dirichlet) in [([32usize, 24, 16], true), ([32, 24, 16], false), ([33, 25, 16], true), ([33, 25, 16], false)] {
        let periodic = [false, false, true];
        let mut seed = 12345u64;
        let mut rnd = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let solid = |c: [usize; 3]| (10..16).contains(&c[0]) && (5..12).contains(&c[1]);
        let mut coef: [Vec<f64>; 3] = Default::default();
        for a in 0..3 {
            let mut d = n;
            d[a] += 1;
            let mut v = vec![0.0; d[0] * d[1] * d[2]];
            for k in 0..d[2] {
                for j in 0..d[1] {
                    for i in 0..d[0] {
                        let c = [i, j, k];
                        let mut lo = c;
                        let touches_solid = (c[a] > 0 && {
                            lo[a] -= 1;
                            solid(lo)
                        }) || (c[a] < n[a] && solid(c));
                        let boundary = !periodic[a] && (c[a] == 0 || c[a] == n[a]);
                        let open = if boundary { dirichlet && a == 0 && c[a] == 0 } else { true };
                        let idx = i + d[0] * (j + d[1] * k);
                        v[idx] = if open && !touches_solid { 0.05 + 0.95 * rnd() } else { 0.0 };
                    }
                }
            }
            if periodic[a] {
                // mirror faces equal face 0
                for k in 0..d[2] {
                    for j in 0..d[1] {
                        for i in 0..d[0] {
                            let c = [i, j, k];
                            if c[a] == n[a] {
                                let mut c0 = c;
                                c0[a] = 0;
                                v[i + d[0] * (j + d[1] * k)] = v[c0[0] + d[0] * (c0[1] + d[1] * c0[2])];
                            }
                        }
                    }
                }
            }
            coef[a] = v;
        }
        let cells = n[0] * n[1] * n[2];
        let cell = |c: [usize; 3]| c[0] + n[0] * (c[1] + n[1] * c[2]);
        let mut x_true = vec![0.0; cells];
        for k in 0..n[2] {
            for j in 0..n[1] {
                for i in 0..n[0] {
                    if !solid([i, j, k]) {
                        x_true[cell([i, j, k])] = (0.3 * i as f64).sin() + 0.1 * j as f64 + rnd();
                    }
                }
            }
        }
        // b = K x_true, K written face by face
        let mut b = vec![0.0; cells];
        for a in 0..3 {
            let mut d = n;
            d[a] += 1;
            for k in 0..d[2] {
                for j in 0..d[1] {
                    for i in 0..d[0] {
                        let c = [i, j, k];
                        let cf = coef[a][i + d[0] * (j + d[1] * k)];
                        if cf == 0.0 || (periodic[a] && c[a] == n[a]) {
                            continue;
                        }
                        let mut lo = c;
                        let lo_cell = if c[a] > 0 {
                            lo[a] -= 1;
                            Some(cell(lo))
                        } else if periodic[a] {
                            lo[a] = n[a] - 1;
                            Some(cell(lo))
                        } else {
                            None
                        };
                        let hi_cell = if c[a] < n[a] { Some(cell(c)) } else { None };
                        match (lo_cell, hi_cell) {
                            (Some(l), Some(h)) => {
                                let flux = cf * (x_true[l] - x_true[h]);
                                b[l] += flux;
                                b[h] -= flux;
                            }
                            (None, Some(h)) => b[h] += 2.0 * cf * x_true[h],
                            (Some(l), None) => b[l] += 2.0 * cf * x_true[l],
                            (None, None) => {}
                        }
                    }
                }
            }
        }
        let mut solver = PoissonSolver::new(n, periodic, coef);
        assert_eq!(solver.is_singular(), !dirichlet);
        let mut x = vec![0.0; cells];
        let params = PoissonParams { relative_tolerance: 1e-10, ..Default::default() };
        let report = solver.solve(&mut b, &mut x, &params).unwrap();
        let fluid: Vec<usize> = (0..cells).filter(|c| solver.is_unknown(*c)).collect();
        let mean = |v: &[f64]| if dirichlet { 0.0 } else { fluid.iter().map(|c| v[*c]).sum::<f64>() / fluid.len() as f64 };
        let (mx, mt) = (mean(&x), mean(&x_true));
        let scale = x_true.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let err = fluid.iter().map(|c| ((x[*c] - mx) - (x_true[*c] - mt)).abs()).fold(0.0, f64::max) / scale;
        println!(
            "Poisson {n:?} {} : {} iterations, {} levels, residual {:.1e}, error {err:.1e}",
            if dirichlet { "Dirichlet" } else { "singular" },
            report.iterations,
            solver.level_count(),
            report.relative_residual
        );
        assert!(err < 1e-7, "solution error {err}");
        assert!(report.iterations <= 40, "{} iterations", report.iterations);
        assert_eq!(fluid.len(), cells - 6 * 7 * 16);
    }
}

// ----- throughput ------------------------------------------------------------------------------

/// Measures fluid cell-steps per second on a 64^3 lid-driven cavity (Re = 100, 3D, all walls,
/// lid u = 1) after 5 warm-up steps; prints steps, pressure iterations, threads. Not a pass/fail
/// test: run with `cargo test --release --test integration fluid_cell_steps -- --ignored --nocapture`.
#[test]
#[ignore]
fn fluid_cell_steps_per_second_cavity_64_cubed() {
    let n = 64;
    let mut d = FluidDomain::new_box([n, n, n], 1.0 / n as f64, Vec3::zeros());
    let lid = d.add_patch(PatchBc::Velocity { velocity_m_s: Vec3::new(1.0, 0.0, 0.0) });
    d.set_side(Side::YMax, lid);
    let mut solver = FluidSolver::new(&d).unwrap();
    let mut state = FluidState::at_rest(&d);
    let params = FluidParams { pressure: PoissonParams { relative_tolerance: 1e-6, ..Default::default() }, ..params_nu(0.01) };
    for _ in 0..5 {
        solver.step(&mut state, &params).unwrap();
    }
    let steps = 20;
    let clock = std::time::Instant::now();
    let mut iterations = 0;
    let mut last = None;
    let mut stages = [0.0; 3];
    for _ in 0..steps {
        let info = solver.step(&mut state, &params).unwrap();
        iterations += info.pressure_iterations;
        stages[0] += info.stage_times.momentum_s;
        stages[1] += info.stage_times.pressure_s;
        stages[2] += info.stage_times.checks_s;
        last = Some(info);
    }
    let wall = clock.elapsed().as_secs_f64();
    let cells = (n * n * n) as f64;
    println!(
        "64^3 cavity: {steps} steps in {wall:.2} s, {:.3e} cell-steps/s, {:.1} pressure iterations per step (2 solves), \
         {} threads; stages: momentum {:.2} s, pressure {:.2} s, checks {:.2} s; last dt {:.3e} s ({:?}), Co {:.3}",
        cells * steps as f64 / wall,
        iterations as f64 / steps as f64,
        rayon::current_num_threads(),
        stages[0],
        stages[1],
        stages[2],
        last.unwrap().dt_s,
        last.unwrap().dt_limit,
        last.unwrap().courant
    );
}

/// Law: a prescribed-velocity inlet fixes the flux, and all of it leaves through the pressure
/// outlet: Q_out = U_in * (open inlet area), the open area being the sum of the inlet face
/// apertures (walls off the grid cut the inlet's first and last faces). Tolerance 1e-8 of Q
/// (Poisson tolerance 1e-10). Fails if the normal velocity of a velocity patch is not counted
/// with its aperture in the divergence, or if the patch velocity does not reach the faces.
#[test]
fn velocity_inlet_flux_leaves_through_pressure_outlet() {
    let (nx, ny) = (24, 12);
    let h = 1e-3 / 10.0;
    let mut d = FluidDomain::new_box([nx, ny, 1], h, Vec3::zeros());
    d.periodic = [false, false, true];
    let u_in = 0.3;
    let inlet = d.add_patch(PatchBc::Velocity { velocity_m_s: Vec3::new(u_in, 0.0, 0.0) });
    let outlet = d.add_patch(PatchBc::Pressure { pressure_pa: 0.0 });
    d.set_side(Side::XMin, inlet);
    d.set_side(Side::XMax, outlet);
    let (y_lo, y_hi) = (0.55 * h, 0.55 * h + 1e-3);
    embed(&mut d, &|x: Vec3| (x.y - y_lo).min(y_hi - x.y));
    let open_area: f64 = (0..ny).map(|j| d.aperture_face_x[(nx + 1) * j]).sum::<f64>() * h * h;
    let mut solver = FluidSolver::new(&d).unwrap();
    let mut state = FluidState::at_rest(&d);
    let params = FluidParams {
        density_kg_m3: 1.16,
        viscosity_pa_s: 18.27e-6,
        pressure: PoissonParams { relative_tolerance: 1e-10, ..Default::default() },
        ..Default::default()
    };
    for _ in 0..40 {
        solver.step(&mut state, &params).unwrap();
    }
    let q_in = -solver.boundary_flux_m3_s(&state, inlet);
    let q_out = solver.boundary_flux_m3_s(&state, outlet);
    println!("velocity inlet: Q_in {q_in:.6e}, U A {:.6e}, Q_out {q_out:.6e}", u_in * open_area);
    assert!((q_in - u_in * open_area).abs() < 1e-12 * q_in);
    assert!((q_out - q_in).abs() < 1e-8 * q_in, "outflow {q_out} inflow {q_in}");
    // the pressure at the inlet rises above the outlet's to push the flow
    assert!(solver.patch_mean_pressure_pa(&state, inlet) > 0.0);
    // flow-rate driving (eq. A1 style): the prescribed inflow changes between steps and the
    // outflow follows within the same step (incompressible)
    for k in 1..=5 {
        let u_k = u_in * (1.0 + 0.2 * k as f64);
        solver.set_patch(inlet, PatchBc::Velocity { velocity_m_s: Vec3::new(u_k, 0.0, 0.0) }).unwrap();
        solver.step(&mut state, &params).unwrap();
        let q_out = solver.boundary_flux_m3_s(&state, outlet);
        assert!((q_out - u_k * open_area).abs() < 1e-8 * q_out, "step {k}: outflow {q_out} for {}", u_k * open_area);
    }
    // the kind of a patch cannot change under a built solver
    assert!(matches!(solver.set_patch(inlet, PatchBc::Wall), Err(FluidError::InvalidDomain(_))));
}

/// A flow that cannot become steady within its budget is reported as `NotSteady` with the last
/// rate of change, not returned as if converged: a Taylor-Green vortex decays for ever at the
/// relative rate 2 nu (here 0.1 /s), above the requested 1e-3 /s.
#[test]
fn steady_mode_reports_a_decaying_flow_as_not_steady() {
    let n = 16;
    let h = 2.0 * std::f64::consts::PI / n as f64;
    let mut d = FluidDomain::new_box([n, n, 1], h, Vec3::zeros());
    d.periodic = [true, true, true];
    let mut solver = FluidSolver::new(&d).unwrap();
    let mut state = FluidState::at_rest(&d);
    for j in 0..n {
        for i in 0..=n {
            state.u_face_x[i + (n + 1) * j] = (i as f64 * h).sin() * ((j as f64 + 0.5) * h).cos();
        }
    }
    for j in 0..=n {
        for i in 0..n {
            state.v_face_y[i + n * j] = -((i as f64 + 0.5) * h).cos() * (j as f64 * h).sin();
        }
    }
    let steady = SteadyParams { tolerance_per_s: 1e-3, max_steps: 1000, max_time_s: 2.0 };
    match solver.run_to_steady(&mut state, &params_nu(0.05), &steady) {
        Err(FluidError::NotSteady { time_s, change_rate_per_s }) => {
            println!("Taylor-Green in steady mode: not steady at t = {time_s:.3}, rate {change_rate_per_s:.4} /s");
            assert!(time_s >= 2.0);
            assert!((change_rate_per_s / 0.1 - 1.0).abs() < 0.1, "rate {change_rate_per_s}, expected ~2 nu = 0.1");
        }
        other => panic!("expected NotSteady, got {other:?}"),
    }
}

/// A periodic unit box of n x 2 x 1 cells with u = 1 everywhere, for the shear waves v(x - t).
fn uniform_stream_x(n: usize) -> (FluidSolver, FluidState) {
    let mut d = FluidDomain::new_box([n, 2, 1], 1.0 / n as f64, Vec3::zeros());
    d.periodic = [true, true, true];
    let solver = FluidSolver::new(&d).unwrap();
    let mut state = FluidState::at_rest(&d);
    state.u_face_x.iter_mut().for_each(|u| *u = 1.0);
    (solver, state)
}

/// Law: bounded (TVD) advection. An inviscid shear wave v(x - U t) with u = U uniform is an exact
/// solution of the Euler equations; with a top-hat v in [0, 1] advected once around a periodic
/// box at Courant 0.5, a TVD scheme keeps v in [0, 1] (to round-off) while smearing the edges.
/// Fails if the limiter is off (a central or unlimited upwind-biased flux overshoots by ~10-20%)
/// or if the time step exceeds the TVD bound of Heun with the limiter.
#[test]
fn tvd_advection_keeps_a_top_hat_bounded() {
    for limiter in [Limiter::VanLeer, Limiter::Koren] {
        let n = 64;
        let (mut solver, mut state) = uniform_stream_x(n);
        for (f, v) in state.v_face_y.iter_mut().enumerate() {
            let i = f % n;
            *v = if (16..32).contains(&i) { 1.0 } else { 0.0 };
        }
        let params = FluidParams { limiter, ..params_nu(0.0) };
        run_until(&mut solver, &mut state, &params, 1.0);
        let (lo, hi) = state.v_face_y.iter().fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
        let mass: f64 = state.v_face_y.iter().take(n * 2).sum::<f64>() / (2.0 * n as f64);
        println!("top hat ({limiter:?}): v in [{lo:.3e}, {hi:.6}], mean {mass:.6} (exact 0.25)");
        assert!(lo > -1e-12 && hi < 1.0 + 1e-12, "overshoot: v in [{lo}, {hi}]");
        assert!((mass - 0.25).abs() < 1e-12, "the scheme is conservative: mean {mass}");
        assert!(hi > 0.9, "the top hat survives one period (peak {hi})");
    }
}

/// Law: the modified equation of QUICK advection on the MAC grid. The inviscid shear wave
/// v = sin(k (x - U t)), k = 2 pi, with u = U = 1 uniform is an exact Euler solution; carried once
/// around the periodic unit box, QUICK's face values (the parabola through three face-centred
/// point values, error -h^3 v'''/16) leave, after the flux difference over h, a phase error
/// k^3 h^2 U t / 24 (that of the central difference of face values: second order, as for every
/// reconstruction from point values) and an amplitude loss k^4 h^3 U t / 16. The L2 error of v
/// relative to the wave is then sqrt(phase^2 + loss^2). Tolerance: within 5% of that at 32 and
/// 64 cells (the next terms are O((k h)^2) relative, 4% at 32; Heun's phase error at the fixed
/// Courant number 0.05, (k U dt)^2 k U t / 6, is about 1% of it). Measured: 1.061e-2 and
/// 2.538e-3 against 1.052e-2 and 2.551e-3. Van Leer, printed for comparison: 5.16e-2 and
/// 1.56e-2 (its limiter clips the crests). Fails with a reconstruction of another leading error
/// (central or linear-upwind face values).
#[test]
fn quick_shear_wave_error_follows_its_modified_equation() {
    let k = 2.0 * std::f64::consts::PI;
    let error = |n: usize, limiter: Limiter| {
        let h = 1.0 / n as f64;
        let (mut solver, mut state) = uniform_stream_x(n);
        let wave = |f: usize| (k * ((f % n) as f64 + 0.5) * h).sin();
        for (f, v) in state.v_face_y.iter_mut().enumerate() {
            *v = wave(f);
        }
        let params = FluidParams { limiter, dt_max_s: 0.05 * h, ..params_nu(0.0) };
        run_until(&mut solver, &mut state, &params, 1.0);
        let (num, den) = state.v_face_y.iter().enumerate().fold((0.0, 0.0), |(a, b), (f, v)| (a + (v - wave(f)).powi(2), b + wave(f).powi(2)));
        (num / den).sqrt()
    };
    for n in [32, 64] {
        let h = 1.0 / n as f64;
        let predicted = (k.powi(3) * h * h / 24.0).hypot(k.powi(4) * h.powi(3) / 16.0);
        let (quick, van_leer) = (error(n, Limiter::Quick), error(n, Limiter::VanLeer));
        println!("shear wave at {n} cells: QUICK L2 error {quick:.3e} (modified equation {predicted:.3e}), van Leer {van_leer:.3e}");
        assert!((quick / predicted - 1.0).abs() < 0.05, "QUICK error {quick} against {predicted} at {n} cells");
    }
}

/// Law: hydrostatic balance. Fluid under gravity in a closed container, here with a tilted
/// embedded wall cutting the cells, started at rest with p = 0: the first projection finds the
/// hydrostatic pressure, the fluid stays at rest, and the pressure difference between the bottom
/// and top walls is rho g H. Tolerances: pressure difference within 1e-9 relative (the field is
/// linear and the face pressures are extrapolated linearly; measured exact to 1e-9 Pa); speed
/// below 1e-5 g dt and decaying: the point-implicit wall shear divides the first step's
/// unbalanced g by (1 + dt nu / (theta h^2)) next to walls, which is not a gradient, so a
/// remnant of order (dt nu / (theta h^2)) g dt (<= 0.06 g dt here, mostly projected out) is left
/// and then decays by viscosity (measured 3.6e-6 g dt). Fails if the projection and the momentum
/// step use different gradients (O(1) g dt), if the body force has a wrong sign or factor, or
/// if the wall pressure is taken at the cell centre (off by rho g h/2 on each wall).
#[test]
fn hydrostatic_fluid_stays_at_rest() {
    let n = 16;
    let height = 0.02;
    let h = height / n as f64;
    let mut d = FluidDomain::new_box([n, n, 1], h, Vec3::zeros());
    d.periodic = [false, false, true];
    let bottom = d.add_patch(PatchBc::Wall);
    let top = d.add_patch(PatchBc::Wall);
    d.set_side(Side::YMin, bottom);
    d.set_side(Side::YMax, top);
    // fluid to the left of a tilted plane x < 0.7 L + 0.3 (y - L/2)
    embed(&mut d, &|x: Vec3| ((0.7 * height + 0.3 * (x.y - 0.5 * height)) - x.x) / (1.0f64 + 0.09).sqrt());
    let g = 9.81;
    let params = FluidParams {
        density_kg_m3: 1000.0,
        viscosity_pa_s: 1e-3,
        body_acceleration_m_s2: Vec3::new(0.0, -g, 0.0),
        dt_max_s: 1e-3,
        pressure: PoissonParams { relative_tolerance: 1e-12, ..Default::default() },
        ..Default::default()
    };
    let mut solver = FluidSolver::new(&d).unwrap();
    let mut state = FluidState::at_rest(&d);
    let mut speeds = Vec::new();
    for _ in 0..20 {
        let info = solver.step(&mut state, &params).unwrap();
        speeds.push(info.max_face_speed_m_s / (g * info.dt_s));
    }
    let worst = speeds.iter().cloned().fold(0.0, f64::max);
    let dp = solver.patch_mean_pressure_pa(&state, bottom) - solver.patch_mean_pressure_pa(&state, top);
    let dp_exact = params.density_kg_m3 * g * height;
    println!(
        "hydrostatic: max speed / (g dt) {:.3e} after the first step, {:.3e} after 20, dp {dp:.9} Pa, rho g H {dp_exact:.9} Pa",
        speeds[0], speeds[19]
    );
    assert!(worst < 1e-5, "spurious velocity {worst} g dt");
    assert!(speeds.windows(2).all(|w| w[1] <= w[0]), "the start-up remnant decays: {speeds:?}");
    assert!((dp / dp_exact - 1.0).abs() < 1e-9, "dp {dp} vs {dp_exact}");
}

// ----- eddy viscosity --------------------------------------------------------------------------

/// Channel of the plane Poiseuille test with nu(y) = nu0 (1 + 2 s), s = (y - y_lo)/H, through an
/// eddy viscosity nu_t = 2 nu0 s at the cell centres; returns q / q_exact - 1, with the exact
/// q = -g int (y_hi - t)(t - y*)/nu(t) dt, y* = int t/nu / int 1/nu (from nu u' = -g (y - y*),
/// u = 0 on both walls), by Simpson's rule on 20000 intervals.
fn variable_viscosity_channel_error(cells_across: usize) -> f64 {
    let height = 1e-3;
    let nu0 = 1.5e-5;
    let h = height / cells_across as f64;
    let g = 8.0 * nu0 * 0.05 / (height * height);
    let mut d = FluidDomain::new_box([2, cells_across + 2, 1], h, Vec3::zeros());
    d.periodic = [true, false, true];
    let y_lo = 0.7 * h;
    let y_hi = y_lo + height;
    embed(&mut d, &|x: Vec3| (x.y - y_lo).min(y_hi - x.y));
    let mut params = params_nu(nu0);
    params.body_acceleration_m_s2 = Vec3::new(g, 0.0, 0.0);
    let mut solver = FluidSolver::new(&d).unwrap();
    let s_of = |y: f64| ((y - y_lo) / height).clamp(0.0, 1.0);
    let nu_t: Vec<f64> = (0..d.n_cells_total())
        .map(|c| {
            let j = (c / 2) % (cells_across + 2);
            2.0 * nu0 * s_of((j as f64 + 0.5) * h)
        })
        .collect();
    solver.set_eddy_viscosity(&nu_t).unwrap();
    let mut state = FluidState::at_rest(&d);
    // slowest decay at the smallest viscosity: 1.6 H^2/nu0 leaves < 1e-6
    run_until(&mut solver, &mut state, &params, 1.6 * height * height / nu0);
    let q = solver.plane_flux_m3_s(&state, 0, 0) / h;
    let nu = |y: f64| nu0 * (1.0 + 2.0 * s_of(y));
    let simpson = |f: &dyn Fn(f64) -> f64| {
        let m = 20_000;
        let dy = height / m as f64;
        (0..=m)
            .map(|i| {
                let w = if i == 0 || i == m { 1.0 } else if i % 2 == 1 { 4.0 } else { 2.0 };
                w * f(y_lo + i as f64 * dy)
            })
            .sum::<f64>()
            * dy
            / 3.0
    };
    let y_star = simpson(&|t| t / nu(t)) / simpson(&|t| 1.0 / nu(t));
    let q_exact = -g * simpson(&|t| (y_hi - t) * (t - y_star) / nu(t));
    q / q_exact - 1.0
}

/// Law: steady channel flow with a viscosity varying across it, nu(y) = nu0 (1 + 2 s), given as an
/// eddy viscosity at the cell centres: q from the exact profile of nu u' = -g (y - y*), walls at
/// cell fractions 0.3 and 0.7. Tolerance 2% at 10 cells across; order at least 1.7 between 20 and
/// 40 cells. Measured: -1.17%, -0.37%, -0.10% at 10, 20, 40 (orders 1.68, 1.84; 1.92 to 80 in
/// the ignored study): second order, approached from below because the wall term takes nu_t at
/// the face rather than between the face and the wall, an O(h) local error whose weight fades.
/// Fails if the eddy viscosity is taken at the wrong place on the links (at the face instead of
/// the edge shifts the profile by half a cell: first order), if the wall term ignores it (the
/// top wall, where nu = 3 nu0, then has a third of its shear), or if the diffusion limit ignores
/// it (unstable).
#[test]
fn variable_viscosity_channel_flow_rate() {
    let e10 = variable_viscosity_channel_error(10);
    let e20 = variable_viscosity_channel_error(20);
    let e40 = variable_viscosity_channel_error(40);
    let (o1, o2) = (observed_order(e10.abs(), e20.abs(), 2.0), observed_order(e20.abs(), e40.abs(), 2.0));
    println!("variable viscosity channel: error {e10:+.3e} / {e20:+.3e} / {e40:+.3e} at 10/20/40 cells, orders {o1:.2}, {o2:.2}");
    assert!(e10.abs() < 0.02, "error {e10}");
    assert!(o2 > 1.7, "order {o2}");
}

#[test]
#[ignore]
fn variable_viscosity_convergence_study() {
    let mut prev: Option<f64> = None;
    for n in [10, 20, 40, 80] {
        let e = variable_viscosity_channel_error(n);
        match prev {
            Some(p) => println!("{n:3} cells: error {e:+.3e}, order {:.2}", observed_order(p.abs(), e.abs(), 2.0)),
            None => println!("{n:3} cells: error {e:+.3e}"),
        }
        prev = Some(e);
    }
}

// ----- momentum sources ------------------------------------------------------------------------

/// Brinkman channel: nu u'' - beta u + g = 0 between walls at cell fractions 0.3 and 0.7, beta
/// uniform (an implicit momentum source on the x-faces). Returns (q / q_exact - 1, centreline u
/// / (g / beta)) with q_exact = (g / beta) (H - (2/m) tanh(m H / 2)), m = sqrt(beta / nu).
fn brinkman_channel(cells_across: usize, m_h: f64) -> (f64, f64) {
    let height = 1e-3;
    let nu = 1.5e-5;
    let h = height / cells_across as f64;
    let beta = (m_h / height).powi(2) * nu;
    let g = 0.05 * beta; // Darcy speed 0.05 m/s
    let mut d = FluidDomain::new_box([2, cells_across + 2, 1], h, Vec3::zeros());
    d.periodic = [true, false, true];
    let y_lo = 0.7 * h;
    let y_hi = y_lo + height;
    embed(&mut d, &|x: Vec3| (x.y - y_lo).min(y_hi - x.y));
    let mut params = params_nu(nu);
    params.body_acceleration_m_s2 = Vec3::new(g, 0.0, 0.0);
    let mut solver = FluidSolver::new(&d).unwrap();
    let faces = d.aperture_face_x.len();
    solver.set_momentum_source(0, &vec![0.0; faces], &vec![beta; faces]).unwrap();
    let mut state = FluidState::at_rest(&d);
    // slowest decay rate beta + pi^2 nu / H^2
    let rate = beta + std::f64::consts::PI.powi(2) * nu / (height * height);
    // with beta dt > 2 Crank-Nicolson damps the drag mode by only |1 - beta dt/2| / (1 + beta dt/2)
    // per step (A- not L-stable), so also give it 200 steps
    let dt0 = solver.stable_dt(&state, &params).0;
    run_until(&mut solver, &mut state, &params, 16.0 / rate + 200.0 * dt0);
    let beta_dt = beta * solver.stable_dt(&state, &params).0;
    let q = solver.plane_flux_m3_s(&state, 0, 0) / h;
    let m = m_h / height;
    let q_exact = (g / beta) * (height - 2.0 / m * (0.5 * m * height).tanh());
    let j_mid = (cells_across + 2) / 2;
    let u_mid = state.u_face_x[3 * j_mid];
    println!(
        "Brinkman m H = {m_h}, {cells_across} cells: q error {:+.3e}, centre u / (g/beta) {:.6}, beta dt {:.2}",
        q / q_exact - 1.0,
        u_mid / (g / beta),
        beta_dt
    );
    (q / q_exact - 1.0, u_mid / (g / beta))
}

/// Law: Brinkman flow in a channel with a uniform drag -beta u (the form of the particle drag
/// of the coupling), q = (g/beta) (H - (2/m) tanh(m H/2)), m = sqrt(beta/nu). With m H = 6
/// (wall layers H/6): tolerance 2% at 10 cells across; order at least 1.7 between 40 and 80
/// cells. Measured: +1.2e-4, +1.1e-4, +4.1e-5, +1.2e-5 at 10, 20, 40, 80 (orders 0.14, 1.45,
/// 1.77: at coarse grids the error of the wall layers' curvature and the Poiseuille-like error
/// of the cut walls have opposite signs and nearly cancel; at m H = 0.5 the orders are 1.97,
/// 1.98). With a stiff drag, m H = 100 and beta dt ~ 6 (an explicit drag would be unstable
/// beyond 2), the solution must stay finite and reach the Darcy speed g/beta at the centre (to
/// 1e-6); its flow rate is then set by unresolved wall layers (printed, not gated). Fails if the
/// source is not applied, applied with the wrong sign or weight in either stage (the steady
/// state moves), or if the drag is explicit (blows up in the stiff case).
#[test]
fn brinkman_channel_with_implicit_drag() {
    let (e10, _) = brinkman_channel(10, 6.0);
    let (e40, _) = brinkman_channel(40, 6.0);
    let (e80, _) = brinkman_channel(80, 6.0);
    let order = observed_order(e40.abs(), e80.abs(), 2.0);
    println!("Brinkman m H = 6: order {order:.2} between 40 and 80 cells");
    assert!(e10.abs() < 0.02, "error {e10}");
    assert!(order > 1.7, "order {order}");
    let (_, centre) = brinkman_channel(20, 100.0);
    assert!((centre - 1.0).abs() < 1e-6, "Darcy speed at the centre: {centre}");
}

/// Invariant: the discretisation treats the three axes alike. The same 2D Taylor-Green vortex
/// set in the x-y, y-z and z-x planes (the third axis one periodic cell) gives the same kinetic
/// energy history and the same velocity field up to the relabelling of the axes, to round-off
/// (1e-12 relative). Fails on any axis-specific index or stride error (e.g. in z, which the 2D
/// tests never exercise), in the advection, viscosity, projection or multigrid.
#[test]
fn results_are_invariant_under_axis_permutation() {
    let n = 24;
    let h = 2.0 * std::f64::consts::PI / n as f64;
    // plane (p, q): u_p = sin x_p cos x_q, u_q = -cos x_p sin x_q
    let run = |p: usize, q: usize| {
        let mut dims = [1usize; 3];
        dims[p] = n;
        dims[q] = n;
        let mut d = FluidDomain::new_box(dims, h, Vec3::zeros());
        d.periodic = [true; 3];
        let mut solver = FluidSolver::new(&d).unwrap();
        let mut state = FluidState::at_rest(&d);
        for (axis, sign) in [(p, 1.0), (q, -1.0)] {
            let fd = d.face_dims(axis);
            let vel = state.velocity_mut(axis);
            for k in 0..fd[2] {
                for j in 0..fd[1] {
                    for i in 0..fd[0] {
                        let c = [i, j, k];
                        let pos = |b: usize| if b == axis { c[b] as f64 * h } else { (c[b] as f64 + 0.5) * h };
                        let (xp, xq) = (pos(p), pos(q));
                        vel[i + fd[0] * (j + fd[1] * k)] =
                            if sign > 0.0 { xp.sin() * xq.cos() } else { -xp.cos() * xq.sin() };
                    }
                }
            }
        }
        let params = params_nu(0.05);
        let mut energy = Vec::new();
        for _ in 0..20 {
            solver.step(&mut state, &params).unwrap();
            energy.push(solver.kinetic_energy_j(&state, 1.0));
        }
        // velocity samples u_p, u_q at face (a, b) of the plane, in plane coordinates
        let sample = |axis: usize, a: usize, b: usize| {
            let fd = d.face_dims(axis);
            let mut c = [0usize; 3];
            c[p] = a;
            c[q] = b;
            state.velocity(axis)[c[0] + fd[0] * (c[1] + fd[1] * c[2])]
        };
        let mut field = Vec::new();
        for b in 0..n {
            for a in 0..n {
                field.push(sample(p, a, b));
                field.push(sample(q, a, b));
            }
        }
        (energy, field)
    };
    let (e_xy, f_xy) = run(0, 1);
    for (p, q) in [(1, 2), (2, 0)] {
        let (e, f) = run(p, q);
        let de = e.iter().zip(&e_xy).map(|(a, b)| (a - b).abs() / b).fold(0.0, f64::max);
        let df = f.iter().zip(&f_xy).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        println!("axis permutation ({p},{q}) vs (0,1): energy {de:.1e}, field {df:.1e}");
        assert!(de < 1e-12 && df < 1e-12, "plane ({p},{q}) differs: energy {de}, field {df}");
    }
}

// ----- k-omega SST -----------------------------------------------------------------------------

/// Law: decay of homogeneous turbulence without production (no walls: F1 = 0, beta = beta2):
/// omega = omega0 / (1 + beta2 omega0 t), k = k0 (1 + beta2 omega0 t)^(-beta*/beta2). The
/// point-implicit sink reproduces omega exactly (to round-off: the update is the exact solution
/// of the Riccati equation) and k to first order in dt: a local error of
/// beta* omega^2 dt^2 (beta* - beta2) / 2 in ln k per step, 3e-5 over this run; tolerance 1e-4.
/// Fails on a wrong constant, a wrong blending far from walls (beta1 instead of beta2: 10% off)
/// or an explicit sink.
#[test]
fn sst_homogeneous_decay_matches_analytic() {
    let mut d = FluidDomain::new_box([4, 4, 4], 0.01, Vec3::zeros());
    d.periodic = [true; 3];
    let fluid = FluidState::at_rest(&d);
    let constants = SstConstants::default();
    let mut sst = KOmegaSst::new(&d, constants.clone()).unwrap();
    let (k0, w0) = (1.0, 10.0);
    let mut turb = TurbulenceState::uniform(&d, k0, w0);
    let dt = 1e-3;
    for _ in 0..1000 {
        sst.update(&fluid, &mut turb, dt, 1.5e-5).unwrap();
    }
    let t = 1.0;
    let (b2, bs) = (constants.beta2, constants.beta_star);
    let w_exact = w0 / (1.0 + b2 * w0 * t);
    let k_exact = k0 * (1.0 + b2 * w0 * t).powf(-bs / b2);
    let (k, w) = (turb.k_cell_m2_s2[17], turb.omega_cell_per_s[17]);
    println!("SST decay: k {k:.6} vs {k_exact:.6} ({:+.1e}), omega {w:.6} vs {w_exact:.6} ({:+.1e})", k / k_exact - 1.0, w / w_exact - 1.0);
    assert!((w / w_exact - 1.0).abs() < 1e-10);
    assert!((k / k_exact - 1.0).abs() < 1e-4);
    assert!(sst.blending_f1().iter().all(|f| *f < 1e-12), "F1 = 0 far from walls");
    // nu_t = k / omega where the strain rate is zero
    let nu_t = sst.eddy_viscosity()[17];
    assert!((nu_t / (k / w) - 1.0).abs() < 1e-3, "nu_t {nu_t}, k/omega {}", k / w);
}

/// Law: a non-finite value inside the SST update is an error naming the field, the cell and the
/// time, and the failed update leaves k, omega and the eddy viscosity as they were. A NaN in k at one cell of a
/// periodic 4^3 box at rest reaches the cells beside it through the diffusion of k; the first
/// of them in index order is (1, 0, 0), below (1, 0, 1) along z. Exact: the error's cell is a
/// grid index. Fails if a floor (`f64::max` returns the other operand for a NaN) turns the NaN
/// into k_min, as it did before, or if the state is written before the check.
#[test]
fn sst_update_reports_a_non_finite_k_and_keeps_the_state() {
    let mut d = FluidDomain::new_box([4, 4, 4], 0.01, Vec3::zeros());
    d.periodic = [true; 3];
    let fluid = FluidState::at_rest(&d);
    let mut sst = KOmegaSst::new(&d, SstConstants::default()).unwrap();
    let mut turb = TurbulenceState::uniform(&d, 1.0, 10.0);
    sst.update(&fluid, &mut turb, 1e-3, 1.5e-5).unwrap();
    let c = [1, 0, 1];
    turb.k_cell_m2_s2[c[0] + 4 * (c[1] + 4 * c[2])] = f64::NAN;
    let before = turb.clone();
    let nu_t_before = sst.eddy_viscosity().to_vec();
    match sst.update(&fluid, &mut turb, 1e-3, 1.5e-5) {
        Err(FluidError::NonFinite { field, index, position_m, .. }) => {
            assert_eq!(field, "k_cell_m2_s2");
            assert_eq!(index, [1, 0, 0]);
            assert!(position_m.iter().all(|x| x.is_finite()));
        }
        other => panic!("expected a non-finite error, got {other:?}"),
    }
    assert!(turb.k_cell_m2_s2.iter().zip(&before.k_cell_m2_s2).all(|(a, b)| a.to_bits() == b.to_bits()), "k changed");
    assert_eq!(turb.omega_cell_per_s, before.omega_cell_per_s, "omega changed");
    assert_eq!(sst.eddy_viscosity(), &nu_t_before[..], "nu_t changed");
}

/// Law: Spalding's law of the wall, y+ = u+ + e^{-kappa B} (e^{kappa u+} - 1 - kappa u+ -
/// (kappa u+)^2/2 - (kappa u+)^3/6), is inverted for the friction velocity from a speed and a
/// distance in the viscous sublayer, the buffer layer and the log layer (u+ = 1 ... 30,
/// y+ = 1 ... 2e4) to 1e-12 (the iteration stops at a relative step of 1e-15; 1e-12 leaves room
/// for the round-off of Y near the root). Fails if the Newton iteration stops early or diverges.
#[test]
fn spalding_law_inversion_round_trips() {
    let c = SstConstants::default();
    let nu = 1.5e-5;
    let y = 1e-4;
    for u_plus in [1.0, 1.5, 3.0, 5.0, 8.0, 12.0, 16.0, 20.0, 25.0, 30.0] {
        let y_plus = c.spalding_y_plus(u_plus);
        let u_tau = y_plus * nu / y;
        let got = c.friction_velocity(u_plus * u_tau, y, nu);
        assert!((got / u_tau - 1.0).abs() < 1e-12, "u+ {u_plus}: {got} vs {u_tau}");
    }
}

/// Turbulent channel with k-omega SST and wall functions: returns (C_f / C_f,Dean - 1, U_b/u_tau).
fn sst_channel(re_tau: f64, cells_across: usize) -> (f64, f64) {
    let delta = 0.5e-2; // half-height
    let nu = 1.5e-5;
    let u_tau = re_tau * nu / delta;
    let g = u_tau * u_tau / delta; // body force balancing the wall shear
    let height = 2.0 * delta;
    let h = height / cells_across as f64;
    let mut d = FluidDomain::new_box([2, cells_across + 2, 1], h, Vec3::zeros());
    d.periodic = [true, false, true];
    let y_lo = 0.7 * h;
    let y_hi = y_lo + height;
    embed(&mut d, &|x: Vec3| (x.y - y_lo).min(y_hi - x.y));
    let mut params = params_nu(nu);
    params.body_acceleration_m_s2 = Vec3::new(g, 0.0, 0.0);
    params.pressure.relative_tolerance = 1e-8;
    let mut solver = FluidSolver::new(&d).unwrap();
    let mut sst = KOmegaSst::new(&d, SstConstants::default()).unwrap();
    let mut state = FluidState::at_rest(&d);
    // start from a plug at the expected bulk speed with moderate turbulence
    let u0 = 18.0 * u_tau;
    for (f, u) in state.u_face_x.iter_mut().enumerate() {
        if solver.is_active_face(0, f) {
            *u = u0;
        }
    }
    let k0 = 1.0 * u_tau * u_tau;
    let mut turb = TurbulenceState::uniform(&d, k0, k0.sqrt() / (0.09f64.powf(0.25) * 0.1 * delta));
    let t_end = 200.0 * delta / u_tau;
    while state.time_s < t_end {
        let info = solver.step(&mut state, &params).unwrap();
        sst.update(&state, &mut turb, info.dt_s, nu).unwrap();
        solver.set_eddy_viscosity(sst.eddy_viscosity()).unwrap();
    }
    if std::env::var("SST_PROFILE").is_ok() {
        for j in 0..cells_across + 2 {
            let c = d.cell_index(0, j, 0);
            let y = d.wall_distance_cell_m[c];
            let u = state.u_face_x[3 * j];
            println!(
                "j {j:2} y+ {:7.1} u+ {:6.2} k/ut2 {:6.3} nut/(kappa ut y) {:6.3} F1 {:.3}",
                y * u_tau / nu,
                u / u_tau,
                turb.k_cell_m2_s2[c] / (u_tau * u_tau),
                sst.eddy_viscosity()[c] / (0.41 * u_tau * y.max(1e-30)),
                sst.blending_f1()[c]
            );
        }
    }
    let q = solver.plane_flux_m3_s(&state, 0, 0) / h;
    let u_b = q / height;
    let re_m = u_b * height / nu;
    let cf = 2.0 * (u_tau / u_b).powi(2);
    let cf_dean = 0.073 * re_m.powf(-0.25);
    (cf / cf_dean - 1.0, u_b / u_tau)
}

/// Law: friction of a fully developed turbulent channel, Dean's correlation
/// C_f = 0.073 Re_m^(-1/4) (Re_m = U_b 2 delta / nu), with k-omega SST and the wall treatment
/// (Spalding nu_t, blended wall omega, law-of-the-wall production in the wall cells). Periodic
/// channel driven by g = u_tau^2 / delta at Re_tau = 395 (Re_m ~ 1.4e4), 20 cells across the
/// height, walls cutting cells at fractions 0.3 and 0.7 (first cell centres at y+ = 32 and 8),
/// from a plug to t = 200 delta/u_tau. Tolerance 5% in C_f (the issue's; Dean's correlation
/// itself scatters by a few per cent). Measured +2.2% (U_b/u_tau = 16.99); the ignored study
/// gives -0.2% at Re_tau = 1000 with 40 cells and -0.2% at Re_tau = 395 with 40 cells. Fails
/// on a wrong wall treatment (the first version, with the resolved production nu_t S^2 in the
/// wall cells and the cut cells whose centre lies in the wall counted as wall cells, had k 10x
/// too large near the wall and C_f +28%), with wrong SST constants, blending or limiter, or if
/// the eddy viscosity does not reach the momentum equation.
/// The pipe version (Blasius) is `sst_turbulent_pipe_study` (ignored: 8 min).
#[test]
fn sst_turbulent_channel_friction_matches_dean() {
    let (e, ub) = sst_channel(395.0, 20);
    println!("SST channel Re_tau 395, 20 cells: C_f / Dean - 1 = {e:+.3e}, U_b/u_tau {ub:.3}");
    assert!(e.abs() < 0.05, "C_f off Dean by {e}");
}

#[test]
#[ignore]
fn sst_turbulent_channel_study() {
    for (re_tau, n) in [(395.0, 20), (395.0, 40), (1000.0, 40)] {
        let (e, ub) = sst_channel(re_tau, n);
        println!("SST channel Re_tau {re_tau}, {n} cells: C_f / Dean - 1 = {e:+.3e}, U_b/u_tau {ub:.3}");
    }
}

/// Turbulent pipe (SDF, off-grid axis) with k-omega SST: returns (f / f_Blasius - 1, Re).
fn sst_pipe(re_tau: f64, cells_across_diameter: f64) -> (f64, f64) {
    let radius = 0.5e-2;
    let nu = 1.5e-5;
    let u_tau = re_tau * nu / radius;
    let g = 2.0 * u_tau * u_tau / radius;
    let h = 2.0 * radius / cells_across_diameter;
    let n = (cells_across_diameter.ceil() as usize) + 2;
    let mut d = FluidDomain::new_box([2, n, n], h, Vec3::zeros());
    d.periodic = [true, false, false];
    let centre = Vec3::new(0.0, 0.5 * n as f64 * h + 0.13 * h, 0.5 * n as f64 * h - 0.29 * h);
    embed(&mut d, &|x: Vec3| radius - ((x.y - centre.y).powi(2) + (x.z - centre.z).powi(2)).sqrt());
    let mut params = params_nu(nu);
    params.body_acceleration_m_s2 = Vec3::new(g, 0.0, 0.0);
    params.pressure.relative_tolerance = 1e-8;
    let mut solver = FluidSolver::new(&d).unwrap();
    let mut sst = KOmegaSst::new(&d, SstConstants::default()).unwrap();
    let mut state = FluidState::at_rest(&d);
    let u0 = 16.0 * u_tau;
    for (f, u) in state.u_face_x.iter_mut().enumerate() {
        if solver.is_active_face(0, f) {
            *u = u0;
        }
    }
    let k0 = u_tau * u_tau;
    let mut turb = TurbulenceState::uniform(&d, k0, k0.sqrt() / (0.09f64.powf(0.25) * 0.1 * radius));
    let t_end = 200.0 * radius / u_tau;
    while state.time_s < t_end {
        let info = solver.step(&mut state, &params).unwrap();
        sst.update(&state, &mut turb, info.dt_s, nu).unwrap();
        solver.set_eddy_viscosity(sst.eddy_viscosity()).unwrap();
    }
    let area = std::f64::consts::PI * radius * radius;
    let u_b = solver.plane_flux_m3_s(&state, 0, 0) / area;
    let re = u_b * 2.0 * radius / nu;
    let f = 8.0 * (u_tau / u_b).powi(2);
    let f_blasius = 0.3164 * re.powf(-0.25);
    (f / f_blasius - 1.0, re)
}

#[test]
#[ignore]
fn sst_turbulent_pipe_study() {
    for (re_tau, n) in [(500.0, 20.6), (1000.0, 30.6)] {
        let (e, re) = sst_pipe(re_tau, n);
        println!("SST pipe Re_tau {re_tau}, {n} cells across: Re {re:.0}, f / Blasius - 1 = {e:+.3e}");
    }
}

// ----- pisoFoam peer (bench/openfoam) ----------------------------------------------------------
// `#[ignore]`d: run by bench/openfoam/run.sh beside OpenFOAM's pisoFoam on the same cavity.
// Lid-driven cavity [0,1]^3 (or [0,1]^2 with CAVITY_NZ=1, one periodic cell in z), lid u = 1 at
// y = 1, nu = 1/Re, from rest, a FIXED time step for a fixed number of steps. Environment:
//   CAVITY_N (64), CAVITY_NZ (= N; 1 = 2D), CAVITY_RE (400), CAVITY_DT (0.005), CAVITY_STEPS
//   (100), CAVITY_TOL (1e-6: each pressure solve stops at ||r||_2 <= tol ||b||_2),
//   CAVITY_PROJECTION (each_stage; or final: one pressure solve per step), CAVITY_SWEEPS (2:
//   red-black sweeps before and after each coarse correction), CAVITY_OUT (a directory: writes
//   dpisim_u.csv (y, u on x = z = 1/2) and dpisim_v.csv (x, v on y = z = 1/2)).
// The step's own dt limits (Courant 0.5, half the explicit viscous limit) must allow CAVITY_DT:
// the test fails, naming the limit, if any step took a smaller dt. Prints one `DPISIM ...` line:
// the wall and CPU seconds (user + sys of the process, all threads, /proc/self/stat) of the
// step loop, warm-up excluded (the first step), and cell-steps per second of both.
// ---------------------------------------------------------------------------------------------

/// User + system CPU seconds of this process (all threads), from /proc/self/stat.
fn cavity_process_cpu_s() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    let ticks = |k: usize| f.get(k).and_then(|s| s.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / 100.0
}

#[test]
#[ignore]
fn bench_pisofoam_peer_cavity() {
    let var = |name: &str, default: &str| std::env::var(name).unwrap_or_else(|_| default.to_string());
    let n: usize = var("CAVITY_N", "64").parse().expect("CAVITY_N");
    let nz: usize = var("CAVITY_NZ", &n.to_string()).parse().expect("CAVITY_NZ");
    let re: f64 = var("CAVITY_RE", "400").parse().expect("CAVITY_RE");
    let dt: f64 = var("CAVITY_DT", "0.005").parse().expect("CAVITY_DT");
    let steps: usize = var("CAVITY_STEPS", "100").parse().expect("CAVITY_STEPS");
    let tol: f64 = var("CAVITY_TOL", "1e-6").parse().expect("CAVITY_TOL");
    let sweeps: usize = var("CAVITY_SWEEPS", "2").parse().expect("CAVITY_SWEEPS");
    let projection = match var("CAVITY_PROJECTION", "each_stage").as_str() {
        "each_stage" => Projection::EachStage,
        "final" => Projection::Final,
        other => panic!("CAVITY_PROJECTION must be each_stage or final, not {other:?}"),
    };
    assert!(steps >= 2, "CAVITY_STEPS must be at least 2 (the first step is the warm-up)");
    let h = 1.0 / n as f64;
    let mut d = FluidDomain::new_box([n, n, nz], h, Vec3::zeros());
    if nz == 1 {
        d.periodic = [false, false, true];
    }
    let lid = d.add_patch(PatchBc::Velocity { velocity_m_s: Vec3::new(1.0, 0.0, 0.0) });
    d.set_side(Side::YMax, lid);
    let params = FluidParams {
        dt_max_s: dt,
        pressure: PoissonParams { relative_tolerance: tol, max_iterations: 1000, smoothing_sweeps: sweeps, ..Default::default() },
        projection,
        ..params_nu(1.0 / re)
    };
    let mut solver = FluidSolver::new(&d).unwrap();
    let mut state = FluidState::at_rest(&d);
    let check = |info: &StepInfo, k: usize| {
        assert!((info.dt_s - dt).abs() <= 1e-12 * dt, "step {k}: dt {:.6e} < CAVITY_DT {dt:.6e} (limited by {:?})", info.dt_s, info.dt_limit);
    };
    check(&solver.step(&mut state, &params).unwrap(), 0);
    let (clock, cpu0) = (std::time::Instant::now(), cavity_process_cpu_s());
    let mut iterations = 0;
    let mut worst_residual = 0.0f64;
    let mut max_courant = 0.0f64;
    for k in 1..steps {
        let info = solver.step(&mut state, &params).unwrap();
        check(&info, k);
        iterations += info.pressure_iterations;
        worst_residual = worst_residual.max(info.pressure_residual);
        max_courant = max_courant.max(info.courant);
    }
    let (wall, cpu) = (clock.elapsed().as_secs_f64(), cavity_process_cpu_s() - cpu0);
    let cells = (n * n * nz) as f64;
    let timed = (steps - 1) as f64;
    println!(
        "DPISIM cavity {n}x{n}x{nz} Re {re} dt {dt} steps {steps} t_end {:.6} projection {projection:?} sweeps {sweeps} threads {} timed_steps {} wall_s {wall:.3} cpu_s {cpu:.3} \
         cell_steps_per_s_wall {:.4e} cell_steps_per_s_cpu {:.4e} pressure_its_per_step {:.2} worst_rel_residual {worst_residual:.2e} max_courant {max_courant:.3}",
        state.time_s,
        rayon::current_num_threads(),
        steps - 1,
        cells * timed / wall,
        cells * timed / cpu.max(1e-9),
        iterations as f64 / timed
    );
    if let Ok(dir) = std::env::var("CAVITY_OUT") {
        let dir = std::path::Path::new(&dir);
        std::fs::create_dir_all(dir).unwrap();
        // x = 1/2 is the x-face i = n/2; z = 1/2 is a cell face for even nz (mean of the two
        // cell layers beside it), the cell layer k = nz/2 for odd nz (nz = 1: the 2D cavity).
        let ks: Vec<usize> = if nz % 2 == 0 { vec![nz / 2 - 1, nz / 2] } else { vec![nz / 2] };
        let mean = |f: &dyn Fn(usize) -> f64| ks.iter().map(|k| f(*k)).sum::<f64>() / ks.len() as f64;
        let mut u_csv = String::from("y,u\n");
        for j in 0..n {
            let u = mean(&|k| state.u_face_x[n / 2 + (n + 1) * (j + n * k)]);
            u_csv += &format!("{},{}\n", (j as f64 + 0.5) * h, u);
        }
        let mut v_csv = String::from("x,v\n");
        for i in 0..n {
            let v = mean(&|k| state.v_face_y[i + n * (n / 2 + (n + 1) * k)]);
            v_csv += &format!("{},{}\n", (i as f64 + 0.5) * h, v);
        }
        std::fs::write(dir.join("dpisim_u.csv"), u_csv).unwrap();
        std::fs::write(dir.join("dpisim_v.csv"), v_csv).unwrap();
    }
}
