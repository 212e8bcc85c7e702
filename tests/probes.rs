//! Fluid probes (`output.probes_mm`: `probes.csv`, `probe_spectra.csv`) and the VTK sections
//! (`sections/t<ms>ms_plane_<x|y|z>.vtk`) of the fluid-only scene (issue 3, item 5).
//!
//! Laws and contracts, each with its tolerance and how it fails:
//! - the amplitude spectrum (linear resampling of adaptive-dt samples at the median step, mean
//!   removed, Hann window with its coherent gain 1/2 divided out) of `c + A sin(2 pi f t)`
//!   sampled at steps varying by ±30 % peaks at f with amplitude A within 1 % when f sits on a
//!   bin (the Hann correction is exact there; linear resampling at 100 samples a period costs
//!   ~3e-4), and within one bin at a frequency half-way between two bins, where the Hann window
//!   reads between 0.85 A (scalloping, -1.42 dB) and A. Fails if the window correction or the
//!   one-sided factor 2 is wrong (a factor 2 or 4), if the frequency axis used the mean instead
//!   of the resampling step, or if the mean leaked into the peak;
//! - a probe records after every fluid step (rows = `fluid_steps`), and its value is the
//!   solver's velocity at that point: at a cell centre the cell-centre velocity
//!   (`FluidSolver::cell_velocity_m_s`), at an x-face centre `u_x` the face value and `u_y`, `u_z`
//!   the mean of the two neighbouring cell centres; to 1e-9 of the speed scale (the probe is
//!   given in mm: mm -> m moves it by ~1e-16 m, which the trilinear weights see as round-off);
//! - a probe outside the domain box or in a wall fails `dpisim check` and `dpisim run` with
//!   the key `output.probes_mm[i]` named; without probes neither file is written;
//! - a failed run (a steady run that does not converge) keeps its probe rows and writes their
//!   spectra (exact counts);
//! - the VTK section files parse (a small reader below for the legacy ASCII format), lie where
//!   the grid lies (origin and spacing in metres), mark every wall cell with `fluid = 0`, and
//!   hold the solver's final state: pressure and the velocity vector bit for bit (written in
//!   shortest round-trip form), the speed and the axial, tangential and radial components to
//!   1e-12 of the speed scale (recomputed here about the rig's pipe axis x = z = 0).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use dpisim::sim::fluid_probes::amplitude_spectrum;
use dpisim::sim::{FluidScene, Simulation};

use crate::fluid_scene::short_case;

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("probes").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

/// Deterministic steps varying by ±30 % around `dt0`.
fn irregular_times(n: usize, dt0: f64) -> Vec<f64> {
    let mut t = vec![0.0];
    for i in 1..n {
        t.push(t[i - 1] + dt0 * (1.0 + 0.3 * (0.7 * i as f64).sin()));
    }
    t
}

