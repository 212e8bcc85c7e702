//! The geometry's voxels as the fluid domain (`FluidDomain::from_voxels`), and air flow through
//! the test rig (DESIGN.md §5) driven by the paper's inlet-outlet pressure drop (eq. A2).
//!
//! Each test opens with its law, its tolerance and how it fails if the code is wrong. The rig
//! measurement at the paper's dp = 4.53 kPa (the first data point of the device-resistance
//! calibration, issue 3 item 6) is an ignored test that prints its numbers:
//! `nice -n 19 cargo test --release --test integration rig_resistance -- --ignored --nocapture`,
//! with `RIG_CELL_MM`, `RIG_DP_PA`, `RIG_T_END_MS` and `RIG_WALL_S` to change its grid, pressure
//! drop, simulated time and wall-time budget.

use std::path::Path;
use std::time::Instant;

use dpisim::Vec3;
use dpisim::fluid::from_voxels::OpenBoundaries;
use dpisim::fluid::{FluidDomain, FluidParams, FluidSolver, FluidState, PatchBc, PoissonParams, Side, StepInfo};
use dpisim::geometry::sdf::Shape;
use dpisim::geometry::{Aabb, Body, Device, GeometryConfig, Patch, PatchKind, TestRigConfig, Voxels};

// ----- helpers ---------------------------------------------------------------------------------

/// A straight channel along x whose walls are the box's y and z sides: the body is a box that
/// runs through the -x and +x sides (labelled inlet and outlet), exactly as the rig's inlet
/// channels run through the rig's box.
fn box_channel_device(n: [usize; 3], h: f64, inlet_label: u16) -> Device {
    let extent = Vec3::new(n[0] as f64 * h, n[1] as f64 * h, n[2] as f64 * h);
    let domain = Aabb::new(Vec3::zeros(), extent);
    let beyond = extent.norm();
    let body = Shape::Box {
        bounds: Aabb::new(Vec3::new(-beyond, 0.0, 0.0), Vec3::new(extent.x + beyond, extent.y, extent.z)),
        labels: [0; 6],
    };
    Device {
        body: Body::Csg(body),
        domain,
        domain_labels: [inlet_label, 2, 0, 0, 0, 0],
        patches: vec![
            Patch { name: "wall".into(), kind: PatchKind::Wall },
            Patch { name: "inlet".into(), kind: PatchKind::Inlet },
            Patch { name: "outlet".into(), kind: PatchKind::Outlet },
        ],
        rig: None,
    }
}

/// Air (the paper's Table 3) with a tight pressure tolerance.
fn air(relative_tolerance: f64) -> FluidParams {
    FluidParams { pressure: PoissonParams { relative_tolerance, ..Default::default() }, ..Default::default() }
}

fn rig_voxels(rig: TestRigConfig, cell_size_mm: f64) -> Voxels {
    let cfg = GeometryConfig { cell_size_mm, rig, ..Default::default() };
    let device = dpisim::geometry::build(&cfg, Path::new(".")).expect("rig builds");
    device.voxelise(cell_size_mm * 1e-3).expect("rig voxelises")
}

/// Patch ids (fluid = geometry) of the rig: inlet_1, inlet_2, outlet.
fn rig_patch_ids(v: &Voxels) -> (u16, u16, u16) {
    let id = |name: &str| v.patches.iter().position(|p| p.name == name).expect("rig patch") as u16;
    (id("inlet_1"), id("inlet_2"), id("outlet"))
}

/// A rig shortened to a few thousand fluid cells at 0.5 mm: a 6 mm pipe (y = 8 to 14 mm),
/// 12 x 12 x 4 mm plenum, inlet channels 1 mm longer than the chamber radius. Its box is
/// [-8, 8] x [-3, 18] x [-8, 8] mm, whole cells at 0.5 mm and centred on the pipe axis in x and
/// z, so the grid keeps the rig's symmetry under the 180° rotation about the pipe axis.
fn short_rig() -> TestRigConfig {
    TestRigConfig {
        pipe_outlet_y_mm: 14.0,
        plenum_width_mm: 12.0,
        plenum_depth_mm: 12.0,
        plenum_length_mm: 4.0,
        inlet_length_mm: 8.0,
        ..Default::default()
    }
}

