//! Coupled CFD-DEM runs (fluid, carriers, fines: THE step of src/sim/step.rs), short ones on the
//! 1 mm grid of cases/nexthaler_60lpm_0.3s.toml, through the `dpisim` binary and the library.
//!
//! Laws and contracts, each with its tolerance and how it would fail:
//! - **Thread independence**: the same case at RAYON_NUM_THREADS = 1 and 2 writes bitwise the
//!   same series.csv and particles.csv (no tolerance: every parallel loop of the fluid, the
//!   exchange, the DEM and the fines has fixed chunks and ordered sums). Carriers are launched at
//!   the chamber floor so that particle-wall and particle-particle contacts occur, fines are
//!   released at t = 0; a reduction whose order depends on the thread count fails it in the
//!   last bits of some column.
//! - **Dose protector**: behind a closed protector no carrier moves: every row before the
//!   opening has `dose_protector_open = 0`, kinetic energy exactly 0 (all linear and angular
//!   velocities exactly zero: the DEM is held, not stepped) and every carrier in the device; the
//!   opening instant in summary.json is the instant eq. (A2) reaches the trigger, computed here
//!   independently by bisection of eq. (A2) (to 1e-9 s: the code's own root finding is exact to
//!   round-off), and after it the carriers move (kinetic energy > 0). To keep the run short the
//!   trigger is 300 Pa (reached at 11.08 ms) instead of the paper's 2 kPa (38.10 ms, checked
//!   on eq. (A2) alone). A DEM stepped behind a closed protector, or a protector that opens at a
//!   step time or on the fluid's measured drop, fails it.
//! - **One-way = four-way at vanishing particle volume**: a 30 um carrier's reaction on the air
//!   changes the air at its own position by about `3 pi mu d f(Re) / (rho h^2 |u|)` relative
//!   (its drag over the air mass that passes through its 1 mm cell in one residence time
//!   `h/|u|`), ~5e-4 for d = 30 um, h = 1 mm, |u| ~ 10-20 m/s, f ~ 2. The carrier's velocity
//!   differs by at most that fraction of its slip, so the two trajectories agree to 2e-3 of the
//!   distance travelled and the velocities to 2e-3 of the speed (a margin of ~4 over the
//!   estimate). One-way leaves the fluid untouched, so its fluid columns are bitwise the same
//!   whatever the carriers do; four-way with the full 10 mg dose (822 carriers inserted in the
//!   cup) changes the flow rate by more than 1e-3 relative within 2 ms (sanity that the reaction
//!   acts). A reaction applied in one-way, or a sign or factor error in the exchange large
//!   enough to matter, fails it.
//! - **Stop when the dose has left**: 20 carriers launched along the pipe axis towards the outlet
//!   in a flowing pipe all leave through the outlet; the run stops at the row where the last one
//!   left, before its end time, with `end_reason = "dose_emitted"`, emitted + lost = inserted
//!   and series.csv's last row at that time; with `case.stop_when_done = false` it runs to the
//!   end time and its rows up to that time are bitwise those of the run that stopped.
//!
//! Each test takes 15-50 s on a loaded two-core machine.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use crate::common::{read_columns, repo};

/// The paper's case on the 1 mm grid.
const CASE: &str = "cases/nexthaler_60lpm_0.3s.toml";

/// Eq. (A2), Table B.1 row 60 L/min / 0.3 s, as a positive pressure drop (Pa), written out here
/// independently of `dpisim::profile`.
fn eq_a2_60_03(t_s: f64) -> f64 {
    let s = t_s / 0.3;
    1510.0 * [6.22, 39.82, 247.66].iter().map(|a| (a * s * s / 2.0).tanh()).sum::<f64>()
}

/// The first instant eq. (A2) reaches `threshold_pa`, by bisection on [0, t_ramp].
fn eq_a2_instant(threshold_pa: f64) -> f64 {
    let (mut lo, mut hi) = (0.0, 0.3);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if eq_a2_60_03(mid) >= threshold_pa { hi = mid } else { lo = mid }
    }
    hi
}

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("coupled").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

struct Run {
    dir: PathBuf,
    summary: serde_json::Value,
    wall_s: f64,
}

