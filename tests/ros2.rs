//! ROS 2 over DDS with a real peer (DESIGN.md §7): a Python process using Eclipse Cyclone DDS
//! (`cyclonedds` package, viz/ros2_peer.py: loopback interface only, multicast off, 127.0.0.1 as
//! its only peer) defines the ROS 2 types by their DDS names (`std_msgs::msg::dds_::Float64_`,
//! `sensor_msgs::msg::dds_::PointCloud2_`, ...) and talks to what dpisim's RustDDS participant
//! (also loopback only) publishes or subscribes.
//!
//! Contract:
//! - every `/dpisim/pressure_drop` sample the peer receives is, bit for bit, the
//!   `pressure_drop_pa` of a series.csv row, in row order (DDS carries no step number, so the
//!   samples are matched to rows as an in-order subsequence; CSV prints the shortest round-trip
//!   decimal, so equality is exact); the `/dpisim/flow_rate` sample of the same frame is that
//!   row's L/min in m^3/s (one division: 1e-12 relative); of a drive-only run's thousands of
//!   frames a second the sink sends at least 8 and the peer receives at least 8, never more than
//!   were sent (a Python reader on two loaded cores falls behind); exactly one dose-protector
//!   event with summary.json's time, `run_finished` last;
//! - the `/dpisim/particles` clouds of a DEM run decode, from their own field table, to the
//!   particle of the run: stamp = a series.csv time, speed = sqrt(2 KE / m) from that row's
//!   kinetic energy and the bed mass (relative 1e-6: the FLOAT32 rounding, 6e-8, with margin),
//!   and the last cloud's position is particles.csv's, as FLOAT32;
//! - a short coupled run (tests/common.rs `SHORT_COUPLED`, ~0.2 s of solver per frame: nothing
//!   dropped) reaches the peer whole: every row's pressure drop, outlet mass flow and emitted
//!   mass, series.csv's bit for bit in row order, and a cloud per row (by its stamp) with a point
//!   per carrier in the device;
//! - flow-rate samples the Python peer publishes (`std_msgs/Float64MultiArray`, `[time_s,
//!   value]`) arrive through `spawn_input_source` as the same f64 values, in order, none lost
//!   or added; a malformed sample (three values) arrives as an `Err` naming the topic, in its
//!   place;
//! - the control services `/dpisim/pause`, `/dpisim/status`, `/dpisim/stop`, `/dpisim/resume`
//!   (`std_srvs/srv/Trigger`, rmw_cyclonedds request/reply mapping) called by the Python peer on
//!   a running DEM run: `resume` of a running run is refused (success false, naming the command
//!   and the state), `pause` is accepted, two `status` calls 0.5 s apart report the same paused
//!   step and time (a paused run computes nothing), `stop` ends the run with
//!   `status = "stopped"`, `stop_reason = "control_stop"` and every output written, its last
//!   series.csv row at the paused time;
//! - a run whose drive comes live over DDS (`drive.profile.source = "ros2"`, the peer publishing
//!   eq. (A2) sampled every 5 ms) computes the same pressure-drop and flow-rate columns as the
//!   same samples given as a CSV profile, to 1e-9 relative: both interpolate linearly between the
//!   same f64 numbers (CSV text and CDR both carry them exactly), so only rounding may differ.
//!
//! Discovery takes a moment: every wait is bounded (the peer's readiness, the run's wait for
//! subscribers, the peer's wait for a matched reader) and fails with a message saying which.
//! Each test uses its own DDS domain (derived from the process id), so tests running at the same
//! time do not hear each other. These fail if a type name, field order, QoS or topic name changes
//! on one side only, if frames are lost or reordered, or if the participant leaves loopback when
//! the peer is confined to it. They need `python3 -m pip install cyclonedds==11.0.1` (.ci/run
//! does it); without it they fail, loudly.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde_json::Value;

use crate::common::{
    COUPLED_CASE, SHORT_COUPLED, assert_carriers_leave, assert_clouds_follow_the_carriers, json_lines, python, read_columns, repo,
    wait_for_success, wait_until_ready,
};


fn peer_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("viz/ros2_peer.py")
}

fn case(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("cases").join(name)
}

