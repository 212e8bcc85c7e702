//! The fluid-only scene through `dpisim run` (issue 3: the verified solver wired into the run),
//! on a shortened test rig (`cases`-style TOML written here: 8 mm pipe, 12 x 12 x 4 mm plenum,
//! 0.5 mm cells, 43,008 cells), laminar, a few dozen steps each; and one 8 kPa step with SST at 1 mm.
//!
//! Laws and contracts, each with its tolerance and how it fails:
//! - flow-rate driving imposes Q on the outlet faces: the measured outlet flux equals Q to 1e-9
//!   (round-off of a sum over 576 faces; fails if the outlet speed is not Q / A_out, e.g. an
//!   aperture missed in A_out), and what enters through the inlets leaves through the outlet to
//!   1e-6 of Q (the projection leaves a net outflow at the Poisson tolerance, 1e-6 relative);
//!   the pressure drop is positive (air is drawn from the ambient inlets);
//! - pressure driving: the measured pressure drop (area-averaged inlet minus outlet pressure)
//!   is the profile's to 1e-9 (the patches carry the prescribed values), the flow rate is
//!   positive, inflow = outflow to 1e-6;
//! - the output contract (DESIGN.md §6): the series.csv columns named in the issue, every value
//!   finite, summary.json with the fluid keys, the five section PNGs;
//! - the first step from rest is capped at `courant_max h / sqrt(2 dp / rho)` (Bernoulli speed
//!   of the drive), here ~70× below `fluid.dt_max_s = 1e-3`: the test fails if the cap is
//!   removed (the first step would then be 1e-3 s, and the speed after it absurd); the speed
//!   stays below 3 sqrt(2 dp / rho) (the same bound as `rig_flow`'s start-up test);
//! - a non-finite field stops the run naming the field, the cell with its (x, y, z) in mm and the
//!   time, before any row holding it is written; summary.json says `failed` with the error.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use dpisim::sim::Simulation;

const SHORT_RIG: &str = r#"
[case]
name = "short_rig_fluid"
end_time_s = 0.001

[geometry]
source = "test_rig"
cell_size_mm = 0.5

[geometry.rig]
pipe_outlet_y_mm = 14.0
plenum_width_mm = 12.0
plenum_depth_mm = 12.0
plenum_length_mm = 4.0
inlet_length_mm = 8.0

[fluid]
turbulence = "laminar"
dt_max_s = 2e-5

[carriers]
enabled = false

[fines]
enabled = false

[output]
interval_s = 0.00025
section_interval_s = 0.001
"#;

const FLOW_2LPM: [&str; 8] = [
    "--set",
    "drive.mode=flow",
    "--set",
    "drive.profile.kind=constant",
    "--set",
    "drive.profile.quantity=flow_rate",
    "--set",
    "drive.profile.value_lpm=2.0",
];

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("fluid_scene").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

/// Writes the short-rig case into `dir` and returns its path.
pub(crate) fn short_case(dir: &Path) -> PathBuf {
    let path = dir.join("short_rig.toml");
    std::fs::write(&path, SHORT_RIG).expect("case written");
    path
}

fn dpisim(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dpisim")).args(args).output().expect("the dpisim binary runs")
}

fn run_short(name: &str, extra: &[&str]) -> (PathBuf, Output) {
    let dir = scratch(name);
    let case = short_case(&dir);
    let out = dir.join("out");
    let mut args = vec!["run", case.to_str().unwrap(), "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    let o = dpisim(&args);
    (out, o)
}

/// series.csv as (header, rows).
fn series(dir: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let mut r = csv::Reader::from_path(dir.join("series.csv")).expect("series.csv");
    let header = r.headers().expect("header").iter().map(String::from).collect();
    let rows = r
        .records()
        .map(|rec| rec.expect("row").iter().map(|v| v.parse::<f64>().unwrap_or_else(|_| panic!("not a number: {v}"))).collect())
        .collect();
    (header, rows)
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).expect("summary.json")).expect("JSON")
}

fn column(header: &[String], name: &str) -> usize {
    header.iter().position(|h| h == name).unwrap_or_else(|| panic!("no column {name} in {header:?}"))
}