#[test]
fn spectrum_recovers_frequency_and_amplitude_of_a_sine_at_non_uniform_steps() {
    let times = irregular_times(4000, 1e-6);
    // The bin grid depends on the times only.
    let grid = amplitude_spectrum(&times, &vec![0.0; times.len()]).expect("spectrum");
    let df = grid.frequency_hz[1];
    let (amplitude, offset) = (2.5, 7.0);
    let sine = |f: f64| -> Vec<f64> { times.iter().map(|t| offset + amplitude * (2.0 * std::f64::consts::PI * f * t).sin()).collect() };

    let on_bin = 40.0 * df;
    let s = amplitude_spectrum(&times, &sine(on_bin)).expect("spectrum");
    let (f, a) = s.dominant().expect("a peak");
    println!("on bin: f {on_bin:.1} Hz, found {f:.1} Hz, amplitude {a:.5} (A = {amplitude}); bin {df:.2} Hz, dt {:.4e} s, N {}", s.dt_s, s.samples);
    assert!((f - on_bin).abs() <= 1e-9 * on_bin, "peak at {f} Hz, sine at {on_bin} Hz");
    assert!((a / amplitude - 1.0).abs() <= 0.01, "amplitude {a}, sine {amplitude}");
    assert!(s.amplitude[0] <= 1e-3 * amplitude, "the mean {offset} leaked into 0 Hz: {}", s.amplitude[0]);

    // A start-up drift 20 times the sine's amplitude is removed with the trend: the peak stays on
    // its bin at the same 1 % (with the mean alone removed, the ramp's leakage, about
    // drift / (pi k) at bin k, would be the largest amplitude, at bin 1).
    let t_end = times[times.len() - 1];
    let drifting: Vec<f64> = sine(on_bin).iter().zip(&times).map(|(v, t)| v + 20.0 * amplitude * t / t_end).collect();
    let s = amplitude_spectrum(&times, &drifting).expect("spectrum");
    let (f, a) = s.dominant().expect("a peak");
    println!("on bin with a drift: found {f:.1} Hz, amplitude {a:.5}");
    assert!((f - on_bin).abs() <= 1e-9 * on_bin && (a / amplitude - 1.0).abs() <= 0.01, "peak {a} at {f} Hz with the drift");

    let between = 40.5 * df;
    let s = amplitude_spectrum(&times, &sine(between)).expect("spectrum");
    let (f, a) = s.dominant().expect("a peak");
    println!("between bins: f {between:.1} Hz, found {f:.1} Hz, amplitude {a:.5}");
    assert!((f - between).abs() <= df, "peak at {f} Hz, sine at {between} Hz, bin {df} Hz");
    assert!(a >= 0.84 * amplitude && a <= amplitude * 1.01, "amplitude {a} outside the Hann scalloping range of {amplitude}");
}

fn dpisim(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_dpisim")).args(args).output().expect("the dpisim binary runs")
}

/// The short rig of `fluid_scene`, flow-driven at 2 L/min, with `extra` overrides.
fn short_rig(dir: &Path, extra: &[String]) -> dpisim::case::LoadedCase {
    let mut overrides: Vec<String> =
        ["drive.mode=flow", "drive.profile.kind=constant", "drive.profile.quantity=flow_rate", "drive.profile.value_lpm=2.0"]
            .map(String::from)
            .to_vec();
    overrides.extend_from_slice(extra);
    dpisim::case::load(&short_case(dir), &overrides).expect("case loads")
}

fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let mut r = csv::Reader::from_path(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let header = r.headers().expect("header").iter().map(String::from).collect();
    let rows = r.records().map(|rec| rec.expect("row").iter().map(|v| v.parse::<f64>().expect("a number")).collect()).collect();
    (header, rows)
}

