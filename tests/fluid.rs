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
    FluidDomain, FluidError, FluidParams, FluidSolver, FluidState, Limiter, PatchBc, PoissonParams, PoissonSolver, Side,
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

/// Runs until `t_end` (s) and returns the last step's info.
fn run_until(solver: &mut FluidSolver, state: &mut FluidState, params: &FluidParams, t_end: f64) -> dpisim::fluid::StepInfo {
    let mut p = params.clone();
    let mut last = None;
    while state.time_s < t_end * (1.0 - 1e-12) {
        p.dt_max_s = params.dt_max_s.min(t_end - state.time_s);
        last = Some(solver.step(state, &p).expect("fluid step"));
    }
    last.expect("at least one step")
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