const FLUID_COLUMNS: [&str; 13] = [
    "pressure_drop_pa",
    "flow_rate_lpm",
    "inlet_flow_rate_lpm",
    "max_velocity_m_s",
    "mach_number",
    "fluid_courant",
    "fluid_dt_s",
    "y_plus_min",
    "y_plus_max",
    "turbulent_kinetic_energy_m2_s2",
    "steady_residual_per_s",
    "fluid_steps",
    "fluid_pressure_iterations_per_step",
];

#[test]
fn flow_driven_run_imposes_the_flow_rate_and_writes_the_contract_outputs() {
    let (out, o) = run_short("flow", &FLOW_2LPM);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (header, rows) = series(&out);
    for c in FLUID_COLUMNS {
        column(&header, c);
    }
    assert_eq!(rows.len(), 5, "rows at 0, 0.25, 0.5, 0.75, 1 ms");
    assert!(rows.iter().flatten().all(|v| v.is_finite()), "a non-finite value in series.csv");
    let (dp, q, q_in) = (column(&header, "pressure_drop_pa"), column(&header, "flow_rate_lpm"), column(&header, "inlet_flow_rate_lpm"));
    let rig = dpisim::geometry::TestRigConfig::default();
    let a_in_m2 = 2.0 * rig.inlet_width_mm * rig.inlet_height_mm * 1e-6;
    for row in &rows[1..] {
        assert!((row[q] - 2.0).abs() <= 1e-9 * 2.0, "outlet flow {} L/min, imposed 2", row[q]);
        assert!((row[q_in] - row[q]).abs() <= 1e-6 * 2.0, "inflow {} vs outflow {} L/min", row[q_in], row[q]);
        assert!(row[dp] > 0.0, "pressure drop {} Pa at t = {}", row[dp], row[0]);
        assert!(row[column(&header, "fluid_steps")] > 0.0);
        assert!(row[column(&header, "max_velocity_m_s")] > 2.0 / 6e4 / a_in_m2 * 0.5, "max speed below half the mean inlet speed");
    }
    let s = summary(&out);
    assert_eq!(s["status"], "completed");
    assert_eq!(s["fluid_drive_mode"], "flow");
    for key in ["final_pressure_drop_pa", "final_flow_rate_lpm", "final_max_velocity_m_s", "final_mach_number", "peak_mach_number",
        "fluid_cell_steps_per_second", "fluid_steps", "final_y_plus_max"] {
        assert!(s[key].as_f64().is_some_and(f64::is_finite), "summary {key} = {}", s[key]);
    }
    assert_eq!(s["mach_warning"], false);
    for field in ["speed", "axial", "tangential", "radial", "pressure"] {
        let png = out.join("sections").join(format!("t0001.0000ms_{field}.png"));
        assert!(png.is_file(), "{} missing", png.display());
    }
    println!("flow-driven short rig: dp {:.4} Pa at 2 L/min, {} fluid steps, {:.0} cell-steps/s",
        rows[4][dp], s["fluid_steps"], s["fluid_cell_steps_per_second"].as_f64().unwrap());
}