#[test]
fn probe_records_every_step_the_solver_velocity_at_its_point() {
    let dir = scratch("run");
    // Where the points go: a cell centre and an x-face centre in the pipe, near its axis.
    let plain = short_rig(&dir, &[]);
    let sim = Simulation::new(&plain.case, &plain.base_dir).expect("simulation");
    let scene = sim.fluid.as_ref().expect("a fluid scene");
    let d = scene.solver.domain();
    let h = d.cell_size_m;
    let cell = |x: f64, y: f64, z: f64| [0, 1, 2].map(|a| (([x, y, z][a] - d.origin_m[a]) / h).floor() as usize);
    let c = cell(0.6e-3, 10.2e-3, 0.3e-3);
    let centre = d.cell_centre_m(c[0], c[1], c[2]);
    let face = d.face_centre_m(0, c);
    let mm = |p: dpisim::Vec3| format!("[{:?}, {:?}, {:?}]", p.x * 1e3, p.y * 1e3, p.z * 1e3);
    let probes = format!("output.probes_mm=[{}, {}]", mm(centre), mm(face));
    let loaded = short_rig(&dir, &[probes]);


    let out = dpisim::io::OutputDir::create(&dir.join("out")).unwrap();
    let mut sim = Simulation::new(&loaded.case, &loaded.base_dir).expect("simulation");
    let summary = sim.run(&out).expect("run");
    let fluid = sim.fluid.as_ref().expect("a fluid scene");
    let (header, rows) = read_csv(&out.file("probes.csv"));
    let mut expected = vec!["time_s".to_string()];
    for i in 0..2 {
        expected.extend(["u_x", "u_y", "u_z", "speed"].map(|q| format!("probe{i}_{q}_m_s")));
    }
    assert_eq!(header, expected);
    assert_eq!(rows.len() as u64, fluid.steps, "one row per fluid step");
    assert!(rows.windows(2).all(|w| w[1][0] > w[0][0]), "times increase");
    let last = rows.last().unwrap();
    // The run snaps the clock onto the output time after the last step (round-off).
    assert!((last[0] - fluid.state.time_s).abs() <= 1e-12 * fluid.state.time_s, "last sample at {} s", last[0]);

    let s = &fluid.state;
    let u_centre = fluid.solver.cell_velocity_m_s(s, c);
    let below = fluid.solver.cell_velocity_m_s(s, [c[0] - 1, c[1], c[2]]);
    let dims = d.face_dims(0);
    let u_face = dpisim::Vec3::new(
        s.u_face_x[c[0] + dims[0] * (c[1] + dims[1] * c[2])],
        0.5 * (u_centre.y + below.y),
        0.5 * (u_centre.z + below.z),
    );
    let scale = u_centre.norm().max(u_face.norm());
    assert!(scale > 0.1, "the flow reached the probes: {scale} m/s");
    for (p, want) in [(0, u_centre), (1, u_face)] {
        let got = dpisim::Vec3::new(last[1 + 4 * p], last[2 + 4 * p], last[3 + 4 * p]);
        println!("probe{p}: recorded {got:?}, solver {want:?} m/s");
        assert!((got - want).norm() <= 1e-9 * scale, "probe{p}: {got:?} vs {want:?}");
        assert!((last[4 + 4 * p] - got.norm()).abs() <= 1e-12 * scale);
    }

    // The spectra: one row per bin of the resampled series, the summary's dominant frequency.
    let (header, spectra) = read_csv(&out.file("probe_spectra.csv"));
    assert_eq!(header[0], "frequency_hz");
    assert_eq!(header.len(), 1 + 8);
    let dt = summary.get("probe_spectrum_dt_s").and_then(|v| v.as_f64()).expect("probe_spectrum_dt_s");
    let n = spectra.len();
    assert!(n >= rows.len() / 4, "{n} bins from {} samples", rows.len());
    let df = spectra[1][0];
    let probe0 = &summary.get("probes").expect("probes")[0];
    let f = probe0["dominant_frequency_hz"].as_f64().expect("a dominant frequency");
    let peak = spectra.iter().skip(1).map(|r| r[4]).fold(0.0, f64::max);
    assert!(spectra.iter().any(|r| r[0] == f && r[4] == peak), "dominant {f} Hz is the speed's largest bin");
    assert!((probe0["shortest_characteristic_time_s"].as_f64().unwrap() * f - 1.0).abs() < 1e-12);
    println!("spectrum: dt {dt:.3e} s, {n} bins of {df:.1} Hz; probe0 dominant {f:.1} Hz at {:.4e} m/s", peak);

    check_vtk_sections(&out.path.join("sections"), fluid);

    // Without probes neither file is written.
    let dir = scratch("none");
    let plain = short_rig(&dir, &["case.end_time_s=0.00025".into(), "output.section_interval_s=0".into()]);
    let out = dpisim::io::OutputDir::create(&dir.join("out")).unwrap();
    Simulation::new(&plain.case, &plain.base_dir).expect("simulation").run(&out).expect("run");
    assert!(!out.file("probes.csv").exists() && !out.file("probe_spectra.csv").exists());
    assert!(out.file("series.csv").exists());
}