/// Flow rates of one step (m^3/s): into the device through inlet_1 and inlet_2 (positive
/// inflow), and out of it through the outlet (positive outflow).
struct Rates {
    inlet_1: f64,
    inlet_2: f64,
    outlet: f64,
}

fn rates(solver: &FluidSolver, state: &FluidState, ids: (u16, u16, u16)) -> Rates {
    Rates {
        inlet_1: -solver.boundary_flux_m3_s(state, ids.0),
        inlet_2: -solver.boundary_flux_m3_s(state, ids.1),
        outlet: solver.boundary_flux_m3_s(state, ids.2),
    }
}

// ----- the adapter -----------------------------------------------------------------------------

/// Law: the adapter only copies, so a voxelised channel whose walls are the box sides is the
/// channel `FluidDomain::new_box` builds by hand (inlet and outlet sides on pressure patches),
/// and the solver steps the two identically. Exact (bitwise): every array is compared with
/// `==`, except the apertures on the closed wall sides (the geometry writes 0 there, new_box 1;
/// the solver never opens a face on a wall patch) and the wall distance (new_box has no
/// embedded wall: 1e30; the geometry's is the distance to the sides, positive everywhere, which
/// the solver only reads through its sign here); then 30 steps of a pressure-driven flow from
/// rest must give bitwise equal states. The grid (12 x 6 x 5) has a different count per axis, so
/// a face-layout mix-up between the two modules (x- for z-faces, side index order, the
/// `j + ny k` side layout) changes the patch arrays or the sizes and fails the comparison; a
/// wrong kind mapping or sign of dp fails the patch comparison.
#[test]
fn adapter_reproduces_new_box_channel() {
    let n = [12, 6, 5];
    let h = 0.25e-3;
    let dp = 0.02;
    let voxels = box_channel_device(n, h, 1).voxelise(h).unwrap();
    assert_eq!(voxels.dims, n);
    let from_voxels = FluidDomain::from_voxels(&voxels, &OpenBoundaries::pressure_drop(dp)).unwrap();

    let mut by_hand = FluidDomain::new_box(n, h, Vec3::zeros());
    let inlet = by_hand.add_patch(PatchBc::Pressure { pressure_pa: 0.0 });
    let outlet = by_hand.add_patch(PatchBc::Pressure { pressure_pa: -dp });
    by_hand.set_side(Side::XMin, inlet);
    by_hand.set_side(Side::XMax, outlet);

    let d = &from_voxels;
    assert_eq!(d.n_cells, by_hand.n_cells);
    assert_eq!(d.cell_size_m, by_hand.cell_size_m);
    assert_eq!(d.origin_m, by_hand.origin_m);
    assert_eq!(d.periodic, by_hand.periodic);
    assert_eq!(d.patches, by_hand.patches);
    assert_eq!(d.boundary_patch, by_hand.boundary_patch);
    // Fluid fractions: 1 everywhere, except that the geometry's tangent-plane fraction chamfers
    // the 8 cells where a box side meets two channel walls (the open ends' corners): its
    // central-difference gradient of max(d_box, d_body) there is (1, 1, 1)/2 and the cube is
    // cut at alpha = 5/6, giving 1 - (1/6)^3 / (6/27) = 0.97917 for a cell that is all fluid
    // (a geometry-module limitation, documented there as O(h^3) per CSG corner cell; the fluid
    // fraction does not enter the laminar solver, whose steps are compared below).
    let corner_fraction = 1.0 - (1.0f64 / 6.0).powi(3) / (6.0 / 27.0);
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                let c = d.cell_index(i, j, k);
                let corner = (i == 0 || i == n[0] - 1) && (j == 0 || j == n[1] - 1) && (k == 0 || k == n[2] - 1);
                let want = if corner { corner_fraction } else { by_hand.fluid_fraction_cell[c] };
                let got = d.fluid_fraction_cell[c];
                assert!((got - want).abs() < 1e-9, "fluid fraction {got} at ({i},{j},{k}), expected {want}");
            }
        }
    }
    for a in 0..3 {
        let dims = d.face_dims(a);
        assert_eq!(d.aperture(a).len(), by_hand.aperture(a).len());
        for (f, (x, y)) in d.aperture(a).iter().zip(by_hand.aperture(a)).enumerate() {
            let c = [f % dims[0], (f / dims[0]) % dims[1], f / (dims[0] * dims[1])];
            let on_wall_side = a != 0 && (c[a] == 0 || c[a] == n[a]);
            if on_wall_side {
                assert_eq!(*x, 0.0, "closed wall-side face {c:?} normal to axis {a}");
            } else {
                assert_eq!(x, y, "aperture of face {c:?} normal to axis {a}");
            }
        }
    }
    // Wall distance: the distance to the nearest side, at every cell centre.
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                let want = [j, n[1] - 1 - j, k, n[2] - 1 - k].iter().map(|m| (*m as f64 + 0.5) * h).fold(f64::INFINITY, f64::min);
                let got = d.wall_distance_cell_m[d.cell_index(i, j, k)];
                assert!((got - want).abs() < 1e-15, "wall distance {got} at ({i},{j},{k}), expected {want}");
            }
        }
    }

    let params = air(1e-10);
    let mut s1 = FluidSolver::new(&from_voxels).unwrap();
    let mut s2 = FluidSolver::new(&by_hand).unwrap();
    let mut u1 = FluidState::at_rest(&from_voxels);
    let mut u2 = FluidState::at_rest(&by_hand);
    for _ in 0..30 {
        s1.step(&mut u1, &params).unwrap();
        s2.step(&mut u2, &params).unwrap();
    }
    assert!(u1.u_face_x.iter().any(|u| *u > 0.0), "the pressure drop drives no flow");
    assert_eq!(u1, u2, "the voxelised channel steps differently from new_box");
    let q = s1.boundary_flux_m3_s(&u1, 2);
    println!("box channel: identical after 30 steps; outlet flux {q:.4e} m^3/s");
}

