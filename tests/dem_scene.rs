//! DEM-only scenes through the real `dpisim` binary (issue 5 item 7): the cup filling, the bed
//! file round trip, the time-step refusal at check time, the stability stop, the device walls.
//!
//! Laws and contracts, each with its tolerance:
//! - the filled cup holds the 10 mg dose (mass >= 10 mg and short of it without the last, i.e.
//!   within one particle), every carrier inside the cup (to 1 % of a diameter: the wall overlap
//!   bound), the largest overlap below 1 % of the diameter (the issue's bound; the static Hertz
//!   overlap under a ~1.3 mm bed is ~0.06 %), and a core solid fraction in (0.45, 0.64): above
//!   random close packing means overlaps or escapes, far below random loose packing means an
//!   unsettled bed. The bed is only ~5 diameters deep and walled, so the exact value is compared
//!   with LIGGGHTS on the same cup (cases/peers/liggghts), not asserted here;
//! - a run from the saved `bed.csv` is the same run: the bed it hands over and the final
//!   particles are bitwise equal (the CSV holds shortest round-trip numbers);
//! - a DEM step above 0.2 × the Rayleigh time is refused by `dpisim check`, naming the Rayleigh
//!   time computed here independently (3 significant digits, as printed), and one just below it
//!   is accepted;
//! - the coupled paper case schedules every stage in step order, none missing (it runs now:
//!   tests/coupled.rs);
//! - a carrier above `abort_speed_m_s` stops the run with its id, position and time, exit code
//!   non-zero, the series rows and summary written so far kept;
//! - a sphere dropped on the cup floor hits at sqrt(2 g h) (1e-3) and the next two impacts are
//!   each e times the previous one (1 %), with the default force clipped at zero (its damping
//!   corrected so that the realised restitution is the input; with LIGGGHTS' damping the ratio
//!   was 0.55 for e = 0.5) and with the attraction allowed, at dt = 2e-7 s (~t_c/200; at the case's default dt = 0.2 T_R, ~15 steps per
//!   contact, the ratio is 2 % low). Gravity acting during the ~50 us contact lowers the ratio by
//!   ~g t_c / v: 0.2 % and 0.4 % on the first two bounces, more on the slower later ones (not
//!   asserted); the same drop onto the floor of a device loaded from STL (a closed box)
//!   rebounds at that STL wall's restitution (0.7), with the same tolerances;
//! - the end state is bitwise the same with 1 and 2 threads (the DEM's fixed chunking and serial
//!   force sums; the wall grid is sampled in parallel into fixed slots);
//! - a bed file with a bad value is refused naming its line and column; a missing one at check;
//! - the device walls' distance and normal match the cup's analytic geometry (exact: 1e-9 m,
//!   sampled on the 25 um grid: 1e-7 m, the trilinear error h²/(8 ρ) = 4e-8 m on the 2 mm
//!   radius; normals to 1e-6 exact, 1.5e-2 sampled: the gradient of a trilinear interpolant errs
//!   by ~h/ρ = 1.25e-2 on a curved wall).
//!
//! To keep the filling fast (it runs once, shared by two tests) the dose is inserted in the
//! lower 4.5 mm above the cup floor (instead of the 8 mm up to the chamber top) and settled to a
//! kinetic energy of 1e-3 × Σ m g d (instead of 1e-4); the run then holds the bed for 2 ms.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

fn dpisim(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dpisim")).args(args).output().expect("the dpisim binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn case(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("cases").join(name).display().to_string()
}

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("dem_scene").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

fn summary(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary.json is JSON")
}

const FAST_FILL: [&str; 8] = [
    "--set",
    "carriers.insertion.cup_fill_height_mm=4.5",
    "--set",
    "carriers.settle.relative_kinetic_energy=1e-3",
    "--set",
    "case.end_time_s=0.002",
    "--set",
    "output.interval_s=0.001",
];

/// The filling run, once for the tests that need it.
fn filled_cup() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let out = scratch("fill");
        let case = case("dem_fill_cup.toml");
        let mut args = vec!["run", case.as_str(), "--out", out.to_str().unwrap()];
        args.extend(FAST_FILL);
        let started = std::time::Instant::now();
        let o = dpisim(&args);
        assert!(o.status.success(), "fill run failed: {}", stderr(&o));
        eprintln!("fill run: {:.1} s wall", started.elapsed().as_secs_f64());
        out
    })
}