/// A DDS domain for one test: 100..=225 (the highest usable id is 232), from the process id, `k`
/// in 0..7 per test.
fn domain(k: u32) -> u16 {
    assert!(k < 7, "domain slot {k}: 0..7 per process");
    (100 + (std::process::id() % 18) * 7 + k) as u16
}

/// One DDS test at a time: a run, its Python peer and their discovery threads on two shared
/// cores; several at once starved a reader until its reliable writer gave up on repairs.
static DDS: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    DDS.lock().unwrap_or_else(|e| e.into_inner())
}

struct Peer {
    child: Child,
    out: PathBuf,
    _dir: tempfile::TempDir,
}

impl Peer {
    /// Starts viz/ros2_peer.py with `args` and waits (at most 60 s) for its readers or writer.
    fn start(args: &[&str]) -> Peer {
        let dir = tempfile::tempdir().expect("temp dir");
        let out = dir.path().join("received.jsonl");
        let ready = dir.path().join("ready");
        let mut child = Command::new(python())
            .arg(peer_script())
            .args(args)
            .arg("--out")
            .arg(&out)
            .arg("--ready")
            .arg(&ready)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("python3 runs (set DPISIM_PYTHON to choose the interpreter)");
        wait_until_ready(&mut child, &ready, "the Python DDS peer", "is cyclonedds==11.0.1 installed (python3 -m pip install cyclonedds==11.0.1)?", Duration::from_secs(60));
        Peer { child, out, _dir: dir }
    }

    /// Waits (at most 90 s) for the peer to exit successfully; what it wrote, one JSON per line.
    fn finish(self) -> Vec<Value> {
        wait_for_success(self.child, "the Python DDS peer", Duration::from_secs(90));
        // A publishing peer writes no records.
        if self.out.exists() { json_lines(&self.out) } else { Vec::new() }
    }
}

struct Run {
    dir: tempfile::TempDir,
    summary: Value,
    /// series.csv by column name.
    series: BTreeMap<String, Vec<f64>>,
}

fn dpisim_run(case: &Path, sets: &[String]) -> Run {
    let dir = tempfile::tempdir().expect("temp dir");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_dpisim"));
    cmd.arg("run").arg(case).arg("--out").arg(dir.path());
    for s in sets {
        cmd.args(["--set", s]);
    }
    let o = cmd.output().expect("dpisim runs");
    assert!(o.status.success(), "dpisim run failed: {}", String::from_utf8_lossy(&o.stderr));
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("summary.json")).expect("summary.json")).expect("json");
    let series = read_columns(&dir.path().join("series.csv"));
    Run { dir, summary, series }
}


fn u64_of(v: &Value, key: &str) -> u64 {
    v[key].as_u64().unwrap_or_else(|| panic!("summary.json has no integer '{key}': {v}"))
}

fn on<'a>(received: &'a [Value], topic: &str) -> Vec<&'a Value> {
    received.iter().filter(|r| r["topic"] == topic).map(|r| &r["value"]).collect()
}

/// The sets that switch the sink on for domain `d`, waiting up to 30 s for the peer's readers.
fn ros2_sets(d: u16) -> Vec<String> {
    vec![
        "stream.ros2.enabled=true".into(),
        format!("stream.ros2.domain_id={d}"),
        "stream.ros2.loopback_only=true".into(),
        "stream.ros2.wait_for_subscribers_s=30".into(),
    ]
}

/// Row indices of series `column` matching `values` as an in-order subsequence (exact f64).
fn rows_of(values: &[f64], column: &[f64], what: &str) -> Vec<usize> {
    let mut rows = Vec::with_capacity(values.len());
    let mut next = 0;
    for (k, v) in values.iter().enumerate() {
        let found = column[next..].iter().position(|c| c == v).map(|i| next + i);
        let row = found.unwrap_or_else(|| panic!("{what} sample {k} = {v} is no series.csv row at or after row {next}"));
        rows.push(row);
        next = row + 1;
    }
    rows
}

fn listen_args(d: u16) -> Vec<String> {
    vec!["listen".into(), "--domain".into(), d.to_string(), "--timeout".into(), "60".into()]
}