/// Law: an inlet or outlet patch that has no open face on the domain box (embedded in the
/// device's interior, as an STL device's inlets are) cannot be driven by the solver, which
/// prescribes pressure on box faces only: `from_voxels` rejects it, naming the patch, rather
/// than running the device with that inlet closed. Fails if the check is missing.
#[test]
fn embedded_inlet_patch_is_rejected() {
    let h = 0.25e-3;
    let voxels = box_channel_device([8, 4, 4], h, 0).voxelise(h).unwrap();
    let err = FluidDomain::from_voxels(&voxels, &OpenBoundaries::pressure_drop(1.0)).unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains("`inlet`") && msg.contains("no open face"), "{msg}");
}

// ----- laminar flow through the rig ------------------------------------------------------------

/// Steps a rig from rest under `dp` to `t_end_s` or `max_wall_s`, calling `each` after every step.
fn run_rig(
    voxels: &Voxels,
    dp: f64,
    params: &FluidParams,
    t_end_s: f64,
    max_wall_s: f64,
    each: &mut dyn FnMut(&FluidSolver, &FluidState, &StepInfo),
) -> (FluidSolver, FluidState, usize, f64) {
    let domain = FluidDomain::from_voxels(voxels, &OpenBoundaries::pressure_drop(dp)).unwrap();
    let mut solver = FluidSolver::new(&domain).unwrap();
    let mut state = FluidState::at_rest(&domain);
    let clock = Instant::now();
    let mut steps = 0;
    while state.time_s < t_end_s && clock.elapsed().as_secs_f64() < max_wall_s {
        let info = solver.step(&mut state, params).unwrap_or_else(|e| panic!("step {steps}: {e}"));
        steps += 1;
        each(&solver, &state, &info);
    }
    let wall = clock.elapsed().as_secs_f64();
    (solver, state, steps, wall)
}

/// Flow-rate change `|Q(T) - Q(t0)| / Q(T)` over `[t0, T]`, from a `(time, Q)` history.
fn change_since(history: &[(f64, f64)], t0: f64) -> f64 {
    let (_, q_end) = *history.last().expect("history");
    let q0 = history.iter().find(|(t, _)| *t >= t0).map(|p| p.1).unwrap_or(q_end);
    (q_end - q0).abs() / q_end.abs()
}