/// (id, position, diameter) rows of a bed.csv.
fn read_bed(path: &Path) -> Vec<(u64, [f64; 3], f64)> {
    let mut r = csv::Reader::from_path(path).expect("bed csv");
    r.records()
        .map(|rec| {
            let rec = rec.expect("row");
            let f = |i: usize| rec[i].parse::<f64>().expect("number");
            (rec[0].parse().expect("id"), [f(1), f(2), f(3)], f(4))
        })
        .collect()
}

#[test]
fn filled_cup_holds_10_mg_without_overlap_inside_the_cup() {
    let out = filled_cup();
    let s = summary(out);
    eprintln!(
        "fill: {} particles, {:.4} mg, bed height {:.3} mm, solid fraction {:.3} (below height) {:.3} (core), max overlap {:.2e} d, coordination {:.2}, settled in {:.1} ms ({} steps, {:.1} s wall, {:.2e} particle-steps/s)",
        s["bed_particles"], s["bed_mass_mg"].as_f64().unwrap(), s["bed_height_mm"].as_f64().unwrap(),
        s["bed_solid_fraction"].as_f64().unwrap(), s["bed_solid_fraction_core"].as_f64().unwrap(),
        s["bed_max_overlap_over_diameter"].as_f64().unwrap(), s["bed_coordination_number"].as_f64().unwrap(),
        s["settle_time_s"].as_f64().unwrap() * 1e3, s["settle_steps"], s["settle_wall_time_s"].as_f64().unwrap(),
        s["settle_particle_steps_per_second"].as_f64().unwrap(),
    );
    assert_eq!(s["status"], "completed");
    // 10 mg within one particle: at least the dose, and short of it without the largest.
    let largest_mg = 1525.0 * std::f64::consts::PI / 6.0 * 355e-6f64.powi(3) * 1e6;
    let mass = s["bed_mass_mg"].as_f64().unwrap();
    assert!(mass >= 10.0 && mass < 10.0 + largest_mg, "bed mass {mass} mg");
    let bed = read_bed(&out.join("bed.csv"));
    assert_eq!(bed.len() as u64, s["bed_particles"].as_u64().unwrap());
    let mass_from_file: f64 = bed.iter().map(|b| 1525.0 * std::f64::consts::PI / 6.0 * b.2.powi(3) * 1e6).sum();
    assert!((mass_from_file - mass).abs() < 1e-9 * mass, "{mass_from_file} vs {mass}");
    // Inside the default cup (radius 2 mm, floor y = -2 mm, mouth y = 0), to 1 % of a diameter.
    for (id, x, d) in &bed {
        let tol = 0.01 * d;
        let rho = (x[0] * x[0] + x[2] * x[2]).sqrt();
        assert!(rho + 0.5 * d <= 2e-3 + tol, "particle {id} outside the cup side: rho = {rho}");
        assert!(x[1] - 0.5 * d >= -2e-3 - tol, "particle {id} below the cup floor: y = {}", x[1]);
        assert!(x[1] + 0.5 * d <= 0.0, "particle {id} above the cup mouth: y = {}", x[1]);
    }
    let overlap = s["bed_max_overlap_over_diameter"].as_f64().unwrap();
    assert!(overlap > 0.0 && overlap < 0.01, "max overlap {overlap} d");
    let core = s["bed_solid_fraction_core"].as_f64().expect("bed deep enough for a core slab");
    assert!(core > 0.45 && core < 0.64, "core solid fraction {core}");
    // The time step is the paper's rule and sits below both limits.
    let (dt, t_r, t_h) = (s["dem_dt_s"].as_f64().unwrap(), s["dem_rayleigh_time_s"].as_f64().unwrap(), s["dem_hertz_time_s"].as_f64().unwrap());
    assert!((dt - 0.2 * t_r.min(t_h)).abs() < 1e-15, "dt {dt}, T_R {t_r}, t_H {t_h}");
    // The picture exists and is a PNG.
    let png = std::fs::read(out.join("bed.png")).expect("bed.png");
    assert_eq!(&png[1..4], b"PNG");
}

