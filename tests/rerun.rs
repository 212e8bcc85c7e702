//! The rerun recording, read back by a real reader (DESIGN.md §6, issue 4 item 4): `dpisim run`
//! writes `run.rrd`, and the Python `rerun-sdk` of the crate's version (its
//! `rerun.experimental.RrdReader`, through viz/rerun_inspect.py) and the `rerun` CLI of the same
//! wheel (`rerun rrd verify`) read it.
//!
//! Contract: the recording is lossless, so each scalar series has exactly one row per series.csv
//! row (and per frame the sink reports sent in summary.json), on exactly the two timelines
//! `sim_time` and `step`; its values are series.csv's: the pressure drop bit for bit (both are
//! the f64 the solver computed), the flow rate and inhaled volume after one unit conversion
//! (1e-12 relative); `sim_time` is the row's time in whole nanoseconds (rerun's unit: at most
//! 0.5 ns off). The carriers are recorded every `particle_interval_s` (here 2 ms of 1 ms frames:
//! 51 rows of 101), their last row is the end state of particles.csv as f32 (positions and
//! radius = diameter / 2, exactly the f32 of the f64), and the device is a static mesh per patch
//! whose triangles add up to those `dpisim geometry --stl` writes at the same resolution. The
//! events are the dose-protector opening at summary.json's time, then `run_finished` with the step
//! count. The file has its footer and a blueprint, and `rerun rrd verify` accepts it. A short
//! coupled run (tests/common.rs `SHORT_COUPLED`) records every row's pressure drop, outlet mass
//! flow and emitted mass bit for bit, and a carriers row per frame with a point per carrier in
//! the device, down to an empty row once all have left.
//!
//! A live viewer is stood in for by the rerun CLI itself (`rerun --save FILE`, which receives
//! what an SDK sends over gRPC and writes it to disk, on 127.0.0.1): it must receive every frame
//! the live sink reports sent.
//!
//! These fail if a frame is lost, a row mislabelled in time, a value or unit changes between the
//! CSV and the recording, the mesh or carriers go missing, or the file is not valid rerun 0.36.
//! They need `python3 -m pip install "rerun-sdk[datafusion]==0.36.3"` (.ci/run does it); without
//! it they fail, loudly. Bad input: a recording that cannot be created, or a `connect` address
//! where no viewer answers, stops the run before it computes anything, with the path or key in
//! the message.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

use crate::common::{COUPLED_CASE, SHORT_COUPLED, assert_carriers_leave, python, read_columns as read_series, repo as manifest};

/// The `rerun` binary inside the rerun-sdk wheel of `python()`.
fn rerun_cli() -> PathBuf {
    let o = Command::new(python())
        .args(["-c", "import os, rerun_cli; print(os.path.join(os.path.dirname(rerun_cli.__file__), 'rerun'))"])
        .output()
        .expect("python3 runs (set DPISIM_PYTHON to choose the interpreter)");
    assert!(
        o.status.success(),
        "rerun-sdk is not installed for {} (python3 -m pip install \"rerun-sdk[datafusion]==0.36.3\"): {}",
        python(),
        String::from_utf8_lossy(&o.stderr)
    );
    PathBuf::from(String::from_utf8_lossy(&o.stdout).trim())
}

/// The one-sphere drop onto the cup floor, 100 ms at 1 ms frames, with the recording on: small
/// enough for CI (the DEM takes ~0.05 s, the 1 mm mesh ~0.5 s).
const DROP_SETS: [&str; 3] = ["output.rerun.enabled=true", "output.rerun.particle_interval_s=0.002", "output.rerun.mesh_resolution_mm=1.0"];

fn dpisim(args: &[&str], sets: &[String]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_dpisim"));
    cmd.args(args);
    for s in sets {
        cmd.args(["--set", s]);
    }
    cmd.output().expect("dpisim runs")
}