#[test]
fn ros2_peer_receives_an_ordered_exact_subset_of_the_pressure_drop_series_under_overload() {
    let _dds = one_at_a_time();
    let d = domain(0);
    let args = listen_args(d);
    let peer = Peer::start(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let run = dpisim_run(&case("lumped_60lpm_0.3s.toml"), &ros2_sets(d));
    let received = peer.finish();

    let frames = run.series["time_s"].len() as u64;
    let sent = u64_of(&run.summary, "stream_ros2_frames_sent");
    let dropped = u64_of(&run.summary, "stream_ros2_frames_dropped");
    assert_eq!(u64_of(&run.summary, "stream_ros2_write_errors"), 0, "{}", run.summary);
    assert!(sent + dropped >= frames, "every frame accounted for: sent {sent} + dropped {dropped} vs {frames}");

    let pressure: Vec<f64> = on(&received, "/dpisim/pressure_drop").iter().map(|v| v.as_f64().expect("a number")).collect();
    let flow: Vec<f64> = on(&received, "/dpisim/flow_rate").iter().map(|v| v.as_f64().expect("a number")).collect();
    let n = pressure.len() as u64;
    // Every frame sent carries the scalars (except a final events-only flush). A stream may lose
    // samples under load (DESIGN §7; a drive-only run writes thousands of frames a second and a
    // Python reader on two loaded cores falls behind), so what arrives must be a subset, in order
    // and exact (checked below), and some must arrive.
    assert!(sent >= 8, "the sink sent frames: {sent} of {frames}");
    assert!(n <= sent, "no sample invented: {n} received of {sent} sent");
    assert!(n >= 8, "frames went out and arrived: {n} of {sent}");
    rows_of(&pressure, &run.series["pressure_drop_pa"], "pressure_drop");
    // The flow rates likewise (each topic may lose its own samples): an in-order subsequence of
    // the rows' L/min in m^3/s (one division: 1e-12 relative).
    assert!(flow.len() as u64 <= sent && flow.len() >= 8, "flow_rate samples: {} of {sent}", flow.len());
    let mut next = 0;
    for (k, q) in flow.iter().enumerate() {
        let hit = run.series["flow_rate_lpm"][next..].iter().position(|lpm| (q - lpm / 60_000.0).abs() <= 1e-12 * q.abs().max(1e-30));
        next += hit.unwrap_or_else(|| panic!("flow_rate sample {k} = {q} m^3/s is no series.csv row at or after row {next}")) + 1;
    }
    eprintln!("{frames} frames: {sent} sent, {dropped} dropped by the channel, {n} received");

    let events = on(&received, "/dpisim/events");
    let opened: Vec<_> = events.iter().filter(|e| e["event"] == "dose_protector_opened").collect();
    assert_eq!(opened.len(), 1, "one dose_protector_opened event: {events:?}");
    assert_eq!(opened[0]["time_s"], run.summary["dose_protector_time_s"], "event time vs summary.json");
    let last = events.last().expect("events arrived");
    assert_eq!(last["event"], "run_finished", "run_finished comes last: {events:?}");
    assert_eq!(last["step"].as_u64(), Some(u64_of(&run.summary, "drive_steps")));
}

#[test]
fn ros2_peer_decodes_the_particle_cloud_of_a_dem_run() {
    let _dds = one_at_a_time();
    let d = domain(1);
    let mut args = listen_args(d);
    // A scene with particles also publishes the outlet scalars (and waits for their readers).
    args.extend(["--scalars".into(), "pressure_drop,flow_rate,inhaled_volume,outlet_mass_flow,emitted_mass".into()]);
    let peer = Peer::start(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let mut sets = ros2_sets(d);
    sets.extend(["case.end_time_s=0.02".to_string(), "stream.ros2.particle_rate_hz=1000".into()]);
    let run = dpisim_run(&case("dem_restitution_drop.toml"), &sets);
    let received = peer.finish();

    let sent = u64_of(&run.summary, "stream_ros2_frames_sent");
    let clouds = on(&received, "/dpisim/particles");
    // Output every 1 ms, clouds at 1000 Hz: every frame sent carries one (the flush aside).
    let n = clouds.len() as u64;
    assert!(n >= 1 && (n == sent || n + 1 == sent), "a cloud per frame sent: {n} of {sent}");
    let mass_kg = run.summary["bed_mass_mg"].as_f64().expect("bed_mass_mg") * 1e-6;
    let times = &run.series["time_s"];
    let energy = &run.series["kinetic_energy_j"];
    for (k, c) in clouds.iter().enumerate() {
        assert_eq!(c["frame_id"], "device");
        assert_eq!((c["height"].as_u64(), c["width"].as_u64(), c["point_step"].as_u64()), (Some(1), Some(1), Some(36)));
        let names: Vec<&str> = c["fields"].as_array().unwrap().iter().map(|f| f["name"].as_str().unwrap()).collect();
        assert_eq!(names, ["x", "y", "z", "vx", "vy", "vz", "diameter", "speed", "id"]);
        let stamp = c["stamp_s"].as_f64().unwrap();
        let row = times.iter().position(|t| (t - stamp).abs() < 1e-9).unwrap_or_else(|| panic!("cloud {k}: stamp {stamp} is no series.csv time"));
        let p = &c["points"][0];
        assert_eq!(p["id"].as_u64(), Some(0));
        assert_eq!(p["diameter"].as_f64(), Some(300e-6_f32 as f64));
        let speed = (2.0 * energy[row] / mass_kg).sqrt();
        let got = p["speed"].as_f64().unwrap();
        assert!((got - speed).abs() <= 1e-6 * speed + 1e-12, "cloud {k} (t = {stamp}): speed {got} vs sqrt(2 KE / m) = {speed}");
    }
    // The outlet scalars of the same frames: the drop stays in the cup, nothing is emitted; each
    // sample is a series.csv row's value, in order.
    let emitted: Vec<f64> = on(&received, "/dpisim/emitted_mass").iter().map(|v| v.as_f64().unwrap()).collect();
    let flow: Vec<f64> = on(&received, "/dpisim/outlet_mass_flow").iter().map(|v| v.as_f64().unwrap()).collect();
    assert!(!emitted.is_empty() && emitted.len() == flow.len(), "outlet samples: {} emitted, {} flow", emitted.len(), flow.len());
    rows_of(&emitted, &run.series["emitted_mass_kg"], "/dpisim/emitted_mass");
    rows_of(&flow, &run.series["outlet_mass_flow_kg_s"], "/dpisim/outlet_mass_flow");
    // The last cloud is the end state, written to particles.csv.
    let end = read_columns(&run.dir.path().join("particles.csv"));
    let last = &clouds.last().unwrap()["points"][0];
    assert!((clouds.last().unwrap()["stamp_s"].as_f64().unwrap() - 0.02).abs() < 1e-9, "the last cloud is at the end time");
    for axis in ["x", "y", "z"] {
        let expected = end[&format!("{axis}_m")][0] as f32 as f64;
        let got = last[axis].as_f64().unwrap();
        assert_eq!(got, expected, "end position {axis}: cloud vs particles.csv (id,x_m,y_m,z_m,diameter_m) as FLOAT32");
    }
}

/// The short coupled run (tests/common.rs `SHORT_COUPLED`: 17 frames, a cloud each at 4000 Hz):
/// a coupled frame takes the solver ~0.2 s, so nothing is dropped and, with reliable QoS and the
/// wait for the peer's readers, the peer gets every row: the pressure drop, the outlet mass flow
/// and the emitted mass equal to series.csv's columns bit for bit, in row order, and a cloud per
/// row (matched by its stamp) with a point per carrier in the device.
#[test]
fn ros2_peer_receives_every_frame_of_a_coupled_run_as_series_csv_has_it() {
    let _dds = one_at_a_time();
    let d = domain(6);
    let mut args = listen_args(d);
    args.extend(["--scalars".into(), "pressure_drop,flow_rate,inhaled_volume,outlet_mass_flow,emitted_mass".into()]);
    let peer = Peer::start(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let mut sets = ros2_sets(d);
    sets.push("stream.ros2.particle_rate_hz=4000".into());
    sets.extend(SHORT_COUPLED.iter().map(|s| s.to_string()));
    let started = Instant::now();
    let run = dpisim_run(&repo(COUPLED_CASE), &sets);
    let wall_s = started.elapsed().as_secs_f64();
    let received = peer.finish();
    assert_carriers_leave(&run.series, &run.summary);
    let rows = run.series["time_s"].len() as u64;
    let stats = ["stream_ros2_frames_sent", "stream_ros2_frames_dropped", "stream_ros2_write_errors", "stream_ros2_particle_frames_sent"];
    assert_eq!(stats.map(|k| u64_of(&run.summary, k)), [rows, 0, 0, rows], "{}", run.summary);
    for (topic, column) in [
        ("/dpisim/pressure_drop", "pressure_drop_pa"),
        ("/dpisim/outlet_mass_flow", "outlet_mass_flow_kg_s"),
        ("/dpisim/emitted_mass", "emitted_mass_kg"),
    ] {
        let got: Vec<f64> = on(&received, topic).iter().map(|v| v.as_f64().expect("a number")).collect();
        assert_eq!(got, run.series[column], "{topic}: every row, series.csv's {column} bit for bit");
    }
    let times = &run.series["time_s"];
    let clouds: Vec<(usize, &Value)> = on(&received, "/dpisim/particles")
        .into_iter()
        .map(|c| {
            let stamp = c["stamp_s"].as_f64().expect("stamp");
            (times.iter().position(|t| (t - stamp).abs() < 1e-9).unwrap_or_else(|| panic!("stamp {stamp} is no series.csv time")), c)
        })
        .collect();
    assert_eq!(clouds.iter().map(|(k, _)| *k).collect::<Vec<_>>(), (0..rows as usize).collect::<Vec<_>>(), "a cloud per row, in order");
    assert_clouds_follow_the_carriers(&clouds, &run.series, &run.summary);
    let events = on(&received, "/dpisim/events");
    let names: Vec<&str> = events.iter().map(|e| e["event"].as_str().unwrap_or("?")).collect();
    assert_eq!(names, ["dose_protector_opened", "run_finished"], "{events:?}");
    assert_eq!(events[1]["step"].as_u64(), Some(u64_of(&run.summary, "drive_steps")));
    eprintln!("coupled run over DDS: {rows} frames, {} clouds of {:?} carriers; {wall_s:.1} s wall (discovery included)", clouds.len(), run.series["particles"]);
}

#[test]
fn ros2_input_source_receives_the_samples_a_python_peer_publishes() {
    let _dds = one_at_a_time();
    use dpisim::case::Ros2Config;
    use dpisim::io::sinks::ros2::{INPUT_FLOW_RATE_TOPIC, spawn_input_source};

    let d = domain(2);
    let cfg = Ros2Config { domain_id: d, loopback_only: true, ..Default::default() };
    let (tx, rx) = mpsc::channel::<Result<(f64, f64), String>>();
    let source = spawn_input_source(&cfg, INPUT_FLOW_RATE_TOPIC, tx).expect("the DDS input source starts");
    // A breath's first 0.5 s at 100 Hz: values not round in binary, so any conversion shows.
    let samples: Vec<[f64; 2]> = (0..50).map(|i| [i as f64 * 0.01, 60.0 * (i as f64 * 0.031).sin().abs()]).collect();
    let bad_at = 25;
    let mut published: Vec<Value> = samples.iter().map(|s| serde_json::json!(s)).collect();
    published.insert(bad_at, serde_json::json!([0.25, 1.0, 2.0]));
    let list = serde_json::to_string(&published).unwrap();
    let domain = d.to_string();
    let peer = Peer::start(&["publish", "--domain", &domain, "--timeout", "45", "--topic", INPUT_FLOW_RATE_TOPIC, "--samples", &list]);

    let mut got = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    while got.len() < published.len() {
        let left = deadline.saturating_duration_since(Instant::now());
        match rx.recv_timeout(left) {
            Ok(s) => got.push(s),
            Err(_) => panic!("{} of {} samples arrived within 60 s: {got:?}", got.len(), published.len()),
        }
    }
    peer.finish(); // it exits 0 only once every sample was acknowledged
    // Nothing more arrives: no duplicates.
    assert!(rx.recv_timeout(Duration::from_millis(300)).is_err(), "no extra sample");
    source.stop();
    let err = got.remove(bad_at).expect_err("the three-value sample is refused");
    assert!(err.contains(INPUT_FLOW_RATE_TOPIC) && err.contains("[time_s, value]"), "{err}");
    let ok: Vec<(f64, f64)> = got.into_iter().map(|s| s.expect("a well-formed sample")).collect();
    let expected: Vec<(f64, f64)> = samples.iter().map(|s| (s[0], s[1])).collect();
    assert_eq!(ok, expected, "the same values, in order");
}

#[test]
fn ros2_input_publisher_feeds_the_input_source() {
    let _dds = one_at_a_time();
    use dpisim::case::Ros2Config;
    use dpisim::io::sinks::ros2::{InputPublisher, spawn_input_source};

    let cfg = Ros2Config { domain_id: domain(3), loopback_only: true, ..Default::default() };
    let topic = "/dpisim/input/pressure_drop";
    let (tx, rx) = mpsc::channel::<Result<(f64, f64), String>>();
    let source = spawn_input_source(&cfg, topic, tx).expect("input source");
    let feed = InputPublisher::open(&cfg, topic).expect("input publisher");
    assert!(feed.wait_for_subscriber(Duration::from_secs(30)), "the source's subscription was not discovered within 30 s");
    let samples: Vec<(f64, f64)> = (0..20).map(|i| (i as f64 * 0.05, 1000.0 + i as f64 * 3.7)).collect();
    for (t, v) in &samples {
        feed.publish(*t, *v).expect("published");
    }
    let mut got = Vec::new();
    while got.len() < samples.len() {
        match rx.recv_timeout(Duration::from_secs(30)) {
            Ok(s) => got.push(s.expect("well formed")),
            Err(_) => panic!("{} of {} samples arrived: {got:?}", got.len(), samples.len()),
        }
    }
    feed.finish();
    source.stop();
    assert_eq!(got, samples);
}

#[test]
fn ros2_case_keys_are_checked_by_name() {
    let _dds = one_at_a_time();
    for (set, key) in [
        ("stream.ros2.particle_rate_hz=-5", "stream.ros2.particle_rate_hz"),
        ("stream.ros2.wait_for_subscribers_s=-1", "stream.ros2.wait_for_subscribers_s"),
        ("stream.ros2.domain_id=300", "stream.ros2.domain_id"),
        ("stream.ros2.domain=3", "domain"),
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_dpisim"))
            .arg("check")
            .arg(case("lumped_60lpm_0.3s.toml"))
            .args(["--set", set])
            .output()
            .expect("dpisim runs");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && o.status.code() != Some(101), "{set}: refused, no panic: {err}");
        assert!(err.contains(key), "{set}: the message names {key}: {err}");
    }
}

#[test]
fn ros2_peer_drives_a_live_run_like_the_same_csv_profile() {
    let _dds = one_at_a_time();
    let d = domain(4);
    // eq. (A2) of the lumped case (60 L/min, 0.3 s) every 5 ms to its end time, 1.4 s.
    let loaded = dpisim::case::load(&case("lumped_60lpm_0.3s.toml"), &[]).expect("the lumped case");
    let drive = dpisim::profile::build(&loaded.case.drive, &loaded.base_dir).expect("its drive");
    let samples: Vec<(f64, f64)> = (0..=280).map(|k| k as f64 * 0.005).map(|t| (t, drive.pressure_drop_pa(t))).collect();

    let sets: Vec<String> = vec![
        "drive.profile.source=ros2".into(),
        format!("stream.ros2.domain_id={d}"),
        // DDS discovery of the peer takes a few seconds before its first sample.
        "drive.profile.timeout_s=30".into(),
    ];
    let live = std::thread::spawn(move || dpisim_run(&case("lumped_live_input.toml"), &sets));
    let list = serde_json::to_string(&samples.iter().map(|(t, v)| [*t, *v]).collect::<Vec<_>>()).unwrap();
    let domain = d.to_string();
    let peer = Peer::start(&["publish", "--domain", &domain, "--timeout", "60", "--topic", "/dpisim/input/pressure_drop", "--samples", &list]);
    peer.finish();
    let live = live.join().expect("the live run");
    assert_eq!(live.summary["status"], "completed", "{}", live.summary);
    assert_eq!(u64_of(&live.summary, "input_samples_accepted"), samples.len() as u64);

    let csv_dir = tempfile::tempdir().expect("temp dir");
    let csv = csv_dir.path().join("profile.csv");
    dpisim::profile::write_csv(&csv, dpisim::profile::CsvUnit::PressureDropPa, &samples).expect("profile.csv");
    let csv_case = csv_dir.path().join("csv_case.toml");
    let text = format!(
        "[case]\nname = \"csv\"\nend_time_s = 1.4\n[drive.profile]\nkind = \"csv\"\npath = \"{}\"\n\
         [fluid]\nenabled = false\n[carriers]\nenabled = false\n[fines]\nenabled = false\n[output]\ninterval_s = 0.001\n",
        csv.display()
    );
    std::fs::write(&csv_case, text).expect("csv case");
    let reference = dpisim_run(&csv_case, &[]);
    assert_eq!(live.series["time_s"], reference.series["time_s"]);
    for name in ["pressure_drop_pa", "flow_rate_lpm"] {
        for (i, (a, b)) in live.series[name].iter().zip(&reference.series[name]).enumerate() {
            assert!((a - b).abs() <= 1e-9 * b.abs().max(1.0), "{name} at row {i}: live {a} vs csv {b}");
        }
    }
}

#[test]
fn ros2_control_services_pause_report_and_stop_a_running_run_with_outputs_written() {
    let _dds = one_at_a_time();
    let d = domain(5);
    let domain_arg = d.to_string();
    let peer = Peer::start(&["call", "--domain", &domain_arg, "--timeout", "120", "--commands", "resume,pause,status,status,stop", "--gap", "0.5"]);
    // A single carrier bouncing in the cup for up to 60 s of simulated time: far longer than
    // discovery and the calls take, so the run is still going when they come.
    let mut sets = ros2_sets(d);
    sets.retain(|s| !s.starts_with("stream.ros2.wait_for_subscribers_s"));
    sets.push("case.end_time_s=60".into());
    let run = std::thread::spawn(move || dpisim_run(&case("dem_restitution_drop.toml"), &sets));
    let replies = peer.finish();
    let run = run.join().expect("the run thread");

    let services: Vec<&str> = replies.iter().map(|r| r["service"].as_str().unwrap()).collect();
    assert_eq!(services, ["/dpisim/resume", "/dpisim/pause", "/dpisim/status", "/dpisim/status", "/dpisim/stop"], "{replies:?}");
    let (resume, pause, status, later, stop) = (&replies[0], &replies[1], &replies[2]["status"], &replies[3]["status"], &replies[4]);
    assert_eq!(resume["success"], false, "resume of a running run is refused: {resume}");
    let why = resume["message"].as_str().unwrap();
    assert!(why.contains("'resume'") && why.contains("running"), "the refusal names the command and the state: {why}");
    assert_eq!(pause["success"], true, "{pause}");
    assert_eq!((pause["status"]["command"].as_str(), pause["status"]["state"].as_str()), (Some("pause"), Some("paused")));
    for s in [status, later] {
        assert_eq!((s["command"].as_str(), s["state"].as_str()), (Some("status"), Some("paused")), "{s}");
        assert_eq!(s["end_time_s"].as_f64(), Some(60.0));
        assert!(s["input"].is_null(), "no live input: {s}");
    }
    assert_eq!((later["step"].as_u64(), later["sim_time_s"].as_f64()), (status["step"].as_u64(), status["sim_time_s"].as_f64()), "the paused clock does not move");
    assert!(later["wall_time_s"].as_f64() > status["wall_time_s"].as_f64(), "wall time goes on while paused");
    assert_eq!((stop["success"].as_bool(), stop["status"]["state"].as_str()), (Some(true), Some("stopping")), "{stop}");

    assert_eq!(run.summary["status"], "stopped", "{}", run.summary);
    assert_eq!(run.summary["stop_reason"], "control_stop");
    let t = &run.series["time_s"];
    let paused_at = status["sim_time_s"].as_f64().unwrap();
    assert!(paused_at < 60.0, "stopped before the end time");
    assert_eq!(t.last().copied(), Some(paused_at), "the last series.csv row is the paused time");
    assert_eq!(u64_of(&run.summary, "drive_steps"), status["step"].as_u64().unwrap());
    for file in ["particles.csv", "crossings.csv", "bed.csv", "bed.png"] {
        assert!(run.dir.path().join(file).exists(), "{file} written");
    }
}