/// `dpisim run CASE --set ...` into `scratch(name)`, with RAYON_NUM_THREADS = `threads`.
fn dpisim_run(name: &str, sets: &[&str], threads: usize) -> Run {
    let dir = scratch(name);
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_dpisim"));
    cmd.arg("run").arg(repo(CASE)).arg("--out").arg(&dir).env("RAYON_NUM_THREADS", threads.to_string());
    for s in ["output.section_interval_s=0"].iter().chain(sets) {
        cmd.args(["--set", s]);
    }
    let started = std::time::Instant::now();
    let o: Output = cmd.output().expect("the dpisim binary runs");
    let wall_s = started.elapsed().as_secs_f64();
    assert!(o.status.success(), "dpisim run {name} failed: {}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    eprintln!("{name}: {wall_s:.1} s wall");
    Run { summary: serde_json::from_str(&text).expect("summary.json is JSON"), dir, wall_s }
}

/// 60 carriers launched down at the chamber floor at 2 m/s (contacts), 20 fines, the air under a
/// 2 kPa step, no dose protector: everything moves from t = 0.
const MOVING_BED: [&str; 11] = [
    "dose_protector.enabled=false",
    "carriers.initial=insert",
    "carriers.insertion.region=box",
    "carriers.insertion.count=60",
    "carriers.insertion.box_min_mm=[-1.8,0.2,-1.8]",
    "carriers.insertion.box_max_mm=[1.8,2.5,1.8]",
    "carriers.initial_velocity_m_s=[0.0,-2.0,0.0]",
    "fines.count=20",
    "case.end_time_s=0.002",
    "output.interval_s=0.0005",
    "drive.profile={kind=\"constant\",quantity=\"pressure_drop\",value_kpa=2.0}",
];

#[test]
fn coupled_run_results_do_not_depend_on_thread_count() {
    let one = dpisim_run("threads_1", &MOVING_BED, 1);
    let two = dpisim_run("threads_2", &MOVING_BED, 2);
    let series = read_columns(&one.dir.join("series.csv"));
    // The run is not trivial: carriers in contact, fines in the air, the air flowing.
    let sum = |c: &str| series[c].iter().sum::<f64>();
    assert!(sum("particle_particle_collisions") > 0.0 && sum("particle_wall_collisions") > 0.0, "contacts occur");
    assert_eq!(series["fines_in_device"].last(), Some(&20.0), "fines released");
    assert!(series["flow_rate_lpm"].last().unwrap() > &10.0, "the air flows");
    for file in ["series.csv", "particles.csv"] {
        let (a, b) = (std::fs::read(one.dir.join(file)).expect(file), std::fs::read(two.dir.join(file)).expect(file));
        if a != b {
            let (ca, cb) = (read_columns(&one.dir.join(file)), read_columns(&two.dir.join(file)));
            let differing: Vec<&String> = ca.keys().filter(|k| ca[*k].iter().map(|v| v.to_bits()).ne(cb[*k].iter().map(|v| v.to_bits()))).collect();
            panic!("{file} differs between 1 and 2 threads in columns {differing:?}");
        }
    }
    eprintln!(
        "thread independence: {} rows bitwise equal; {} p-p and {} p-w collisions; {:.1} s + {:.1} s wall",
        series["time_s"].len(), sum("particle_particle_collisions"), sum("particle_wall_collisions"), one.wall_s, two.wall_s
    );
}

#[test]
fn dose_protector_holds_the_bed_until_the_trigger_pressure_drop() {
    // The paper's trigger on its profile: 38.1 ms (eq. A2 alone, the check of the bisection).
    let paper = eq_a2_instant(2000.0);
    assert!((paper - 0.0381).abs() < 5e-5, "eq. (A2) reaches 2 kPa at {paper} s");
    let trigger_pa = 300.0;
    let expected = eq_a2_instant(trigger_pa);
    let run = dpisim_run(
        "protector",
        &[
            "dose_protector.trigger_pressure_drop_pa=300",
            "carriers.initial=insert",
            "carriers.insertion.count=30",
            "carriers.insertion.cup_fill_height_mm=2.0",
            "fines.count=20",
            "case.end_time_s=0.013",
            "output.interval_s=0.0005",
        ],
        1,
    );
    let s = &run.summary;
    let opened = s["dose_protector_time_s"].as_f64().expect("the protector opened");
    assert!((opened - expected).abs() <= 1e-9, "opened at {opened} s, eq. (A2) reaches {trigger_pa} Pa at {expected} s");
    let c = read_columns(&run.dir.join("series.csv"));
    let (mut before, mut after) = (0, 0);
    for (i, &t) in c["time_s"].iter().enumerate() {
        assert_eq!(c["particles"][i], 30.0, "t = {t}: every carrier in the device");
        if t < opened {
            before += 1;
            assert_eq!(c["dose_protector_open"][i], 0.0, "t = {t}: closed before {opened} s");
            assert_eq!(c["kinetic_energy_j"][i], 0.0, "t = {t}: a carrier moved behind the closed protector");
            assert_eq!(c["fines_in_device"][i], 0.0, "t = {t}: fines released behind the closed protector");
        } else {
            after += 1;
            assert_eq!(c["dose_protector_open"][i], 1.0, "t = {t}: open after {opened} s");
            assert!(c["kinetic_energy_j"][i] > 0.0, "t = {t}: the carriers move once exposed");
            assert_eq!(c["fines_in_device"][i], 20.0, "t = {t}: fines released at the opening");
        }
    }
    assert!(before >= 20 && after >= 3, "{before} rows before the opening, {after} after");
    assert_eq!(s["fines_release_time_s"].as_f64(), Some(opened), "fines released at the opening");
    // The drop at the rows around the opening brackets the trigger (the fluid imposes eq. A2).
    let k = c["time_s"].iter().position(|&t| t >= opened).unwrap();
    assert!(c["pressure_drop_pa"][k - 1] < trigger_pa && c["pressure_drop_pa"][k] >= trigger_pa);
    eprintln!(
        "dose protector: opened at {:.9} ms (eq. A2 at {trigger_pa} Pa: {:.9} ms, {:.1e} s apart; at 2 kPa: {:.4} ms), KE = 0 in {before} rows, \
         {:.3e} J {:.1} ms after; {:.1} s wall",
        opened * 1e3, expected * 1e3, (opened - expected).abs(), paper * 1e3, c["kinetic_energy_j"].last().unwrap(), (c["time_s"].last().unwrap() - opened) * 1e3, run.wall_s
    );
}

/// The coupled case `sets` built through the library, its bed inserted (as `Simulation::run`
/// does before its first step), with the protector off and the fines off.
fn library_sim(sets: &[&str], dir: &Path) -> dpisim::sim::Simulation {
    let mut all: Vec<String> = [
        "dose_protector.enabled=false",
        "fines.enabled=false",
        "carriers.initial=insert",
        "output.section_interval_s=0",
        "drive.profile={kind=\"constant\",quantity=\"pressure_drop\",value_kpa=0.5}",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    all.extend(sets.iter().map(|s| s.to_string()));
    let loaded = dpisim::case::load(&repo(CASE), &all).expect("the coupled case loads");
    let mut sim = dpisim::sim::Simulation::new(&loaded.case, &loaded.base_dir).expect("a coupled simulation");
    let device = std::sync::Arc::new(dpisim::geometry::build(&loaded.case.geometry, &loaded.base_dir).expect("the rig"));
    let dem = dpisim::sim::DemScene::new(&loaded.case, device, &loaded.base_dir, &dir.join("bed.csv")).expect("the bed");
    sim.dem = Some(dem);
    sim
}

/// Output rows of 0.5 ms: (position, velocity) of the first carrier and the flow rate, m^3/s.
fn library_rows(sim: &mut dpisim::sim::Simulation, rows: usize) -> Vec<(dpisim::Vec3, dpisim::Vec3, f64)> {
    (0..rows)
        .map(|_| {
            sim.step(5e-4).expect("a coupled step");
            let p = &sim.dem.as_ref().unwrap().state.particles;
            assert_eq!(p.len(), 1, "the carrier stays in the device");
            (p.position[0], p.velocity[0], sim.state.flow_rate_m3_s)
        })
        .collect()
}

#[test]
fn one_way_and_four_way_agree_at_vanishing_particle_volume() {
    let dir = scratch("one_way_four_way");
    // One 30 um carrier in the pipe, 15 mm above the chamber floor; its DEM step below 0.2 of its
    // Rayleigh time (2.5e-7 s: 80 sub-steps of the 2e-5 s fluid step cap).
    let single = [
        "carriers.diameter_min_um=30.0",
        "carriers.diameter_max_um=30.0",
        "carriers.substeps=80",
        "carriers.insertion.region=box",
        "carriers.insertion.count=1",
        "carriers.insertion.box_min_mm=[-0.5,14.5,-0.5]",
        "carriers.insertion.box_max_mm=[0.5,15.5,0.5]",
    ];
    let started = std::time::Instant::now();
    let with_mode = |mode: &str| {
        let mut sets = single.to_vec();
        let m = format!("coupling.mode={mode}");
        sets.push(&m);
        let mut sim = library_sim(&sets, &dir);
        library_rows(&mut sim, 8)
    };
    let one_way = with_mode("one_way");
    let four_way = with_mode("four_way");
    let start = {
        let sim = library_sim(&single, &dir);
        sim.dem.as_ref().unwrap().state.particles.position[0]
    };
    let (mut worst_x, mut worst_v) = (0.0f64, 0.0f64);
    for (k, (a, b)) in one_way.iter().zip(&four_way).enumerate() {
        let travelled = (a.0 - start).norm();
        let (dx, dv) = ((a.0 - b.0).norm() / travelled, (a.1 - b.1).norm() / a.1.norm());
        assert!(dx <= 2e-3, "row {k}: positions differ by {dx:e} of the {travelled:e} m travelled");
        assert!(dv <= 2e-3, "row {k}: velocities differ by {dv:e} of the speed {}", a.1.norm());
        worst_x = worst_x.max(dx);
        worst_v = worst_v.max(dv);
    }
    let last = one_way.last().unwrap();
    assert!((last.0 - start).norm() > 1e-3 && last.1.norm() > 0.5, "the carrier is carried: {:?} m/s", last.1);
    // The full dose (10 mg, 822 carriers inserted in the cup and the chamber above it): four-way
    // changes the flow; one-way leaves it bitwise that of the single carrier's one-way run.
    let full = |mode: &str| {
        let m = format!("coupling.mode={mode}");
        let mut sim = library_sim(&[m.as_str()], &dir);
        let n = sim.dem.as_ref().unwrap().state.particles.len();
        let q: Vec<f64> = (0..4).map(|_| { sim.step(5e-4).expect("a coupled step"); sim.state.flow_rate_m3_s }).collect();
        (n, q)
    };
    let (n, q_four) = full("four_way");
    let (_, q_one) = full("one_way");
    assert!(n > 800, "the full dose: {n} carriers");
    for k in 0..4 {
        assert_eq!(q_one[k].to_bits(), one_way[k].2.to_bits(), "row {k}: one-way flow depends on the carriers");
    }
    let change = (q_four[3] - q_one[3]).abs() / q_one[3];
    assert!(change > 1e-3, "the full dose changes the four-way flow rate by only {change:e}");
    eprintln!(
        "one-way vs four-way, one 30 um carrier over 4 ms: positions within {worst_x:.2e} of the {:.2} mm travelled, velocities within \
         {worst_v:.2e} of {:.2} m/s; full dose ({n} carriers): flow rate {:.4} vs {:.4} L/min at 2 ms ({change:.2e}); {:.1} s wall",
        (last.0 - start).norm() * 1e3, last.1.norm(), q_four[3] * 6e4, q_one[3] * 6e4, started.elapsed().as_secs_f64()
    );
}

/// 20 carriers of 300 um launched at 5 m/s along the pipe axis from 35-38 mm up (gravity off),
/// the air under a 1 kPa step, no protector, no fines.
const LAUNCH: [&str; 14] = [
    "dose_protector.enabled=false",
    "fines.enabled=false",
    "carriers.initial=insert",
    "carriers.diameter_min_um=300.0",
    "carriers.diameter_max_um=300.0",
    "carriers.gravity_m_s2=[0.0,0.0,0.0]",
    "carriers.initial_velocity_m_s=[0.0,5.0,0.0]",
    "carriers.insertion.region=box",
    "carriers.insertion.count=20",
    "carriers.insertion.box_min_mm=[-1.5,35.0,-1.5]",
    "carriers.insertion.box_max_mm=[1.5,38.0,1.5]",
    "output.interval_s=0.0005",
    "case.end_time_s=0.02",
    "drive.profile={kind=\"constant\",quantity=\"pressure_drop\",value_kpa=1.0}",
];

#[test]
fn coupled_run_stops_when_the_dose_has_left() {
    let stopped = dpisim_run("dose_emitted", &LAUNCH, 1);
    let s = &stopped.summary;
    assert_eq!((s["status"].as_str(), s["end_reason"].as_str()), (Some("completed"), Some("dose_emitted")), "{s}");
    let t_stop = s["sim_time_s"].as_f64().unwrap();
    assert!(t_stop < 0.02 - 1e-9, "stopped at {t_stop} s, before the end time");
    let (emitted, lost, inserted) = (s["emitted_particles"].as_u64(), s["lost_particles"].as_u64(), s["dem_inserted_particles"].as_u64());
    assert_eq!(inserted, Some(20));
    assert_eq!(emitted.unwrap() + lost.unwrap(), 20, "emitted {emitted:?} + lost {lost:?} = inserted");
    assert_eq!(s["final_particles"], 0);
    let c = read_columns(&stopped.dir.join("series.csv"));
    let t = &c["time_s"];
    assert_eq!(*t.last().unwrap(), t_stop, "series.csv ends at the stop");
    let n = t.len();
    assert_eq!(c["particles"][n - 1], 0.0);
    assert!(c["particles"][n - 2] > 0.0, "stopped at the first row without carriers");
    // The same case run to its end time: the same rows up to the stop, bitwise, then more.
    let end = format!("case.end_time_s={}", t_stop + 0.001);
    let mut sets = LAUNCH.to_vec();
    sets.extend(["case.stop_when_done=false", end.as_str()]);
    let full = dpisim_run("to_end_time", &sets, 1);
    assert_eq!(full.summary["end_reason"], "end_time");
    let f = read_columns(&full.dir.join("series.csv"));
    assert!((f["time_s"].last().unwrap() - (t_stop + 0.001)).abs() < 1e-12, "ran to the end time");
    assert_eq!(f["time_s"].len(), n + 2);
    for (name, column) in &c {
        assert!(column.iter().zip(&f[name]).all(|(a, b)| a.to_bits() == b.to_bits()), "{name} differs before the stop");
    }
    eprintln!(
        "dose emitted: {} of 20 carriers out, {} lost, the first at {:.2} ms; stopped at {:.1} ms ({:.1} s wall), the run to the end: {:.1} s wall",
        emitted.unwrap(), lost.unwrap(), s["first_emission_time_s"].as_f64().unwrap_or(f64::NAN) * 1e3, t_stop * 1e3, stopped.wall_s, full.wall_s
    );
}

/// A bed in the cup under a drop too weak to lift it (10 Pa): nothing leaves, and the run stops
/// as trapped once nothing has left for `case.trapped_after_s` (3 ms here) after the powder was
/// exposed at t = 0, long before its end time; with `case.stop_when_done = false` it runs on.
#[test]
fn coupled_run_stops_as_trapped_when_nothing_leaves_for_trapped_after_s() {
    let sets = [
        "dose_protector.enabled=false",
        "fines.enabled=false",
        "carriers.initial=insert",
        "carriers.insertion.count=10",
        "case.trapped_after_s=0.003",
        "output.interval_s=0.0005",
        "drive.profile={kind=\"constant\",quantity=\"pressure_drop\",value_kpa=0.01}",
    ];
    let mut stopping = sets.to_vec();
    stopping.push("case.end_time_s=0.02");
    let run = dpisim_run("trapped", &stopping, 1);
    let s = &run.summary;
    assert_eq!((s["status"].as_str(), s["end_reason"].as_str()), (Some("completed"), Some("trapped")), "{s}");
    let t_stop = s["sim_time_s"].as_f64().unwrap();
    assert!((t_stop - 0.003).abs() < 1e-9, "stopped at {t_stop} s: the first row 3 ms after the exposure at t = 0");
    assert_eq!((s["emitted_particles"].as_u64(), s["lost_particles"].as_u64(), s["final_particles"].as_u64()), (Some(0), Some(0), Some(10)));
    let mut on = sets.to_vec();
    on.extend(["case.stop_when_done=false", "case.end_time_s=0.004"]);
    let full = dpisim_run("trapped_to_end", &on, 1);
    assert_eq!(full.summary["end_reason"], "end_time");
}

/// The fines alone (carriers off: released in the cup at the exposure) obey the same stop rule:
/// under a drop too weak to carry them out in 3 ms (10 Pa) none leaves, and the run ends as
/// trapped 3 ms after the exposure at t = 0 with every fine still in the device.
#[test]
fn fines_only_run_stops_as_trapped_when_no_fine_leaves_for_trapped_after_s() {
    let sets = [
        "dose_protector.enabled=false",
        "carriers.enabled=false",
        "fines.count=20",
        "case.trapped_after_s=0.003",
        "case.end_time_s=0.02",
        "output.interval_s=0.0005",
        "drive.profile={kind=\"constant\",quantity=\"pressure_drop\",value_kpa=0.01}",
    ];
    let run = dpisim_run("fines_trapped", &sets, 1);
    let s = &run.summary;
    assert_eq!((s["status"].as_str(), s["end_reason"].as_str()), (Some("completed"), Some("trapped")), "{s}");
    assert!((s["sim_time_s"].as_f64().unwrap() - 0.003).abs() < 1e-9, "{s}");
    assert_eq!((s["fines_in_device"].as_u64(), s["fines_emitted"].as_u64(), s["fines_lost"].as_u64()), (Some(20), Some(0), Some(0)), "{s}");
}