fn drop_run(out: &Path, extra: &[String]) -> Output {
    let mut sets: Vec<String> = DROP_SETS.iter().map(|s| s.to_string()).collect();
    sets.extend_from_slice(extra);
    let case = manifest("cases/dem_restitution_drop.toml");
    dpisim(&["run", case.to_str().expect("utf-8 path"), "--out", out.to_str().expect("utf-8 path")], &sets)
}

fn read_json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))).expect("JSON")
}

/// The recording as viz/rerun_inspect.py sees it.
fn inspect(rrd: &Path) -> Value {
    let o = Command::new(python())
        .arg(manifest("viz/rerun_inspect.py"))
        .arg(rrd)
        .output()
        .expect("python3 runs (set DPISIM_PYTHON to choose the interpreter)");
    assert!(
        o.status.success(),
        "viz/rerun_inspect.py failed on {} — is rerun-sdk[datafusion]==0.36.3 installed? {}",
        rrd.display(),
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("the inspector prints JSON")
}

fn u64_of(v: &Value, key: &str) -> u64 {
    v[key].as_u64().unwrap_or_else(|| panic!("no integer '{key}' in {v}"))
}

fn strings(v: &Value) -> Vec<&str> {
    v.as_array().expect("an array").iter().map(|s| s.as_str().expect("a string")).collect()
}

/// Triangles `dpisim geometry --stl` writes for the drop case at `resolution_mm`.
fn stl_triangles(resolution_mm: &str) -> u64 {
    let dir = tempfile::tempdir().expect("temp dir");
    let stl = dir.path().join("rig.stl");
    let case = manifest("cases/dem_restitution_drop.toml");
    let o = dpisim(
        &["geometry", case.to_str().unwrap(), "--stl", stl.to_str().unwrap(), "--stl-resolution-mm", resolution_mm],
        &[],
    );
    assert!(o.status.success(), "dpisim geometry: {}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    // "stl: PATH (N triangles, ...)"
    let n = text.split('(').nth(1).and_then(|s| s.split_whitespace().next()).and_then(|n| n.parse().ok());
    n.unwrap_or_else(|| panic!("no triangle count in: {text}"))
}

/// Every series row, the carriers at their interval, the mesh, the events, on the two timelines.
fn assert_recording_of_the_drop(rec: &Value, series: &BTreeMap<String, Vec<f64>>, summary: &Value, sink: &str, expect_all_frames: bool) {
    let sent = u64_of(summary, &format!("stream_{sink}_frames_sent"));
    let particle_frames = u64_of(summary, &format!("stream_{sink}_particle_frames_sent"));
    let rows = series["time_s"].len() as u64;
    if expect_all_frames {
        assert_eq!(sent, rows, "{sink}: a lossless sink records every frame (series.csv rows)");
        assert_eq!(u64_of(summary, &format!("stream_{sink}_frames_dropped")), 0);
        assert_eq!(particle_frames, 51, "{sink}: 0..=100 ms every 2 ms");
    }
    assert_eq!(rec["recordings"].as_array().map(Vec::len), Some(1), "one recording");
    assert_eq!(rec["recordings"][0]["application_id"], "dpisim");
    let entities = &rec["entities"];

    // Scalars: one row per frame, values from series.csv.
    let conversions = [
        ("pressure_drop_pa", "pressure_drop_pa", 1.0),
        ("flow_rate_m3_s", "flow_rate_lpm", 1.0 / 60_000.0),
        ("inhaled_volume_m3", "inhaled_volume_l", 1e-3),
        ("emitted_mass_kg", "emitted_mass_kg", 1.0),
        ("outlet_mass_flow_kg_s", "outlet_mass_flow_kg_s", 1.0),
    ];
    for (name, column, factor) in conversions {
        let entity = format!("/series/{name}");
        let e = &entities[&entity];
        assert_eq!(e["static"], false, "{entity}");
        assert_eq!(strings(&e["timelines"]), ["sim_time", "step"], "{entity}: exactly the two timelines");
        assert_eq!(u64_of(e, "rows"), sent, "{sink} {entity}: one row per frame sent");
        let s = &rec["series"][&entity];
        let values = s["values"].as_array().expect("values");
        let steps = s["step"].as_array().expect("steps");
        let times = s["sim_time_ns"].as_array().expect("times");
        for ((v, step), t_ns) in values.iter().zip(steps).zip(times) {
            let k = step.as_u64().expect("step") as usize;
            assert!(k < series[column].len(), "{entity}: step {k} beyond series.csv");
            let t_ns = t_ns.as_i64().expect("sim_time") as f64;
            assert!((t_ns - series["time_s"][k] * 1e9).abs() <= 0.5, "{entity} step {k}: sim_time {t_ns} ns vs {} s", series["time_s"][k]);
            let v = v.as_f64().expect("a value");
            let expected = series[column][k] * factor;
            if factor == 1.0 {
                assert_eq!(v, expected, "{entity} step {k}: bit for bit");
            } else {
                assert!((v - expected).abs() <= 1e-12 * expected.abs(), "{entity} step {k}: {v} vs {expected}");
            }
        }
        if expect_all_frames {
            let steps: Vec<u64> = steps.iter().map(|s| s.as_u64().unwrap()).collect();
            assert_eq!(steps, (0..rows).collect::<Vec<_>>(), "{entity}: steps 0..n in order");
        }
    }

    // Carriers: at most every 2 ms, the end state of particles.csv in the last row.
    let carriers = &rec["carriers"];
    assert_eq!(u64_of(carriers, "rows"), particle_frames, "{sink}: one carriers row per particle frame sent");
    assert_eq!(strings(&entities["/device/carriers"]["timelines"]), ["sim_time", "step"]);
    let times: Vec<i64> = carriers["sim_time_ns"].as_array().unwrap().iter().map(|t| t.as_i64().unwrap()).collect();
    if expect_all_frames {
        assert!(times.windows(2).all(|w| w[1] - w[0] >= 2_000_000 - 1), "{sink}: carriers at least 2 ms apart: {times:?}");
    } else {
        // A lossy stream that dropped a slot's first frame sends the next one of that slot.
        let slots: Vec<i64> = times.iter().map(|t| (t + 1) / 2_000_000).collect();
        assert!(slots.windows(2).all(|w| w[1] > w[0]), "{sink}: at most one carriers row per 2 ms slot: {times:?}");
    }
    assert!(carriers["points"].as_array().unwrap().iter().all(|n| n == 1), "one carrier in every row");

    // The device: a static mesh per patch, ViewCoordinates on `device`.
    assert_eq!(entities["/device"]["static"], true, "view coordinates");
    let mut triangles = 0;
    for patch in ["wall", "inlet_1", "inlet_2", "outlet"] {
        let entity = format!("/device/mesh/{patch}");
        assert_eq!(entities[&entity]["static"], true, "{entity} static");
        let m = &rec["meshes"][&entity];
        assert!(u64_of(m, "triangles") > 0, "{entity}: {m}");
        assert_eq!(m["normals"], m["vertices"], "{entity}: a normal per vertex");
        triangles += u64_of(m, "triangles");
    }
    assert_eq!(triangles, stl_triangles("1.0"), "the mesh is the one `dpisim geometry --stl` exports at 1 mm");

    // Events: the dose protector at summary.json's time, run_finished last.
    let events: Vec<Value> = rec["events"].as_array().unwrap().iter().map(|e| serde_json::from_str(e["text"].as_str().unwrap()).expect("JSON event")).collect();
    assert_eq!(events.len(), 2, "{sink}: {events:?}");
    assert_eq!(events[0]["event"], "dose_protector_opened");
    assert_eq!(events[0]["time_s"], summary["dose_protector_time_s"]);
    assert_eq!(events[1]["event"], "run_finished");
    assert_eq!(events[1]["step"].as_u64(), Some(u64_of(summary, "drive_steps")));
    assert!(rec["events"].as_array().unwrap().iter().all(|e| e["level"] == "INFO"));
}

#[test]
fn the_recording_holds_every_frame_of_the_run_on_sim_time_and_step() {
    let dir = tempfile::tempdir().expect("temp dir");
    let started = Instant::now();
    let o = drop_run(dir.path(), &[]);
    assert!(o.status.success(), "dpisim run: {}", String::from_utf8_lossy(&o.stderr));
    let run_wall = started.elapsed();
    let summary = read_json(&dir.path().join("summary.json"));
    let series = read_series(&dir.path().join("series.csv"));
    assert_eq!(series["time_s"].len(), 101);
    let rrd = dir.path().join("run.rrd");
    let rec = inspect(&rrd);
    assert_eq!(rec["has_footer"], true, "a finished recording ends with its manifest");
    assert_eq!(rec["blueprints"].as_array().map(Vec::len), Some(1), "the blueprint is in the file");
    assert!(!rec["blueprint_entities"].as_array().unwrap().is_empty(), "the blueprint holds the layout");
    assert_recording_of_the_drop(&rec, &series, &summary, "rerun", true);

    // The last carriers row is the end state (particles.csv), as f32.
    let mut end = csv::Reader::from_path(dir.path().join("particles.csv")).expect("particles.csv");
    let row = end.records().next().expect("one particle").expect("row");
    let f = |i: usize| row[i].parse::<f64>().expect("a number");
    let last = &rec["carriers"]["last"];
    let p: Vec<f64> = last["positions"][0].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    assert_eq!(p, [f(1) as f32 as f64, f(2) as f32 as f64, f(3) as f32 as f64], "end position, f32");
    assert_eq!(last["radii"][0].as_f64(), Some((0.5 * f(4)) as f32 as f64), "true radius, f32");
    assert!(last["colors"][0].is_u64(), "a colour per carrier");

    let o = Command::new(rerun_cli()).args(["rrd", "verify"]).arg(&rrd).output().expect("rerun runs");
    assert!(o.status.success(), "rerun rrd verify {}: {}{}", rrd.display(), String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    eprintln!("recorded run in {:.2} s", run_wall.as_secs_f64());
}

/// The short coupled run (tests/common.rs `SHORT_COUPLED`: fluid, carriers, fines; 17 frames at
/// 0.25 ms) recorded with carriers every frame: each scalar series has a row per series.csv
/// row at its step and time, the pressure drop, the outlet mass flow and the emitted mass bit for
/// bit, `device/carriers` a row per frame with a point per carrier in the device (5 down to
/// 0 as they leave: an empty row, not a stale cloud, once they are gone), and `device/fines` a row
/// per frame with a point per fine in the device (series.csv's `fines_in_device`).
#[test]
fn the_recording_of_a_coupled_run_holds_its_series_and_the_carriers_and_fines_of_every_frame() {
    let dir = tempfile::tempdir().expect("temp dir");
    let mut sets: Vec<String> = SHORT_COUPLED.iter().map(|s| s.to_string()).collect();
    sets.extend(["output.rerun.enabled=true", "output.rerun.particle_interval_s=0.00025", "output.rerun.mesh_resolution_mm=1.0"].map(String::from));
    let case = manifest(COUPLED_CASE);
    let started = Instant::now();
    let o = dpisim(&["run", case.to_str().expect("utf-8 path"), "--out", dir.path().to_str().expect("utf-8 path")], &sets);
    assert!(o.status.success(), "dpisim run: {}", String::from_utf8_lossy(&o.stderr));
    let wall_s = started.elapsed().as_secs_f64();
    let summary = read_json(&dir.path().join("summary.json"));
    let series = read_series(&dir.path().join("series.csv"));
    assert_carriers_leave(&series, &summary);
    let rows = series["time_s"].len() as u64;
    assert_eq!([u64_of(&summary, "stream_rerun_frames_sent"), u64_of(&summary, "stream_rerun_frames_dropped")], [rows, 0]);
    assert_eq!(u64_of(&summary, "stream_rerun_particle_frames_sent"), rows, "carriers every frame");
    let rec = inspect(&dir.path().join("run.rrd"));
    for (name, column) in [
        ("pressure_drop_pa", "pressure_drop_pa"),
        ("outlet_mass_flow_kg_s", "outlet_mass_flow_kg_s"),
        ("emitted_mass_kg", "emitted_mass_kg"),
    ] {
        let s = &rec["series"][&format!("/series/{name}")];
        let steps: Vec<u64> = s["step"].as_array().expect("steps").iter().map(|k| k.as_u64().expect("step")).collect();
        assert_eq!(steps, (0..rows).collect::<Vec<_>>(), "{name}: a row per step, in order");
        let values: Vec<f64> = s["values"].as_array().expect("values").iter().map(|v| v.as_f64().expect("a value")).collect();
        assert_eq!(values, series[column], "{name}: series.csv's {column} bit for bit");
        for (k, t_ns) in s["sim_time_ns"].as_array().expect("times").iter().enumerate() {
            let t_ns = t_ns.as_i64().expect("sim_time") as f64;
            assert!((t_ns - series["time_s"][k] * 1e9).abs() <= 0.5, "{name} step {k}: sim_time {t_ns} ns vs {} s", series["time_s"][k]);
        }
    }
    let carriers = &rec["carriers"];
    let steps: Vec<u64> = carriers["step"].as_array().expect("steps").iter().map(|k| k.as_u64().expect("step")).collect();
    assert_eq!(steps, (0..rows).collect::<Vec<_>>(), "a carriers row per frame");
    let points: Vec<f64> = carriers["points"].as_array().expect("points").iter().map(|n| n.as_u64().expect("a count") as f64).collect();
    assert_eq!(points, series["particles"], "a point per carrier in the device, per row");
    let fines = &rec["fines"];
    let steps: Vec<u64> = fines["step"].as_array().expect("fines steps").iter().map(|k| k.as_u64().expect("step")).collect();
    assert_eq!(steps, (0..rows).collect::<Vec<_>>(), "a fines row per frame");
    let fine_points: Vec<f64> = fines["points"].as_array().expect("points").iter().map(|n| n.as_u64().expect("a count") as f64).collect();
    assert_eq!(fine_points, series["fines_in_device"], "a point per fine in the device, per row");
    let events: Vec<Value> = rec["events"].as_array().unwrap().iter().map(|e| serde_json::from_str(e["text"].as_str().unwrap()).expect("JSON event")).collect();
    let names: Vec<&str> = events.iter().map(|e| e["event"].as_str().unwrap_or("?")).collect();
    assert_eq!(names, ["dose_protector_opened", "run_finished"], "{events:?}");
    eprintln!("coupled run recorded to run.rrd: {rows} rows, carriers {points:?}; {wall_s:.1} s wall");
}

/// Fines alone (the short coupled run with the carriers off): `device/fines` still gets a row per
/// particle frame with a point per fine in the device, and no `device/carriers` entity exists.
#[test]
fn the_recording_of_a_fines_only_run_holds_the_fines_of_every_frame() {
    let dir = tempfile::tempdir().expect("temp dir");
    let mut sets: Vec<String> = SHORT_COUPLED.iter().filter(|s| !s.starts_with("carriers.")).map(|s| s.to_string()).collect();
    sets.extend(["carriers.enabled=false", "output.rerun.enabled=true", "output.rerun.particle_interval_s=0.00025", "output.rerun.mesh_resolution_mm=1.0"].map(String::from));
    let case = manifest(COUPLED_CASE);
    let o = dpisim(&["run", case.to_str().expect("utf-8 path"), "--out", dir.path().to_str().expect("utf-8 path")], &sets);
    assert!(o.status.success(), "dpisim run: {}", String::from_utf8_lossy(&o.stderr));
    let series = read_series(&dir.path().join("series.csv"));
    let rows = series["time_s"].len() as u64;
    let rec = inspect(&dir.path().join("run.rrd"));
    assert!(rec["carriers"].is_null(), "no carriers entity: {}", rec["carriers"]);
    let fines = &rec["fines"];
    let steps: Vec<u64> = fines["step"].as_array().expect("fines steps").iter().map(|k| k.as_u64().expect("step")).collect();
    assert_eq!(steps, (0..rows).collect::<Vec<_>>(), "a fines row per frame");
    let points: Vec<f64> = fines["points"].as_array().expect("points").iter().map(|n| n.as_u64().expect("a count") as f64).collect();
    assert_eq!(points, series["fines_in_device"], "a point per fine in the device, per row");
    assert!(points.iter().any(|n| *n > 0.0), "the fines are in the device: {points:?}");
}

/// The rerun CLI receiving on a loopback port, writing what it gets to a file.
struct Receiver {
    child: Child,
    file: PathBuf,
}

impl Receiver {
    fn start(port: u16, file: PathBuf) -> Receiver {
        let child = Command::new(rerun_cli())
            .args(["--bind", "127.0.0.1", "--port", &port.to_string(), "--save"])
            .arg(&file)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("the rerun CLI starts");
        let started = Instant::now();
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(started.elapsed() < Duration::from_secs(30), "rerun --save did not listen on 127.0.0.1:{port} within 30 s");
            std::thread::sleep(Duration::from_millis(50));
        }
        Receiver { child, file }
    }

    /// Ctrl-C (the CLI's documented stop) once the file has stopped growing; then what it wrote.
    fn stop(mut self) -> Value {
        let mut size = 0;
        let started = Instant::now();
        loop {
            std::thread::sleep(Duration::from_millis(300));
            let now = std::fs::metadata(&self.file).map(|m| m.len()).unwrap_or(0);
            if now > 0 && now == size || started.elapsed() > Duration::from_secs(20) {
                break;
            }
            size = now;
        }
        let _ = Command::new("kill").args(["-INT", &self.child.id().to_string()]).status();
        // What it received is on disk already (the CLI writes as it receives); Ctrl-C only adds
        // the footer. Killed if it has not stopped within 5 s.
        let started = Instant::now();
        while matches!(self.child.try_wait(), Ok(None)) && started.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        inspect(&self.file)
    }
}

impl Drop for Receiver {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

#[test]
fn a_live_viewer_receives_every_frame_the_live_sink_sent() {
    let port = std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).expect("a free loopback port").port();
    let dir = tempfile::tempdir().expect("temp dir");
    let receiver = Receiver::start(port, dir.path().join("live.rrd"));
    let out = dir.path().join("run");
    let o = drop_run(&out, &[format!("output.rerun.connect=127.0.0.1:{port}")]);
    assert!(o.status.success(), "dpisim run: {}", String::from_utf8_lossy(&o.stderr));
    let live = receiver.stop();
    let summary = read_json(&out.join("summary.json"));
    let series = read_series(&out.join("series.csv"));
    // The file is lossless whatever the viewer does; the live stream sends what its queue took.
    assert_recording_of_the_drop(&inspect(&out.join("run.rrd")), &series, &summary, "rerun", true);
    assert_recording_of_the_drop(&live, &series, &summary, "rerun_viewer", false);
    assert_eq!(
        u64_of(&summary, "stream_rerun_viewer_frames_sent") + u64_of(&summary, "stream_rerun_viewer_frames_dropped"),
        series["time_s"].len() as u64,
        "every frame is either sent live or counted as dropped"
    );
}

fn assert_refused_before_computing(o: &Output, out: &Path, must_name: &[&str]) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && o.status.code() != Some(101), "refused with an error, not a panic: {err}");
    for name in must_name {
        assert!(err.contains(name), "the message names {name}: {err}");
    }
    assert!(!out.join("series.csv").exists(), "nothing computed: no series.csv ({err})");
}