/// Laws, for laminar flow through the shortened rig (`short_rig`, 0.5 mm cells, 6-7 across an
/// inlet, 43k cells) started from rest under dp = 2 Pa (inlet Reynolds number ~ 100), over the
/// first 20 ms, in which the flow rate rises to ~3 L/min (measured with the chamber and inlets
/// 8 mm high and 3.3 mm wide: 2.58 L/min at 10 ms, 3.16 at 20 ms, 109 steps; 3.03 at 20 ms with
/// 3 mm wide inlets; with the former 6 mm heights 1.71 at 20 ms, and a 30 ms run peaked at 1.72
/// at 21 ms and fell to 1.42 at 30 ms as the swirl in the chamber spun up: the laminar steady
/// state is tens of ms away, beyond CI time):
/// - mass conservation: the air is incompressible, so what enters through the two inlets leaves
///   through the outlet at every step, `|Q_1 + Q_2 - Q_out| <= 1e-7 Q_out` (the projection
///   leaves a net cell outflow at the Poisson tolerance, 1e-10 relative; summed over the ~10^4
///   open cells it can add up to ~1e-8 of the flux; measured 1.8e-11);
/// - symmetry: the rig and its grid are invariant under the 180° rotation about the pipe axis,
///   which swaps inlet_1 and inlet_2, so the two inlets carry the same flow at every step,
///   `|Q_1 - Q_2| <= 1e-6 (Q_1 + Q_2)` (round-off, and the red-black sweep order, which is not
///   rotation-invariant, at the Poisson tolerance; measured 8.9e-16, 3e-5 before faces lying in
///   a wall plane were closed in `geometry::voxel`);
/// - stability: the run stays finite (the solver stops on any non-finite value), the flow rate
///   rises (Q at 20 ms above Q at 10 ms), and the largest face speed stays below
///   3 sqrt(2 dp / rho) = 5.6 m/s (measured 2.20 m/s: the swirl's free vortex and the static-
///   pressure inlets let the speed exceed sqrt(2 dp / rho), but a growing instability does not
///   stay below three times it).
/// Fails if the face-patch tags land on the wrong faces (one inlet or none would carry the flow,
/// or the split would be uneven), if a boundary aperture is lost or double-counted (in and out
/// would differ), or if the sides or the wall distance were mapped inconsistently.
#[test]
fn rig_laminar_flow_conserves_mass_and_splits_evenly() {
    let voxels = rig_voxels(short_rig(), 0.5);
    let ids = rig_patch_ids(&voxels);
    let dp = 2.0;
    let params = air(1e-10);
    let t_end = 20e-3;
    let mut worst_balance: f64 = 0.0;
    let mut worst_split: f64 = 0.0;
    let mut history: Vec<(f64, f64)> = Vec::new();
    let mut v_max: f64 = 0.0;
    let (_, _, steps, wall) = run_rig(&voxels, dp, &params, t_end, 120.0, &mut |solver, state, info| {
        let r = rates(solver, state, ids);
        let inflow = r.inlet_1 + r.inlet_2;
        if r.outlet.abs() > 0.0 {
            worst_balance = worst_balance.max((inflow - r.outlet).abs() / r.outlet.abs());
            worst_split = worst_split.max((r.inlet_1 - r.inlet_2).abs() / inflow.abs());
        }
        history.push((state.time_s, r.outlet));
        v_max = v_max.max(info.max_face_speed_m_s);
    });
    let (t_last, q_last) = *history.last().unwrap();
    let q_half = history.iter().find(|(t, _)| *t >= 0.5 * t_last).unwrap().1;
    let v_bound = 3.0 * (2.0 * dp / params.density_kg_m3).sqrt();
    println!(
        "short rig 0.5 mm, dp {dp} Pa: {steps} steps to t = {:.2} ms in {wall:.1} s; Q_out {:.4} L/min (at half time {:.4}), \
         max face speed {v_max:.3} m/s (bound {v_bound:.2}); worst |in - out|/out {worst_balance:.2e}, \
         worst |Q1 - Q2|/(Q1 + Q2) {worst_split:.2e}",
        t_last * 1e3,
        q_last * 6e4,
        q_half * 6e4
    );
    assert!(t_last >= 0.999 * t_end, "ran out of wall time at t = {t_last} s");
    assert!(q_last > q_half && q_half > 0.0, "flow rate not rising from rest: {q_half} then {q_last} m^3/s");
    assert!(worst_balance <= 1e-7, "inflow and outflow differ by {worst_balance:e} of the flow");
    assert!(worst_split <= 1e-6, "inlets split unevenly by {worst_split:e}");
    assert!(v_max < v_bound, "face speed {v_max} m/s above {v_bound} m/s");
}