#[test]
fn probe_outside_the_box_or_in_a_wall_is_refused_naming_the_key() {
    let dir = scratch("bad");
    let case = short_case(&dir);
    let case = case.to_str().unwrap();
    // [0] far above the plenum, [1] in the pipe wall (pipe radius <= 4 mm at y = 10 mm), [2] fine.
    let set = "output.probes_mm=[[0.0, 500.0, 0.0], [5.0, 10.0, 0.0], [0.0, 10.0, 0.0]]";
    let o = dpisim(&["check", case, "--set", set]);
    let err = String::from_utf8_lossy(&o.stderr);
    println!("{err}");
    assert!(!o.status.success());
    assert!(err.contains("output.probes_mm[0]") && err.contains("outside"), "{err}");
    assert!(err.contains("output.probes_mm[1]") && err.contains("in a wall"), "{err}");
    assert!(!err.contains("output.probes_mm[2]"), "{err}");
    let o = dpisim(&["run", case, "--out", dir.join("out").to_str().unwrap(), "--set", set]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("output.probes_mm[1]"), "{err}");
    let o = dpisim(&["check", case, "--set", "output.probes_mm=[[0.0, nan, 0.0]]"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("output.probes_mm[0]") && err.contains("finite"), "{err}");
}

/// A legacy ASCII VTK STRUCTURED_POINTS file with cell data: dimensions, origin, spacing, and
/// each array by name (vectors flattened).
struct Vtk {
    dims: [usize; 3],
    origin: [f64; 3],
    spacing: [f64; 3],
    arrays: HashMap<String, Vec<f64>>,
}

fn read_vtk(path: &Path) -> Vtk {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    assert!(lines.next().unwrap().starts_with("# vtk DataFile Version"), "{}", path.display());
    lines.next();
    assert_eq!(lines.next(), Some("ASCII"));
    assert_eq!(lines.next(), Some("DATASET STRUCTURED_POINTS"));
    let triple = |line: Option<&str>, key: &str| -> [f64; 3] {
        let line = line.unwrap_or_default();
        let mut w = line.split_whitespace();
        assert_eq!(w.next(), Some(key), "{line}");
        [0, 1, 2].map(|_| w.next().expect("three values").parse().expect("a number"))
    };
    let dims = triple(lines.next(), "DIMENSIONS").map(|v| v as usize);
    let origin = triple(lines.next(), "ORIGIN");
    let spacing = triple(lines.next(), "SPACING");
    let cells_line = lines.next().unwrap();
    let cells: usize = cells_line.strip_prefix("CELL_DATA ").expect("CELL_DATA").parse().unwrap();
    assert_eq!(cells, (dims[0] - 1) * (dims[1] - 1) * (dims[2] - 1));
    let mut arrays = HashMap::new();
    while let Some(line) = lines.next() {
        let w: Vec<&str> = line.split_whitespace().collect();
        let (name, width) = match w[0] {
            "SCALARS" => {
                assert_eq!(lines.next(), Some("LOOKUP_TABLE default"));
                (w[1], 1)
            }
            "VECTORS" => (w[1], 3),
            other => panic!("unexpected '{other}' in {}", path.display()),
        };
        let mut values = Vec::with_capacity(cells * width);
        for _ in 0..cells {
            let line = lines.next().expect("a value line");
            values.extend(line.split_whitespace().map(|v| v.parse::<f64>().expect("a number")));
        }
        assert_eq!(values.len(), cells * width, "{name}");
        arrays.insert(name.to_string(), values);
    }
    Vtk { dims, origin, spacing, arrays }
}

fn check_vtk_sections(folder: &Path, fluid: &FluidScene) {
    let d = fluid.solver.domain();
    let h = d.cell_size_m;
    let s = &fluid.state;
    for (axis, name) in ["x", "y", "z"].iter().enumerate() {
        let path = folder.join(format!("t{:09.4}ms_plane_{name}.vtk", s.time_s * 1e3));
        let vtk = read_vtk(&path);
        assert_eq!(vtk.spacing, [h; 3], "{name}: spacing in metres");
        let mut n = d.n_cells;
        n[axis] = 1;
        assert_eq!(vtk.dims, [n[0] + 1, n[1] + 1, n[2] + 1], "{name}: a slab one cell thick over the grid");
        let cut = ((vtk.origin[axis] - d.origin_m[axis]) / h).round() as usize;
        for a in 0..3 {
            let want = d.origin_m[a] + if a == axis { cut as f64 * h } else { 0.0 };
            assert!((vtk.origin[a] - want).abs() <= 1e-12, "{name}: origin {:?}", vtk.origin);
        }
        let (mut walls, mut max_err) = (0, 0.0f64);
        let mut scale = 0.0f64;
        let mut m = 0;
        for k in 0..n[2] {
            for j in 0..n[1] {
                for i in 0..n[0] {
                    let mut c = [i, j, k];
                    c[axis] = cut;
                    let ci = d.cell_index(c[0], c[1], c[2]);
                    let is_fluid = d.fluid_fraction_cell[ci] > 0.0 && d.wall_distance_cell_m[ci] > 0.0;
                    let a = &vtk.arrays;
                    assert_eq!(a["fluid"][m], if is_fluid { 1.0 } else { 0.0 }, "{name}: mask at {c:?}");
                    if is_fluid {
                        let u = fluid.solver.cell_velocity_m_s(s, c);
                        assert_eq!(a["pressure_pa"][m], s.p_cell_pa[ci], "{name}: pressure at {c:?}");
                        assert_eq!(&a["velocity_m_s"][3 * m..3 * m + 3], &[u.x, u.y, u.z], "{name}: velocity at {c:?}");
                        let x = d.cell_centre_m(c[0], c[1], c[2]);
                        let r = x.x.hypot(x.z);
                        let (tangential, radial) = if r > 0.0 { ((x.z * u.x - x.x * u.z) / r, (x.x * u.x + x.z * u.z) / r) } else { (0.0, 0.0) };
                        for (field, want) in [("speed_m_s", u.norm()), ("axial_m_s", u.y), ("tangential_m_s", tangential), ("radial_m_s", radial)] {
                            max_err = max_err.max((a[field][m] - want).abs());
                        }
                        scale = scale.max(u.norm());
                    } else {
                        walls += 1;
                        assert_eq!(a["pressure_pa"][m], 0.0);
                    }
                    m += 1;
                }
            }
        }
        println!("{}: {m} cells, {walls} in walls, largest velocity-field difference {max_err:.2e} m/s (speed scale {scale:.3})", path.display());
        assert!(walls > 0 && walls < m, "{name}: walls and fluid in the plane");
        assert!(max_err <= 1e-12 * scale, "{name}: {max_err} m/s");
    }
}

/// Contract: a run that fails keeps what its probes recorded. A steady run that cannot converge
/// by its end time fails there (after its last row, `fluid_scene`'s `not_steady` case); through
/// `dpisim run` it still leaves one probes.csv row per fluid step and the spectra of them, and
/// summary.json (`failed`) still reports the probe. Fails if the probe files were written only
/// on success.
#[test]
fn failed_run_keeps_the_probe_rows_and_writes_their_spectra() {
    let dir = scratch("failed");
    let case = short_case(&dir);
    let out = dir.join("out");
    let sets = [
        "drive.mode=flow", "drive.profile.kind=constant", "drive.profile.quantity=flow_rate", "drive.profile.value_lpm=2.0",
        "fluid.fidelity=steady", "case.end_time_s=0.0005", "output.section_interval_s=0", "output.probes_mm=[[0.5, 10.0, 0.5]]",
    ];
    let mut args = vec!["run", case.to_str().unwrap(), "--out", out.to_str().unwrap()];
    for s in &sets {
        args.extend(["--set", s]);
    }
    let o = dpisim(&args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("no steady state"), "{err}");
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["status"], "failed");
    let steps = summary["fluid_steps"].as_u64().unwrap();
    let (_, rows) = read_csv(&out.join("probes.csv"));
    assert!(steps > 4 && rows.len() as u64 == steps, "{} rows, {steps} steps", rows.len());
    let (_, spectra) = read_csv(&out.join("probe_spectra.csv"));
    assert!(!spectra.is_empty(), "no spectrum of the {steps} samples");
    assert!(summary["probes"][0]["dominant_frequency_hz"].as_f64().is_some_and(|f| f > 0.0), "{}", summary["probes"]);
    println!("failed steady run: {steps} steps, {} probe rows, {} spectrum bins", rows.len(), spectra.len());
}