#[test]
fn a_recording_that_cannot_be_created_stops_the_run_before_it_computes() {
    let dir = tempfile::tempdir().expect("temp dir");
    // A folder where the file should go: File::create fails whoever runs the test (also root).
    std::fs::create_dir(dir.path().join("run.rrd")).expect("mkdir");
    let o = drop_run(dir.path(), &[]);
    assert_refused_before_computing(&o, dir.path(), &["run.rrd", "rerun"]);
}

#[test]
fn a_connect_address_without_a_viewer_or_malformed_is_refused_by_name() {
    // A loopback port that was free a moment ago: nothing answers there.
    let port = std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).expect("a free loopback port").port();
    for (address, why) in [(format!("127.0.0.1:{port}"), "no rerun viewer answers"), ("127.0.0.1".to_string(), "HOST:PORT")] {
        let dir = tempfile::tempdir().expect("temp dir");
        let o = drop_run(dir.path(), &[format!("output.rerun.connect={address}")]);
        assert_refused_before_computing(&o, dir.path(), &["output.rerun.connect", &address, why]);
    }
}

/// A fluid scene's section PNGs are in the recording as images, byte for byte: one row per file
/// written, on `fluid/sections/<field>`, at the time in the file's name (`t<ms>ms_<field>.png`,
/// written with 4 decimals of a millisecond: 50 ns), and the blueprint gets a tab per field.
#[test]
fn the_recording_holds_each_fluid_section_png_byte_for_byte_at_its_time() {
    let dir = tempfile::tempdir().expect("temp dir");
    let case = crate::fluid_scene::short_case(dir.path());
    let out = dir.path().join("out");
    let sets = ["output.rerun.enabled=true", "output.rerun.mesh_resolution_mm=1.0", "output.section_interval_s=0.0005"].map(String::from);
    let o = dpisim(&["run", case.to_str().unwrap(), "--out", out.to_str().unwrap()], &sets);
    assert!(o.status.success(), "dpisim run: {}", String::from_utf8_lossy(&o.stderr));
    let rec = inspect(&out.join("run.rrd"));
    let mut files: Vec<PathBuf> = std::fs::read_dir(out.join("sections")).expect("sections/").map(|e| e.expect("entry").path()).collect();
    files.sort();
    assert!(files.len() >= 10, "at least two section times of five fields: {files:?}");
    for field in ["speed", "axial", "tangential", "radial", "pressure"] {
        let mine: Vec<&PathBuf> = files.iter().filter(|f| f.to_str().unwrap().ends_with(&format!("_{field}.png"))).collect();
        let entity = format!("/fluid/sections/{field}");
        let img = &rec["images"][&entity];
        let hashes = strings(&img["sha256"]);
        assert_eq!(hashes.len(), mine.len(), "{entity}: one image per PNG written: {img}");
        for ((png, hash), t_ns) in mine.iter().zip(&hashes).zip(img["sim_time_ns"].as_array().unwrap()) {
            use sha2::Digest;
            let want = format!("{:x}", sha2::Sha256::digest(std::fs::read(png).expect("png")));
            assert_eq!(*hash, want, "{entity}: {} byte for byte", png.display());
            let name = png.file_name().unwrap().to_str().unwrap();
            let ms: f64 = name[1..name.find("ms_").unwrap()].parse().expect("time in the name");
            let t_ns = t_ns.as_i64().expect("sim_time") as f64;
            assert!((t_ns - ms * 1e6).abs() <= 50.0 + 0.5, "{entity}: {name} logged at {t_ns} ns");
        }
        assert!(img["media_type"].as_array().unwrap().iter().all(|m| m == "image/png"), "{entity}: PNG media type");
    }
    assert_eq!(rec["blueprints"].as_array().map(Vec::len), Some(1));
}