// ----- measurement: device resistance at the paper's pressure drop -----------------------------

fn env_f64(key: &str, default: f64) -> f64 {
    std::env::var(key).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// The first data point of the device-resistance calibration (issue 3 item 6): the default rig
/// (or `RIG_SHORT=1`: the shortened one) from rest under dp = `RIG_DP_PA` (default 4530 Pa, the
/// paper's value at 60 L/min), laminar (`RIG_MODEL=sst` for k-omega SST), on a grid of
/// `RIG_CELL_MM` (default 0.75 mm: 2 cells across an inlet), to `RIG_T_END_MS` (default 20 ms)
/// or `RIG_WALL_S` of wall time (default 600 s). Prints the flow rate Q (L/min), the max face
/// speed, and R = sqrt(dp/kPa) / Q against the paper's 0.0355 kPa^0.5 min/L, with the flow-rate
/// change over the last fifth of the run as the convergence measure. Nothing is tuned: this
/// only measures.
///
/// Measured (2026-12-12, 2 cores shared at load 5-7, `nice -n 19`), laminar, default rig at
/// 0.75 mm (38 x 98 x 35 = 130,340 cells, 2 across an inlet; this grid is not symmetric under
/// the rig's 180° rotation, the box being rounded up at +x and +z), dp 4530 Pa from rest,
/// Poisson tolerance 1e-6, dt <= 0.5 h / sqrt(2 dp / rho) = 4.24e-6 s: 976 steps to 3.84 ms in
/// 840 s (1.5e5 cell-steps/s). Q_out (L/min) at 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 3.84 ms:
/// 54.0, 69.5, 12.7, 8.7, 26.2, 41.5, 40.2, 32.8 -- a large oscillation, NOT converged; the last
/// value gives R = 0.0649 kPa^0.5 min/L (+83% on the paper's 0.0355), which is no steady
/// resistance. v_max 129 m/s at 1 ms, 82.5 m/s at the end (Mach 0.24); inlet split uneven
/// (12.6 vs 27.5 L/min at 3.5 ms). k-omega SST (inlet k, omega of 5% intensity at
/// sqrt(2 dp / rho) and 0.15 mm length scale), same grid: 423 steps to 1.55 ms in 451 s; Q_out
/// 52.0, 67.3, 23.9 L/min at 0.5, 1.0, 1.5 ms (21.4 at the end), the same first swing as the
/// laminar run, NOT converged.
#[test]
#[ignore]
fn rig_resistance_at_paper_pressure_drop() {
    let cell_mm = env_f64("RIG_CELL_MM", 0.75);
    let dp = env_f64("RIG_DP_PA", 4530.0);
    let t_end = env_f64("RIG_T_END_MS", 20.0) * 1e-3;
    let max_wall = env_f64("RIG_WALL_S", 600.0);
    let sst = std::env::var("RIG_MODEL").map(|m| m == "sst").unwrap_or(false);
    let rig = if std::env::var("RIG_SHORT").is_ok() { short_rig() } else { TestRigConfig::default() };
    let clock = Instant::now();
    let voxels = rig_voxels(rig, cell_mm);
    let ids = rig_patch_ids(&voxels);
    let domain = FluidDomain::from_voxels(&voxels, &OpenBoundaries::pressure_drop(dp)).unwrap();
    let mut params = air(1e-6);
    // From rest the advective limit is infinite and dt would be the cap: bound it by the
    // Courant number at the inviscid speed sqrt(2 dp / rho), so the first steps do not impulse
    // the flow to absurd speeds (1 ms steps at 4.5 kPa gave 2e5 m/s on the first step).
    let u_ref = (2.0 * dp / params.density_kg_m3).sqrt();
    params.dt_max_s = params.cfl * cell_mm * 1e-3 / u_ref;
    let nu = params.kinematic_viscosity_m2_s();
    let mut solver = FluidSolver::new(&domain).unwrap();
    let mut state = FluidState::at_rest(&domain);
    // SST: inlet turbulence of 5% intensity at the inviscid inlet speed sqrt(2 dp / rho), length
    // scale 0.1 inlet width (the paper's Table 2 kind of estimate).
    let k0 = 1.5 * (0.05 * u_ref).powi(2);
    let omega0 = k0.sqrt() / (0.09f64.powf(0.25) * 0.1 * 1.5e-3);
    let mut model = sst.then(|| (dpisim::fluid::KOmegaSst::new(&domain, Default::default()).unwrap(), dpisim::fluid::TurbulenceState::uniform(&domain, k0, omega0)));
    let setup_s = clock.elapsed().as_secs_f64();
    println!(
        "rig {} at {cell_mm} mm: {:?} cells ({} total), {} model, dp {dp} Pa, setup {setup_s:.1} s, {} rayon threads",
        if std::env::var("RIG_SHORT").is_ok() { "short" } else { "default" },
        domain.n_cells,
        domain.n_cells_total(),
        if sst { "k-omega SST" } else { "laminar" },
        rayon::current_num_threads()
    );
    let mut history: Vec<(f64, f64)> = Vec::new();
    let mut steps = 0usize;
    let mut iterations = 0usize;
    let mut next_print = 0.0;
    let mut v_max = 0.0;
    let run = Instant::now();
    while state.time_s < t_end && run.elapsed().as_secs_f64() < max_wall {
        let info = solver.step(&mut state, &params).unwrap_or_else(|e| panic!("step {steps}: {e}"));
        if let Some((sst, turb)) = model.as_mut() {
            sst.update(&state, turb, info.dt_s, nu).unwrap();
            solver.set_eddy_viscosity(sst.eddy_viscosity()).unwrap();
        }
        steps += 1;
        iterations += info.pressure_iterations;
        v_max = info.max_face_speed_m_s;
        let r = rates(&solver, &state, ids);
        history.push((state.time_s, r.outlet));
        if state.time_s >= next_print {
            next_print += 0.5e-3;
            println!(
                "  t {:7.3} ms  step {steps:6}  dt {:.3e} s ({:?})  Q_out {:8.3} L/min  Q1 {:7.3}  Q2 {:7.3}  v_max {:7.2} m/s  p-its {:3}  wall {:6.1} s",
                state.time_s * 1e3,
                info.dt_s,
                info.dt_limit,
                r.outlet * 6e4,
                r.inlet_1 * 6e4,
                r.inlet_2 * 6e4,
                v_max,
                info.pressure_iterations,
                run.elapsed().as_secs_f64()
            );
        }
    }
    let wall = run.elapsed().as_secs_f64();
    let (t_last, q_last) = *history.last().unwrap();
    let q_lpm = q_last * 6e4;
    let r_dev = (dp / 1000.0).sqrt() / q_lpm;
    let drift = change_since(&history, 0.8 * t_last);
    let drift_ms = change_since(&history, t_last - 1e-3);
    println!(
        "RESULT rig {cell_mm} mm {} dp {dp} Pa: t {:.3} ms, {steps} steps ({:.1} pressure its/step), wall {wall:.0} s \
         ({:.2e} cell-steps/s); Q {q_lpm:.3} L/min, v_max {v_max:.2} m/s (Mach {:.3}), R {r_dev:.5} kPa^0.5 min/L \
         (paper 0.0355, {:+.1}%); Q change over the last fifth {drift:.2e}, over the last 1 ms {drift_ms:.2e}",
        if sst { "SST" } else { "laminar" },
        t_last * 1e3,
        iterations as f64 / steps as f64,
        domain.n_cells_total() as f64 * steps as f64 / wall,
        v_max / 343.0,
        (r_dev / 0.0355 - 1.0) * 100.0
    );
}