#[test]
fn run_from_saved_bed_file_reproduces_the_run_bitwise() {
    let first = filled_cup();
    let again = scratch("from_bed");
    let case = case("dem_fill_cup.toml");
    let bed_file = format!("carriers.bed_file=\"{}\"", first.join("bed.csv").display());
    let mut args = vec!["run", case.as_str(), "--out", again.to_str().unwrap(), "--set", "carriers.initial=bed_file", "--set", bed_file.as_str()];
    args.extend(FAST_FILL);
    let o = dpisim(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    for file in ["bed.csv", "particles.csv"] {
        let a = read_bed(&first.join(file));
        let b = read_bed(&again.join(file));
        assert_eq!(a.len(), b.len(), "{file}");
        for (p, q) in a.iter().zip(&b) {
            assert_eq!(p.1.map(f64::to_bits), q.1.map(f64::to_bits), "{file}: particle {} moved", p.0);
            assert_eq!(p.2.to_bits(), q.2.to_bits(), "{file}: particle {} changed size", p.0);
        }
    }
    // The run moved the particles (the comparison above is not of two copies of the bed).
    let (bed, fin) = (read_bed(&first.join("bed.csv")), read_bed(&first.join("particles.csv")));
    assert!(bed.iter().zip(&fin).any(|(p, q)| p.1 != q.1), "the run did not step");
    assert_eq!(summary(&again)["settle_steps"], serde_json::Value::Null);
}

#[test]
fn too_large_dem_step_is_refused_at_check_with_the_rayleigh_time() {
    // Smallest carrier: r = 106 um, rho = 1525, E = 5 MPa, nu = 0.45 (the case's Table 3 values).
    let material = dpisim::dem::Material { young_modulus_pa: 5e6, poisson_ratio: 0.45 };
    let t_r = dpisim::dem::rayleigh_time_s(106e-6, 1525.0, &material);
    let case = case("dem_fill_cup.toml");
    let too_large = format!("carriers.dt_s={:e}", 0.21 * t_r);
    let o = dpisim(&["check", case.as_str(), "--set", too_large.as_str()]);
    let err = stderr(&o);
    assert!(!o.status.success(), "a step of 0.21 T_R was accepted");
    assert!(err.contains("carriers.dt_s"), "{err}");
    assert!(err.contains(&format!("Rayleigh time {t_r:.3e} s")), "expected the Rayleigh time {t_r:.3e} s in: {err}");
    let fine = format!("carriers.dt_s={:e}", 0.19 * t_r);
    let o = dpisim(&["check", case.as_str(), "--set", fine.as_str()]);
    assert!(o.status.success(), "a step of 0.19 T_R was refused: {}", stderr(&o));
}

#[test]
fn coupled_paper_case_schedules_every_stage_in_step_order() {
    // Every stage exists since e19910c: the paper's case is no longer refused, it runs (its
    // coupled behaviour is in tests/coupled.rs). Only the schedule is checked here: running the
    // case itself would fill the cup and simulate up to 1.4 s.
    use dpisim::sim::{Schedule, Stage};
    let loaded = dpisim::case::load(Path::new(&case("nexthaler_60lpm_0.3s.toml")), &[]).expect("the paper's case loads");
    let schedule = Schedule::for_case(&loaded.case);
    let expected = [Stage::Drive, Stage::Fluid, Stage::CouplingToParticles, Stage::Dem, Stage::CouplingToFluid, Stage::Tracers, Stage::Observe];
    assert_eq!(schedule.stages, expected);
}

#[test]
fn absurd_speed_stops_the_run_naming_the_particle_and_keeps_the_outputs() {
    let out = scratch("abort");
    // The dropped sphere passes 0.05 m/s after 5.1 ms of free fall.
    let o = dpisim(&["run", &case("dem_restitution_drop.toml"), "--out", out.to_str().unwrap(), "--set", "carriers.abort_speed_m_s=0.05"]);
    let err = stderr(&o);
    assert!(!o.status.success(), "the run went on: {err}");
    assert_ne!(o.status.code(), Some(101), "panicked: {err}");
    assert!(err.contains("particle 0 at (") && err.contains("t = 5.") && err.contains("limit 0.05"), "{err}");
    let rows = std::fs::read_to_string(out.join("series.csv")).expect("series.csv kept");
    assert_eq!(rows.lines().count(), 1 + 6, "header, t = 0 and the rows of 1..5 ms: {rows}");
    let s = summary(&out);
    assert_eq!(s["status"], "failed");
    assert!(s["error"].as_str().unwrap().contains("particle 0"), "{}", s["error"]);
}

/// Normal speeds of the particle-wall impacts in a run's series.csv (rows with one impact
/// started).
fn wall_impacts(out: &Path) -> Vec<f64> {
    let mut r = csv::Reader::from_path(out.join("series.csv")).unwrap();
    let h = r.headers().unwrap().clone();
    let col = |name: &str| h.iter().position(|c| c == name).unwrap();
    let (n_col, v_col) = (col("particle_wall_collisions"), col("particle_wall_mean_impact_speed_m_s"));
    r.records()
        .map(|rec| rec.unwrap())
        .filter(|rec| rec[n_col].parse::<f64>().unwrap() == 1.0)
        .map(|rec| rec[v_col].parse::<f64>().unwrap())
        .collect()
}

/// First impact at sqrt(2 g h) for a centre 3.0005 mm above the floor at rest (contact when it
/// is r = 0.15 mm above it), to 1e-3; the next two each `e` times the previous one, to 1 %.
fn assert_bounces(impacts: &[f64], e: f64) {
    assert!(impacts.len() >= 3, "{impacts:?}");
    let v1 = (2.0 * 9.81 * 2.8505e-3f64).sqrt();
    assert!((impacts[0] / v1 - 1.0).abs() < 1e-3, "first impact {} vs {v1}", impacts[0]);
    for w in impacts.windows(2).take(2) {
        let ratio = w[1] / w[0];
        eprintln!("rebound ratio {ratio:.4} (input {e})");
        assert!((ratio / e - 1.0).abs() < 0.01, "rebound ratio {ratio} vs e = {e}: {impacts:?}");
    }
}

#[test]
fn dropped_sphere_rebounds_at_the_input_restitution() {
    for (name, attraction) in [("drop", "false"), ("drop_attraction", "true")] {
        let out = scratch(name);
        let set_attraction = format!("carriers.contact.allow_attractive_normal_force={attraction}");
        let o = dpisim(&[
            "run",
            &case("dem_restitution_drop.toml"),
            "--out",
            out.to_str().unwrap(),
            "--set",
            &set_attraction,
            "--set",
            "case.end_time_s=0.07",
            "--set",
            "carriers.dt_s=2e-7",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        eprintln!("attraction allowed: {attraction}");
        assert_bounces(&wall_impacts(&out), 0.5);
    }
}

/// A closed box `lo..hi` (mm) as an ASCII multi-solid STL, triangles oriented outwards: the two
/// triangles of the top face are the solids "inlet" and "outlet", the rest "wall".
fn box_stl(lo: [f64; 3], hi: [f64; 3]) -> String {
    let corner = |i: usize| [0, 1, 2].map(|a| if (i >> a) & 1 == 1 { hi[a] } else { lo[a] });
    // Faces -z, +z, -y, +y, -x, +x (corner index = x + 2y + 4z), counter-clockwise from outside.
    let quads: [[usize; 4]; 6] = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
    let tris: Vec<[usize; 3]> = quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect();
    let mut s = String::new();
    let wall: Vec<usize> = (0..12).filter(|&t| t != 2 && t != 3).collect();
    for (name, list) in [("inlet", vec![2]), ("outlet", vec![3]), ("wall", wall)] {
        s += &format!("solid {name}\n");
        for tri in list.iter().map(|&t| tris[t]) {
            s += "  facet normal 0 0 0\n    outer loop\n";
            for i in tri {
                let p = corner(i);
                s += &format!("      vertex {} {} {}\n", p[0], p[1], p[2]);
            }
            s += "    endloop\n  endfacet\n";
        }
        s += &format!("endsolid {name}\n");
    }
    s
}

/// The same drop onto the floor of a device loaded from STL (a closed 4 × 4 × 6 mm box, gravity
/// along -z), with another wall restitution (0.7): the walls come from the mesh's distance (the
/// sampled grid covers only the insertion region, the impacts see the exact triangle distance).
/// Fails if STL walls were not DEM walls (the sphere falls through), if the wall's material were
/// not used, or if the mesh distance or normal were wrong at the floor.
#[test]
fn sphere_dropped_on_stl_floor_rebounds_at_the_wall_restitution() {
    let dir = scratch("stl_drop");
    std::fs::write(dir.join("box.stl"), box_stl([-2.0, -2.0, 0.0], [2.0, 2.0, 6.0])).unwrap();
    let case = r#"
[case]
name = "stl_drop"
end_time_s = 0.1
seed = 1

[geometry]
source = "stl"

[geometry.stl]
path = "box.stl"
unit = "mm"
inlets = ["inlet"]
outlets = ["outlet"]

[fluid]
enabled = false

[fines]
enabled = false

[carriers]
diameter_min_um = 300.0
diameter_max_um = 300.0
gravity_m_s2 = [0.0, 0.0, -9.81]
initial = "insert"
dt_s = 2e-7

[carriers.contact]
allow_attractive_normal_force = true

[carriers.insertion]
region = "cylinder"
count = 1
cylinder_base_centre_mm = [0.0, 0.0, 2.85]
cylinder_axis = [0.0, 0.0, 1.0]
cylinder_radius_mm = 0.1505
cylinder_height_mm = 0.301

[carriers.particle_wall]
restitution = 0.7
sliding_friction = 0.8
rolling_friction = 0.0

[output]
interval_s = 0.001
"#;
    let case_path = dir.join("stl_drop.toml");
    std::fs::write(&case_path, case).unwrap();
    let out = dir.join("out");
    let o = dpisim(&["run", case_path.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_bounces(&wall_impacts(&out), 0.7);
}

#[test]
fn device_walls_match_the_cup_geometry() {
    use dpisim::Vec3;
    use dpisim::dem::WallSdf;
    use std::sync::Arc;
    let device = Arc::new(dpisim::geometry::build(&Default::default(), Path::new(".")).unwrap());
    let exact = dpisim::sim::DeviceWalls::exact(device.clone(), 1e-3);
    let region = dpisim::geometry::Aabb::new(Vec3::new(-2.2e-3, -2.2e-3, -2.2e-3), Vec3::new(2.2e-3, 0.2e-3, 2.2e-3));
    let sampled = dpisim::sim::DeviceWalls::sampled(device, 1e-3, &region, 25e-6);
    // (point, distance to the nearest wall, inward normal): cup floor y = -2 mm, side rho = 2 mm.
    let probes = [
        (Vec3::new(0.0, -1.9e-3, 0.0), 0.1e-3, Vec3::y()),
        (Vec3::new(0.3e-3, -1.85e-3, -0.2e-3), 0.15e-3, Vec3::y()),
        (Vec3::new(1.85e-3, -1.0e-3, 0.0), 0.15e-3, -Vec3::x()),
        (Vec3::new(0.0, -0.8e-3, -1.9e-3), 0.1e-3, Vec3::z()),
        (Vec3::new(1.2e-3, -1.1e-3, 1.2e-3), 2e-3 - 1.2e-3 * 2f64.sqrt(), -Vec3::new(1.0, 0.0, 1.0).normalize()),
    ];
    for (p, d, n) in probes {
        for (walls, tol, normal_tol, name) in [(&exact, 1e-9, 1e-6, "exact"), (&sampled, 1e-7, 1.5e-2, "sampled")] {
            let (dist, normal) = walls.distance_and_normal(&p);
            assert!((dist - d).abs() < tol, "{name} at {p:?}: distance {dist} vs {d}");
            assert!((normal - n).norm() < normal_tol, "{name} at {p:?}: normal {normal:?} vs {n:?}");
        }
    }
}

#[test]
fn bad_bed_file_is_refused_naming_the_line_and_column() {
    let dir = scratch("bad_bed");
    let bed = dir.join("bed.csv");
    std::fs::write(&bed, "id,x_m,y_m,z_m,diameter_m\n0,0,-0.0018,0,0.0003\n1,0.0005,-0.0018,0,-0.0003\n").unwrap();
    let case = case("dem_fill_cup.toml");
    let set_bed = format!("carriers.bed_file=\"{}\"", bed.display());
    let o = dpisim(&["run", case.as_str(), "--out", dir.join("out").to_str().unwrap(), "--set", "carriers.initial=bed_file", "--set", set_bed.as_str()]);
    let err = stderr(&o);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("line 3, column diameter_m") && err.contains("'-0.0003'"), "{err}");
    let missing = format!("carriers.bed_file=\"{}\"", dir.join("none.csv").display());
    let o = dpisim(&["check", case.as_str(), "--set", "carriers.initial=bed_file", "--set", missing.as_str()]);
    let err = stderr(&o);
    assert!(!o.status.success() && err.contains("carriers.bed_file: expected an existing file"), "{err}");
}

#[test]
fn dem_scene_results_do_not_depend_on_thread_count() {
    let first = filled_cup();
    let case = case("dem_fill_cup.toml");
    let bed_file = format!("carriers.bed_file=\"{}\"", first.join("bed.csv").display());
    let mut finals = Vec::new();
    for threads in ["1", "2"] {
        let out = scratch(&format!("threads_{threads}"));
        let mut args = vec!["run", case.as_str(), "--out", out.to_str().unwrap(), "--set", "carriers.initial=bed_file", "--set", bed_file.as_str()];
        args.extend(FAST_FILL);
        let o = Command::new(env!("CARGO_BIN_EXE_dpisim")).args(&args).env("RAYON_NUM_THREADS", threads).output().unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        finals.push(std::fs::read_to_string(out.join("particles.csv")).unwrap());
        assert_eq!(std::fs::read_to_string(out.join("series.csv")).unwrap().lines().count(), 4);
    }
    assert!(finals[0] == finals[1], "the end state differs between 1 and 2 threads");
}

/// A numeric-or-text CSV by column name (crossings.csv has the patch name).
fn csv_columns(path: &Path) -> std::collections::BTreeMap<String, Vec<String>> {
    let mut r = csv::Reader::from_path(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let h: Vec<String> = r.headers().unwrap().iter().map(String::from).collect();
    let mut cols: std::collections::BTreeMap<String, Vec<String>> = h.iter().map(|c| (c.clone(), Vec::new())).collect();
    for rec in r.records() {
        for (c, v) in h.iter().zip(rec.unwrap().iter()) {
            cols.get_mut(c).unwrap().push(v.to_string());
        }
    }
    cols
}

fn floats(col: &[String]) -> Vec<f64> {
    col.iter().map(|v| v.parse().expect("a number")).collect()
}

/// Law (outlet, `observe::OutletMonitor`): carriers launched along the pipe at v = 2 m/s with
/// gravity off fly straight and all leave through the rig's +y face, the `outlet` patch at
/// y = 70 mm. Asserted:
/// - mass conservation, exact in counts: emitted + lost + remaining = inserted (20 + 0 + 0);
///   the emitted mass is the bed's mass to 1e-12 relative (the same particle masses summed in
///   another order);
/// - every crossing time t_i lies in the DEM step that carried the centre past 70 mm:
///   0 <= t_i - (70 mm - y0_i) / v < dt (1e-12 s slack for the clock's round-off), y0_i from
///   bed.csv; the first emission time of summary.json is the smallest t_i;
/// - the outlet mass flow series integrates (row value × its interval) to the emitted mass to
///   1e-12 relative (each row is the interval's emitted mass over the interval's length), and
///   the emitted-mass column is non-decreasing and ends at summary.json's value.
/// Fails if a carrier escapes unnoticed (the DEM's "escaped the domain" error), is counted twice
/// or not at all, if the crossing is detected late, or if the mass flow is not per interval.
#[test]
fn launched_carriers_all_leave_through_the_outlet_and_the_mass_flow_integrates_to_the_emitted_mass() {
    let out = scratch("outlet_launch");
    let o = dpisim(&["run", &case("dem_outlet_launch.toml"), "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = summary(&out);
    let n = |k: &str| s[k].as_u64().unwrap_or_else(|| panic!("summary.json {k}: {}", s[k]));
    let f = |k: &str| s[k].as_f64().unwrap_or_else(|| panic!("summary.json {k}: {}", s[k]));
    assert_eq!(n("dem_inserted_particles"), 20);
    assert_eq!((n("emitted_particles"), n("lost_particles"), n("final_particles")), (20, 0, 0));
    assert_eq!(n("emitted_particles") + n("lost_particles") + n("final_particles"), n("dem_inserted_particles"));
    let dose = f("bed_mass_mg") * 1e-6;
    let emitted = f("emitted_mass_kg");
    assert!((emitted - dose).abs() <= 1e-12 * dose, "emitted {emitted} kg vs bed {dose} kg");
    assert!((f("emitted_fraction") - 1.0).abs() <= 1e-12, "{}", s["emitted_fraction"]);
    assert_eq!(f("lost_mass_kg"), 0.0);

    let (v, y_out, dt) = (2.0, 70e-3, f("dem_dt_s"));
    let bed = csv_columns(&out.join("bed.csv"));
    let y0: std::collections::BTreeMap<String, f64> = bed["id"].iter().cloned().zip(floats(&bed["y_m"])).collect();
    let crossings = csv_columns(&out.join("crossings.csv"));
    assert_eq!(crossings["id"].len(), 20, "one crossing per carrier");
    let times = floats(&crossings["time_s"]);
    for (k, id) in crossings["id"].iter().enumerate() {
        assert_eq!(crossings["patch"][k], "outlet");
        assert_eq!(crossings["emitted"][k], "1");
        let flight = (y_out - y0[id]) / v;
        let late = times[k] - flight;
        assert!((-1e-12..dt).contains(&late), "carrier {id}: crossed at {} s, flight time {flight} s, dt {dt} s", times[k]);
    }
    let first = times.iter().copied().fold(f64::INFINITY, f64::min);
    assert_eq!(f("first_emission_time_s"), first);
    eprintln!("first emission at {first} s; flight time of the highest carrier {} s; dt {dt} s",
        (y_out - y0.values().copied().fold(f64::NEG_INFINITY, f64::max)) / v);

    let series = dpisim_columns(&out.join("series.csv"));
    let (t, mdot, m) = (&series["time_s"], &series["outlet_mass_flow_kg_s"], &series["emitted_mass_kg"]);
    let integral: f64 = (1..t.len()).map(|k| mdot[k] * (t[k] - t[k - 1])).sum();
    assert!((integral - emitted).abs() <= 1e-12 * emitted, "∫ mass flow dt = {integral} kg vs emitted {emitted} kg");
    assert!(m.windows(2).all(|w| w[0] <= w[1]), "emitted mass never decreases");
    assert_eq!(*m.last().unwrap(), emitted);
    assert!(series["lost_mass_kg"].iter().all(|l| *l == 0.0));
}

/// Law: a carrier leaving through any boundary but the outlet is lost, not emitted: three
/// carriers launched along -x down the inlet_1 channel leave through the domain's -x face
/// (`inlet_1`). Counts exact: lost 3, emitted 0, remaining 0; the lost mass is the bed's
/// (1e-12 relative); summary.json names the patch.
#[test]
fn carriers_leaving_through_an_inlet_are_lost_not_emitted() {
    let out = scratch("outlet_lost");
    let o = dpisim(&[
        "run",
        &case("dem_outlet_launch.toml"),
        "--out",
        out.to_str().unwrap(),
        "--set",
        "carriers.insertion.count=3",
        "--set",
        "carriers.insertion.box_min_mm=[-6.0, 1.5, 5.95]",
        "--set",
        "carriers.insertion.box_max_mm=[-4.0, 2.5, 6.55]",
        "--set",
        "carriers.initial_velocity_m_s=[-2.0, 0.0, 0.0]",
        "--set",
        "case.end_time_s=0.008",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = summary(&out);
    let n = |k: &str| s[k].as_u64().unwrap_or_else(|| panic!("summary.json {k}: {}", s[k]));
    assert_eq!((n("emitted_particles"), n("lost_particles"), n("final_particles")), (0, 3, 0));
    assert_eq!(s["lost_particles_by_patch"], serde_json::json!({ "inlet_1": 3 }));
    let dose = s["bed_mass_mg"].as_f64().unwrap() * 1e-6;
    let lost = s["lost_mass_kg"].as_f64().unwrap();
    assert!((lost - dose).abs() <= 1e-12 * dose, "lost {lost} vs bed {dose}");
    assert_eq!(s["emitted_mass_kg"].as_f64(), Some(0.0));
    assert!(s["first_emission_time_s"].is_null());
    let crossings = csv_columns(&out.join("crossings.csv"));
    assert!(crossings["patch"].iter().all(|p| p == "inlet_1") && crossings["emitted"].iter().all(|e| e == "0"));
}

fn dpisim_columns(path: &Path) -> std::collections::BTreeMap<String, Vec<f64>> {
    csv_columns(path).into_iter().map(|(k, v)| (k, floats(&v))).collect()
}