#[test]
fn pressure_driven_run_measures_the_imposed_drop_and_caps_the_first_step() {
    let dp_pa = 20.0;
    let (out, o) = run_short(
        "pressure",
        &[
            "--set",
            "drive.mode=pressure",
            "--set",
            "drive.profile.kind=constant",
            "--set",
            "drive.profile.quantity=pressure_drop",
            "--set",
            "drive.profile.value_kpa=0.02",
            "--set",
            "fluid.dt_max_s=1e-3",
            "--set",
            "output.section_interval_s=0",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (header, rows) = series(&out);
    assert!(rows.iter().flatten().all(|v| v.is_finite()));
    let (dp, q, q_in) = (column(&header, "pressure_drop_pa"), column(&header, "flow_rate_lpm"), column(&header, "inlet_flow_rate_lpm"));
    for row in &rows[1..] {
        assert!((row[dp] - dp_pa).abs() <= 1e-9 * dp_pa, "measured dp {} Pa, imposed {dp_pa}", row[dp]);
        assert!(row[q] > 0.0, "flow rate {} L/min", row[q]);
        assert!((row[q_in] - row[q]).abs() <= 1e-6 * row[q], "inflow {} vs outflow {}", row[q_in], row[q]);
    }
    let s = summary(&out);
    let u_ref = (2.0 * dp_pa / 1.16f64).sqrt();
    let cap = 0.5 * 0.5e-3 / u_ref;
    let first = s["fluid_first_dt_s"].as_f64().expect("first dt");
    assert_eq!(s["fluid_initial_perturbation_m_s"].as_f64(), Some(0.0), "the seed (none here) is reported");
    assert_eq!(s["fluid_limiter"].as_str(), Some("van_leer"), "the limiter is reported");
    assert_eq!(s["fluid_projection"].as_str(), Some("each_stage"), "the projection scheme is reported");
    assert!(first <= cap * (1.0 + 1e-12) && first >= 0.5 * cap, "first dt {first:e} s, cap {cap:e} s");
    let v = s["peak_max_velocity_m_s"].as_f64().unwrap();
    assert!(v < 3.0 * u_ref, "peak speed {v} m/s above 3 sqrt(2 dp / rho) = {}", 3.0 * u_ref);
    assert!(!out.join("sections").exists(), "section_interval_s = 0 writes no sections");
    println!("pressure-driven short rig: Q {:.4} L/min at {dp_pa} Pa; first dt {first:.3e} s (cap {cap:.3e}); peak speed {v:.3} m/s",
        rows.last().unwrap()[q]);
}

/// Loads the short-rig case with the flow drive, through the library.
fn loaded_short(dir: &Path) -> dpisim::case::LoadedCase {
    let overrides: Vec<String> = FLOW_2LPM.chunks(2).map(|p| p[1].to_string()).collect();
    dpisim::case::load(&short_case(dir), &overrides).expect("case loads")
}

#[test]
fn non_finite_field_stops_the_run_naming_field_cell_and_time() {
    let dir = scratch("nan");
    let loaded = loaded_short(&dir);
    // Mid-run: a NaN appearing in the velocity of an active face is caught by the next step.
    let mut sim = Simulation::new(&loaded.case, &loaded.base_dir).expect("simulation");
    sim.step(1e-4).expect("first steps");
    let scene = sim.fluid.as_mut().expect("a fluid scene");
    let f = (0..scene.state.u_face_x.len()).find(|f| scene.solver.is_active_face(0, *f) && scene.state.u_face_x[*f].abs() > 0.0).unwrap();
    scene.state.u_face_x[f] = f64::NAN;
    let mid_run = sim.step(1e-4).expect_err("NaN not caught").to_string();
    let err = &mid_run;
    for needle in ["non-finite u_face_x", "x = ", "y = ", "z = ", " mm", "t = 1.000000e-4 s"] {
        assert!(err.contains(needle), "'{needle}' not in: {err}");
    }
    // At the start of a run: nothing with the NaN is written; summary.json says failed.
    let out = dpisim::io::OutputDir::create(&dir.join("out")).unwrap();
    let mut sim = Simulation::new(&loaded.case, &loaded.base_dir).expect("simulation");
    let fluid = sim.fluid.as_mut().expect("a fluid scene");
    let c = (0..fluid.state.p_cell_pa.len()).find(|c| fluid.solver.domain().fluid_fraction_cell[*c] == 1.0).unwrap();
    fluid.state.p_cell_pa[c] = f64::INFINITY;
    let err = sim.run(&out).expect_err("inf not caught").to_string();
    assert!(err.contains("non-finite p_cell_pa") && err.contains("t = 0.000000e0 s"), "{err}");
    let series_text = std::fs::read_to_string(out.file("series.csv")).unwrap();
    assert_eq!(series_text.lines().count(), 1, "only the header: {series_text}");
    let s = summary(&out.path);
    assert_eq!(s["status"], "failed");
    assert!(s["error"].as_str().unwrap().contains("p_cell_pa"), "{}", s["error"]);
    let text = std::fs::read_to_string(out.file("summary.json")).unwrap();
    assert!(!text.contains("NaN"), "{text}");
    println!("mid-run: {mid_run}\nat the start: {err}");
}

/// Law: steady mode is the transient step as pseudo-time, with a looser pressure solve
/// (`fluid.steady_pressure_tolerance` = 1e-3 against 1e-10 here) and a stop on the residual; its
/// converged state must be the transient run's long-time limit. On a viscous short rig (air
/// viscosity x 100, 1 mm cells, 2 mm wide inlets, 2 L/min: inlet Reynolds number ~0.2, a flow
/// that settles in a few ms) the steady pressure drop at a residual of 0.01 /s matches the
/// transient one at 20 ms (whose last 2 ms change it by 2.4e-10) to 1e-6 (measured 1.7e-8 with
/// the default 6 mm inlet height, 2.2e-8 with the former 4 mm; at the default residual of 1 /s,
/// 6.8e-6 with 4 mm). Fails if the loose pressure solve biased the converged state (an
/// unprojected remnant accumulating in p), if the held drive differed from the transient's, or
/// if the criterion stopped before the flow settled. A steady run that cannot converge by
/// `case.end_time_s` fails naming its residual, its rows kept.
#[test]
fn steady_mode_converges_to_the_transient_limit() {
    let viscous = [
        "--set", "geometry.cell_size_mm=1.0", "--set", "geometry.rig.inlet_width_mm=2.0",
        "--set", "fluid.viscosity_pa_s=1.827e-3", "--set", "fluid.dt_max_s=1e-3",
        "--set", "output.interval_s=0.002", "--set", "output.section_interval_s=0",
    ];
    let with = |extra: &[&'static str]| -> Vec<&'static str> { FLOW_2LPM.iter().chain(&viscous).chain(extra).copied().collect() };
    let (steady, o) = run_short("steady", &with(&["--set", "fluid.fidelity=steady", "--set", "fluid.steady_tolerance_per_s=0.01",
        "--set", "case.end_time_s=0.2"]));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (transient, o) = run_short("transient", &with(&["--set", "fluid.pressure_tolerance=1e-10", "--set", "case.end_time_s=0.02"]));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = summary(&steady);
    assert_eq!(s["steady_converged"], true);
    let dp_steady = s["steady_pressure_drop_pa"].as_f64().unwrap();
    let dp_transient = summary(&transient)["final_pressure_drop_pa"].as_f64().unwrap();
    let rel = (dp_steady / dp_transient - 1.0).abs();
    println!("steady dp {dp_steady:.9} Pa ({} steps, pseudo-time {} s) vs transient {dp_transient:.9} Pa ({} steps): {rel:.2e}",
        s["fluid_steps"], s["steady_pseudo_time_s"], summary(&transient)["fluid_steps"]);
    assert!(rel <= 1e-6, "steady {dp_steady} vs transient {dp_transient} Pa: {rel:e}");

    // The window criterion: with the residual out of reach (1e-12 /s), the run stops once the
    // pressure drop has stayed within 1e-5 (relative spread) over 4 ms, and reports the window's
    // mean; the drop of this flow settles monotonically, so the mean lies within 1e-5 of the
    // transient limit (fails if the criterion fired before the window was full or on a
    // still-moving drop, or if the reported value were not the window's).
    let (window, o) = run_short("steady_window", &with(&["--set", "fluid.fidelity=steady", "--set", "fluid.steady_tolerance_per_s=1e-12",
        "--set", "fluid.steady_pressure_drop_window_s=0.004", "--set", "fluid.steady_pressure_drop_tolerance=1e-5",
        "--set", "case.end_time_s=0.2"]));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let w = summary(&window);
    assert_eq!(w["steady_converged_by"], "pressure_drop_window", "{w}");
    let (lo, hi) = (w["steady_pressure_drop_window_min_pa"].as_f64().unwrap(), w["steady_pressure_drop_window_max_pa"].as_f64().unwrap());
    let dp_window = w["steady_pressure_drop_pa"].as_f64().unwrap();
    assert!(hi - lo <= 1e-5 * dp_window && (lo..=hi).contains(&dp_window), "window [{lo}, {hi}], mean {dp_window}");
    assert!(w["steady_pseudo_time_s"].as_f64().unwrap() >= 0.004, "stopped before the window was full");
    let rel_w = (dp_window / dp_transient - 1.0).abs();
    println!("window criterion: dp {dp_window:.9} Pa at pseudo-time {} s ({} steps): {rel_w:.2e} from the transient limit",
        w["steady_pseudo_time_s"], w["fluid_steps"]);
    assert!(rel_w <= 1e-5, "window mean {dp_window} vs transient {dp_transient} Pa: {rel_w:e}");

    let (failed, o) = run_short("not_steady", &with(&["--set", "fluid.fidelity=steady", "--set", "case.end_time_s=0.001",
        "--set", "output.interval_s=0.0005"]));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("no steady state by pseudo-time") && err.contains("residual"), "{err}");
    let (_, rows) = series(&failed);
    assert_eq!(rows.len(), 3, "the rows at 0, 0.5 and 1 ms are kept");
    assert_eq!(summary(&failed)["status"], "failed");
}

/// Law (stability, issue 3): a sudden pressure drop of 8 kPa (a step from rest at t = 0, the
/// pressure-driven mode) on the short rig with k-omega SST, 1 mm cells (the default 3 mm
/// inlets, 3 cells across), stays finite and physical for 2 ms (about 600 adaptive steps):
/// the run succeeds (a non-finite field would stop it), every series value is finite, the
/// measured drop is the imposed one to 1e-9, inflow equals outflow to 1e-6 of the Bernoulli
/// flow rate below (the Poisson tolerance, 1e-6, is relative to the flux scale, not to Q, which
/// passes through zero here; measured 2.5e-8 L/min at Q = -3.8), the flow rate never exceeds
/// the Bernoulli bound `A_in sqrt(2 dp / rho)` in magnitude (all of the drop turned into inlet
/// speed; `A_in` from the rig's default dimensions), and the peak speed stays below
/// 3 sqrt(2 dp / rho) = 351 m/s (the start-up bound of the other tests). On this short rig
/// (14 mm pipe, 4 mm plenum) the swirl throttles the flow in a bounded relaxation oscillation
/// (measured: Q 195 L/min at 0.3 ms, -30 at 1.2 ms, 161 at 1.7 ms; bound 254; peak speed
/// 154 m/s): the core of the spun-up vortex falls below the outlet pressure and draws air back
/// until the swirl decays, so Q is not asserted positive; on the full rig the same step settles
/// (VALIDATION.md).
/// Fails if the step from rest blows up (the first-step cap or the limiter failing) or the
/// turbulence model produces a non-finite or runaway eddy viscosity.
#[test]
fn sudden_8_kpa_step_with_sst_stays_finite_and_below_the_bernoulli_bounds() {
    let (dp_pa, rho) = (8000.0, 1.16f64);
    let (out, o) = run_short(
        "step_8kpa",
        &[
            "--set", "drive.mode=pressure", "--set", "drive.profile.kind=constant",
            "--set", "drive.profile.quantity=pressure_drop", "--set", "drive.profile.value_kpa=8.0",
            "--set", "geometry.cell_size_mm=1.0", "--set", "fluid.turbulence=k_omega_sst",
            "--set", "case.end_time_s=0.002", "--set", "output.interval_s=0.0001", "--set", "output.section_interval_s=0",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (header, rows) = series(&out);
    assert!(rows.iter().flatten().all(|v| v.is_finite()), "a non-finite value in series.csv");
    let (dp, q, q_in, vmax) =
        (column(&header, "pressure_drop_pa"), column(&header, "flow_rate_lpm"), column(&header, "inlet_flow_rate_lpm"), column(&header, "max_velocity_m_s"));
    let rig = dpisim::geometry::TestRigConfig::default();
    let a_in = 2.0 * rig.inlet_width_mm * rig.inlet_height_mm * 1e-6;
    let u_bernoulli = (2.0 * dp_pa / rho).sqrt();
    let q_bound_lpm = a_in * u_bernoulli * 6e4;
    for row in &rows[1..] {
        assert!((row[dp] - dp_pa).abs() <= 1e-9 * dp_pa, "measured dp {} Pa, imposed {dp_pa}", row[dp]);
        assert!(row[q].abs() < q_bound_lpm, "flow rate {} L/min beyond the Bernoulli bound {q_bound_lpm}", row[q]);
        assert!((row[q_in] - row[q]).abs() <= 1e-6 * q_bound_lpm, "inflow {} vs outflow {} L/min", row[q_in], row[q]);
        assert!(row[vmax] < 3.0 * u_bernoulli, "max speed {} m/s above 3 sqrt(2 dp / rho) = {}", row[vmax], 3.0 * u_bernoulli);
    }
    let s = summary(&out);
    assert_eq!(s["status"], "completed", "{s}");
    let last = rows.last().unwrap();
    println!("8 kPa step, short rig, SST, 1 mm: Q {:.2} L/min at 2 ms (bound {q_bound_lpm:.1}), peak speed {:.1} m/s, {} steps",
        last[q], s["peak_max_velocity_m_s"], s["fluid_steps"]);
}
