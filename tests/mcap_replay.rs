//! The MCAP recording (`[output.mcap]`, src/io/sinks/mcap.rs) read back by the standard Python
//! packages (`mcap` 1.6.0 + `mcap-ros2-support` 0.6.0, through viz/mcap_dump.py: the CDR is
//! decoded from the ros2msg schemas in the file, not by dpisim's code), and `dpisim replay`
//! received by a real zenoh peer (viz/zenoh_subscriber.py, eclipse-zenoh 1.10.2, loopback only).
//!
//! Contract of the recording: profile `ros2`; one channel per topic with its ROS 2 type, message
//! encoding `cdr`, schema encoding `ros2msg`; a recording sink is lossless, so every series.csv
//! row has exactly one message on each scalar topic and on `/dpisim/status`, and the particle
//! topic has as many clouds as summary.json says were sent; values are equal to series.csv, bit
//! for bit for the pressure drop (both print the shortest round-trip decimal of the same f64),
//! within 1e-12 relative for the flow rate and the inhaled volume (one unit conversion: L/min,
//! L in the CSV; m^3/s, m^3 on the topic); log_time is the simulated time in ns. A DEM scene
//! also records `/dpisim/outlet_mass_flow` and `/dpisim/emitted_mass`, one per row, equal to
//! series.csv bit for bit (a drive-only recording has no such channels). A short coupled run
//! (tests/common.rs `SHORT_COUPLED`) records the same, and a cloud per row at its time with a point
//! per carrier in the device (5 down to 0 as they leave through the outlet).
//!
//! Contract of the replay: the peer receives the pressure drop of every frame, equal bit for bit
//! to series.csv, with the step and time attachments of the live run; replayed status and
//! particle clouds equal the recorded ones, and a replayed DEM run's `outlet/emitted_mass` reaches
//! the peer once per frame, equal to series.csv (a cloud's `speed` within 1 f32 ulp: replay recomputes
//! it from the f32 velocity); at `--speed 0.5` the 0.3 s recording spans 0.6 s of wall time at
//! the peer, within -0.05 s (network delay of the first sample larger than of the last) and
//! +0.2 s (sleep overshoot and scheduling on a loaded, shared 2-core machine; deadlines are
//! absolute, so overshoot does not accumulate). A missing folder, a folder without run.mcap,
//! and a truncated or corrupt run.mcap are refused with the path named and a non-zero exit, no
//! panic.
//!
//! These fail if a channel, type or schema is wrong, if a frame is lost or duplicated in the file,
//! if the replay mislabels, drops or reorders frames, or if it does not pace. They need the
//! Python packages that .ci/run installs; without them they fail, loudly.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::Duration;

use serde_json::Value;

use crate::common::{
    COUPLED_CASE, SHORT_COUPLED, assert_carriers_leave, assert_clouds_follow_the_carriers, json_lines, python, read_columns, repo,
    wait_for_success, wait_until_ready,
};

fn dpisim() -> Command {
    Command::new(env!("CARGO_BIN_EXE_dpisim"))
}

/// A finished run: its folder, summary.json and series.csv by column.
struct Run {
    dir: tempfile::TempDir,
    summary: Value,
    series: BTreeMap<String, Vec<f64>>,
}

impl Run {
    fn column(&self, name: &str) -> &[f64] {
        self.series.get(name).unwrap_or_else(|| panic!("series.csv has no column '{name}'"))
    }

    fn u64(&self, key: &str) -> u64 {
        self.summary[key].as_u64().unwrap_or_else(|| panic!("summary.json has no integer '{key}': {}", self.summary))
    }
}

fn run(case: &str, sets: &[&str]) -> Run {
    let dir = tempfile::tempdir().expect("temp dir");
    let mut cmd = dpisim();
    cmd.arg("run").arg(repo(case)).arg("--out").arg(dir.path()).args(["--set", "output.mcap.enabled=true"]);
    for s in sets {
        cmd.args(["--set", s]);
    }
    let o = cmd.output().expect("dpisim runs");
    assert!(o.status.success(), "dpisim run failed: {}", String::from_utf8_lossy(&o.stderr));
    let summary = serde_json::from_str(&std::fs::read_to_string(dir.path().join("summary.json")).expect("summary.json")).expect("json");
    let series = read_columns(&dir.path().join("series.csv"));
    Run { dir, summary, series }
}

/// The recording as the Python mcap packages decode it (viz/mcap_dump.py).
fn dump(mcap: &Path) -> Value {
    let o = Command::new(python()).arg(repo("viz/mcap_dump.py")).arg(mcap).output().expect("python3 runs");
    assert!(
        o.status.success(),
        "viz/mcap_dump.py failed — are mcap==1.6.0 and mcap-ros2-support==0.6.0 installed (.ci/run)? {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("one JSON object")
}

fn messages<'a>(dump: &'a Value, topic: &str) -> &'a [Value] {
    dump["messages"][topic].as_array().unwrap_or_else(|| panic!("no topic {topic} in the recording"))
}

fn values(dump: &Value, topic: &str) -> Vec<f64> {
    messages(dump, topic).iter().map(|m| m["value"].as_f64().expect("a Float64")).collect()
}

fn time_ns(t_s: f64) -> u64 {
    (t_s * 1e9).round() as u64
}

fn assert_relative(found: f64, expected: f64, rel: f64, what: &str) {
    assert!((found - expected).abs() <= rel * expected.abs(), "{what}: {found} vs {expected}");
}

const SCALARS: [&str; 3] = ["/dpisim/pressure_drop", "/dpisim/flow_rate", "/dpisim/inhaled_volume"];
/// The scalars a scene with particles adds.
const OUTLET_SCALARS: [&str; 2] = ["/dpisim/outlet_mass_flow", "/dpisim/emitted_mass"];

/// Topics, types, encodings and counts of a recording of `run` with `clouds` particle frames
/// (a scene with particles when `clouds > 0`: the outlet scalars too, one per row).
fn assert_layout(d: &Value, run: &Run, clouds: u64) {
    assert_eq!(d["profile"], "ros2");
    let channels = d["channels"].as_object().expect("channels");
    let types: BTreeMap<&str, &str> = channels.iter().map(|(t, c)| (t.as_str(), c["schema"].as_str().unwrap())).collect();
    let mut expected = BTreeMap::from([
        ("/dpisim/status", "dpisim_msgs/msg/Status"),
        ("/dpisim/pressure_drop", "std_msgs/msg/Float64"),
        ("/dpisim/flow_rate", "std_msgs/msg/Float64"),
        ("/dpisim/inhaled_volume", "std_msgs/msg/Float64"),
        ("/dpisim/particles", "sensor_msgs/msg/PointCloud2"),
        ("/dpisim/events", "std_msgs/msg/String"),
    ]);
    let outlet: &[&str] = if clouds > 0 { &OUTLET_SCALARS } else { &[] };
    expected.extend(outlet.iter().map(|t| (*t, "std_msgs/msg/Float64")));
    assert_eq!(types, expected);
    for (topic, c) in channels {
        assert_eq!(c["message_encoding"], "cdr", "{topic}");
        assert_eq!(c["count"], c["summary_count"], "{topic}: messages read vs the summary's statistics");
        let seq: Vec<u64> = messages(d, topic).iter().map(|m| m["sequence"].as_u64().unwrap()).collect();
        assert_eq!(seq, (0..seq.len() as u64).collect::<Vec<_>>(), "{topic}: sequence numbers");
    }
    for (name, s) in d["schemas"].as_object().expect("schemas") {
        assert_eq!(s["encoding"], "ros2msg", "{name}");
    }
    let rows = run.column("time_s").len() as u64;
    assert_eq!(run.u64("stream_mcap_frames_sent"), rows, "the recording sink got every frame");
    assert_eq!((run.u64("stream_mcap_frames_dropped"), run.u64("stream_mcap_write_errors")), (0, 0));
    for topic in ["/dpisim/status"].iter().chain(&SCALARS).chain(outlet) {
        assert_eq!(channels[*topic]["count"].as_u64(), Some(rows), "{topic}: one message per series.csv row");
    }
    assert_eq!(channels["/dpisim/particles"]["count"].as_u64(), Some(clouds));
    assert_eq!(run.u64("stream_mcap_particle_frames_sent"), clouds, "clouds recorded vs summary.json");
    let meta = &d["metadata"]["dpisim"];
    assert_eq!(meta["case_name"], run.summary["case_name"]);
}

/// Status, scalars and events of the recording against series.csv and summary.json.
fn assert_values(d: &Value, run: &Run) {
    let t = run.column("time_s");
    let status = messages(d, "/dpisim/status");
    for (k, s) in status.iter().enumerate() {
        assert_eq!(s["log_time"].as_u64(), Some(time_ns(t[k])), "status {k}: log_time = simulated time in ns");
        assert_eq!(s["publish_time"], s["log_time"]);
        assert_eq!(s["value"]["sim_time_s"].as_f64(), Some(t[k]));
        assert_eq!(s["value"]["step"].as_u64(), Some(k as u64));
    }
    for topic in SCALARS {
        let times: Vec<u64> = messages(d, topic).iter().map(|m| m["log_time"].as_u64().unwrap()).collect();
        assert_eq!(times, t.iter().map(|t| time_ns(*t)).collect::<Vec<_>>(), "{topic}: one message per row, at its time");
    }
    assert_eq!(values(d, "/dpisim/pressure_drop"), run.column("pressure_drop_pa"), "pressure drop vs series.csv, exact");
    for (k, (q, q_lpm)) in values(d, "/dpisim/flow_rate").iter().zip(run.column("flow_rate_lpm")).enumerate() {
        assert_relative(*q, q_lpm / 60_000.0, 1e-12, &format!("flow rate row {k}"));
    }
    for (k, (v, v_l)) in values(d, "/dpisim/inhaled_volume").iter().zip(run.column("inhaled_volume_l")).enumerate() {
        assert_relative(*v, v_l / 1000.0, 1e-12, &format!("inhaled volume row {k}"));
    }
    let events: Vec<Value> =
        messages(d, "/dpisim/events").iter().map(|m| serde_json::from_str(m["value"].as_str().unwrap()).unwrap()).collect();
    assert_eq!(events.len(), 2, "dose protector opened, run finished: {events:?}");
    assert_eq!(events[0]["event"], "dose_protector_opened");
    assert_eq!(events[0]["time_s"], run.summary["dose_protector_time_s"]);
    assert_eq!(events[1]["event"], "run_finished");
    assert_eq!(events[1]["step"].as_u64(), Some(run.u64("drive_steps")));
}

#[test]
fn mcap_recording_holds_every_frame_of_the_drive_series() {
    // 0.2 s at 1 ms: 201 frames, step 0 included.
    let run = run("cases/lumped_60lpm_0.3s.toml", &["case.end_time_s=0.2"]);
    let d = dump(&run.dir.path().join("run.mcap"));
    assert_eq!(run.column("time_s").len(), 201);
    assert_layout(&d, &run, 0);
    assert_values(&d, &run);
    assert_eq!(d["metadata"]["dpisim"]["run_name"], "lumped_60lpm_0.3s", "run name defaults to case.name");
}

/// The particle clouds of a DEM scene: one 300 um sphere dropped on the cup floor, 20 ms at
/// 1 ms frames, clouds at 500 Hz (every other frame: 0, 2, ..., 20 ms, 11 clouds).
#[test]
fn mcap_recording_of_a_dem_scene_holds_the_particle_clouds_and_replays_them() {
    let run = run("cases/dem_restitution_drop.toml", &["case.end_time_s=0.02", "stream.particle_rate_hz=500"]);
    let d = dump(&run.dir.path().join("run.mcap"));
    assert_eq!(run.column("time_s").len(), 21);
    assert_layout(&d, &run, 11);
    let clouds = messages(&d, "/dpisim/particles");
    for (k, c) in clouds.iter().enumerate() {
        let t_ns = 2_000_000 * k as u64;
        assert_eq!(c["log_time"].as_u64(), Some(t_ns), "cloud {k} at 2 ms intervals");
        let v = &c["value"];
        assert!((v["stamp_s"].as_f64().unwrap() - t_ns as f64 * 1e-9).abs() < 1e-9, "header.stamp = simulated time");
        let names: Vec<&str> = v["fields"].as_array().unwrap().iter().map(|f| f["name"].as_str().unwrap()).collect();
        assert_eq!(names, ["x", "y", "z", "vx", "vy", "vz", "diameter", "speed", "id"]);
        assert_eq!((v["frame_id"].as_str(), v["width"].as_u64()), (Some("device"), Some(1)));
        assert_eq!(v["points"][0]["diameter"].as_f64(), Some(300e-6f32 as f64), "FLOAT32 diameter");
    }
    // The last cloud is the end state of particles.csv (FLOAT32 of it, exactly).
    let mut end = csv::Reader::from_path(run.dir.path().join("particles.csv")).expect("particles.csv");
    let row = end.records().next().expect("one particle").expect("row");
    let last = &clouds.last().unwrap()["value"]["points"][0];
    for (i, axis) in ["x", "y", "z"].iter().enumerate() {
        let x: f64 = row[i + 1].parse().unwrap();
        assert_eq!(last[*axis].as_f64(), Some(x as f32 as f64), "final {axis} vs particles.csv");
    }
    // While falling (before the first impact at ~25 ms) the speed grows as g t, g = 9.81 m/s^2:
    // 1e-3 relative leaves room for the DEM step's Verlet error and f32.
    let at_20ms = &clouds[10]["value"]["points"][0];
    assert_relative(at_20ms["speed"].as_f64().unwrap(), 9.81 * 0.02, 1e-3, "free-fall speed at 20 ms");

    // The outlet scalars, one per row, are the series' columns (exact: shortest round-trip).
    assert_eq!(values(&d, "/dpisim/emitted_mass"), run.column("emitted_mass_kg"), "emitted mass vs series.csv");
    assert_eq!(values(&d, "/dpisim/outlet_mass_flow"), run.column("outlet_mass_flow_kg_s"), "outlet mass flow vs series.csv");

    // Replayed as fast as possible (21 frames fit the stream channel: none dropped), the peer
    // receives the recorded clouds and the outlet scalars.
    let peer = Peer::listen("dem_restitution_drop");
    let replay = replay(run.dir.path(), &["--as-fast-as-possible"], &peer);
    assert!(replay.status.success(), "replay failed: {}", String::from_utf8_lossy(&replay.stderr));
    let received = peer.received();
    let got: Vec<&Value> = received.iter().filter(|s| s["key"] == "dpisim/dem_restitution_drop/state/particles").collect();
    assert_eq!(got.len(), clouds.len(), "every recorded cloud replayed");
    let emitted: Vec<&Value> = received.iter().filter(|s| s["key"] == "dpisim/dem_restitution_drop/outlet/emitted_mass").collect();
    assert_eq!(emitted.len(), run.column("time_s").len(), "the zenoh peer received outlet/emitted_mass, one per recorded frame");
    for (s, m) in emitted.iter().zip(run.column("emitted_mass_kg")) {
        assert_eq!(s["value"].as_f64(), Some(*m), "replayed emitted mass vs series.csv");
    }
    for (r, c) in got.iter().zip(clouds) {
        assert_eq!(r["time_s"].as_f64().map(time_ns), c["log_time"].as_u64(), "attachment time vs recorded log_time");
        let (rp, cp) = (&r["value"]["points"][0], &c["value"]["points"][0]);
        for name in ["x", "y", "z", "vx", "vy", "vz", "diameter", "id"] {
            assert_eq!(rp[name], cp[name], "replayed {name}");
        }
        let (rs, cs) = (rp["speed"].as_f64().unwrap(), cp["speed"].as_f64().unwrap());
        assert!((rs - cs).abs() <= f64::from(f32::EPSILON) * cs.abs(), "speed within 1 f32 ulp: {rs} vs {cs}");
    }
}

/// The short coupled run (fluid, carriers, fines; tests/common.rs `SHORT_COUPLED`): 17 frames at
/// 0.25 ms, a cloud each (4000 Hz), as the recording holds them: every row on every scalar
/// topic (the pressure drop, the outlet mass flow and the emitted mass bit for bit), a cloud per
/// row at the row's time with a point per carrier in the device.
#[test]
fn mcap_recording_of_a_coupled_run_holds_its_series_and_carrier_clouds() {
    let started = std::time::Instant::now();
    let mut sets = SHORT_COUPLED.to_vec();
    sets.push("stream.particle_rate_hz=4000");
    let run = run(COUPLED_CASE, &sets);
    let wall_s = started.elapsed().as_secs_f64();
    assert_carriers_leave(&run.series, &run.summary);
    let d = dump(&run.dir.path().join("run.mcap"));
    let rows = run.column("time_s").len();
    assert_layout(&d, &run, rows as u64);
    assert_values(&d, &run);
    assert_eq!(values(&d, "/dpisim/emitted_mass"), run.column("emitted_mass_kg"), "emitted mass vs series.csv");
    assert_eq!(values(&d, "/dpisim/outlet_mass_flow"), run.column("outlet_mass_flow_kg_s"), "outlet mass flow vs series.csv");
    let t = run.column("time_s");
    let clouds: Vec<(usize, &Value)> = messages(&d, "/dpisim/particles").iter().enumerate().map(|(k, c)| (k, c)).collect();
    for (k, c) in &clouds {
        assert_eq!(c["log_time"].as_u64(), Some(time_ns(t[*k])), "cloud {k} at row {k}'s time");
        assert!((c["value"]["stamp_s"].as_f64().unwrap() - t[*k]).abs() < 1e-9, "cloud {k}: header.stamp = simulated time");
    }
    let values: Vec<(usize, &Value)> = clouds.iter().map(|(k, c)| (*k, &c["value"])).collect();
    assert_clouds_follow_the_carriers(&values, &run.series, &run.summary);
    eprintln!("coupled run recorded: {rows} rows, {} clouds of {:?} carriers; {wall_s:.1} s wall", clouds.len(), run.column("particles"));
}

/// The Python zenoh subscriber, listening on a free loopback port, until `run_finished`.
struct Peer {
    child: Child,
    port: u16,
    out: PathBuf,
    _dir: tempfile::TempDir,
}

impl Peer {
    fn listen(run: &str) -> Peer {
        Peer::listen_with(run, &[])
    }

    fn listen_with(run: &str, extra: &[&str]) -> Peer {
        let port = std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).expect("a free loopback port").port();
        let dir = tempfile::tempdir().expect("temp dir");
        let (out, ready) = (dir.path().join("received.jsonl"), dir.path().join("ready"));
        let mut child = Command::new(python())
            .arg(repo("viz/zenoh_subscriber.py"))
            .args(["--listen", &format!("tcp/127.0.0.1:{port}"), "--run", run, "--until-finished", "--timeout", "60", "--quiet"])
            .args(extra)
            .arg("--out")
            .arg(&out)
            .arg("--ready")
            .arg(&ready)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("python3 runs");
        wait_until_ready(&mut child, &ready, "the Python zenoh peer", "is eclipse-zenoh==1.10.2 installed?", Duration::from_secs(60));
        Peer { child, port, out, _dir: dir }
    }

    fn received(self) -> Vec<Value> {
        wait_for_success(self.child, "the Python zenoh peer (waiting for run_finished)", Duration::from_secs(90));
        json_lines(&self.out)
    }
}

/// `dpisim replay DIR --zenoh` connecting to `peer`, with `args`.
fn replay(dir: &Path, args: &[&str], peer: &Peer) -> Output {
    dpisim()
        .arg("replay")
        .arg(dir)
        .args(["--zenoh", "--connect", &format!("tcp/127.0.0.1:{}", peer.port)])
        .args(args)
        .output()
        .expect("dpisim runs")
}

#[test]
fn replay_publishes_the_recorded_pressure_drops_on_zenoh_paced_by_simulated_time() {
    // 0.3 s at 1 ms: 301 frames; replayed at half speed.
    let run = run("cases/lumped_60lpm_0.3s.toml", &["case.end_time_s=0.3"]);
    let recorded = dump(&run.dir.path().join("run.mcap"));
    let peer = Peer::listen("lumped_60lpm_0.3s");
    let o = replay(run.dir.path(), &["--speed", "0.5"], &peer);
    assert!(o.status.success(), "replay failed: {}", String::from_utf8_lossy(&o.stderr));
    let report: Value = serde_json::from_slice(&o.stdout).expect("the replay prints a JSON report");
    let received = peer.received();
    let key = |topic: &str| format!("dpisim/lumped_60lpm_0.3s/{topic}");
    let pressure: Vec<&Value> = received.iter().filter(|s| s["key"] == key("pressure_drop")).collect();
    let (t, dp) = (run.column("time_s"), run.column("pressure_drop_pa"));
    assert_eq!(pressure.len(), dp.len(), "every frame replayed and received: {report}");
    for (k, s) in pressure.iter().enumerate() {
        assert_eq!(s["step"].as_u64(), Some(k as u64), "frames in order, with the live run's step");
        assert_eq!(s["time_s"].as_f64(), Some(t[k]), "attachment time vs series.csv");
        assert_eq!(s["value"].as_f64(), Some(dp[k]), "pressure drop at step {k} vs series.csv");
    }
    let status: Vec<&Value> = received.iter().filter(|s| s["key"] == key("status")).collect();
    let recorded_status = messages(&recorded, "/dpisim/status");
    assert_eq!(status.len(), recorded_status.len());
    for (r, s) in status.iter().zip(recorded_status) {
        assert_eq!(r["value"], s["value"], "replayed status (wall time, real-time factor of the live run) vs recorded");
    }
    let events: Vec<&str> = received.iter().filter(|s| s["key"] == key("events")).map(|s| s["value"]["event"].as_str().unwrap()).collect();
    assert_eq!(events, ["dose_protector_opened", "run_finished"]);
    let span = pressure.last().unwrap()["received_s"].as_f64().unwrap() - pressure[0]["received_s"].as_f64().unwrap();
    eprintln!("replay of 0.3 s at --speed 0.5: {span:.3} s between the first and last sample at the peer; report {report}");
    assert!((0.55..=0.8).contains(&span), "0.3 s of simulated time at speed 0.5 spans 0.6 s (-0.05/+0.2): {span} s");
}

fn assert_refused(o: &Output, names: &str, says: &str) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && o.status.code() != Some(101), "refused, no panic: {err}");
    assert!(err.contains(names), "the message names {names}: {err}");
    assert!(err.contains(says), "the message says '{says}': {err}");
}

#[test]
fn replay_refuses_a_missing_folder_or_recording_naming_it() {
    let dir = tempfile::tempdir().expect("temp dir");
    let missing = dir.path().join("no_such_run");
    let o = dpisim().arg("replay").arg(&missing).arg("--zenoh").output().expect("dpisim runs");
    assert_refused(&o, &missing.display().to_string(), "no such directory");
    let o = dpisim().arg("replay").arg(dir.path()).arg("--zenoh").output().expect("dpisim runs");
    assert_refused(&o, &dir.path().join("run.mcap").display().to_string(), "output.mcap");
}

#[test]
fn replay_refuses_a_truncated_or_corrupt_recording_naming_the_file() {
    let run = run("cases/lumped_60lpm_0.3s.toml", &["case.end_time_s=0.05"]);
    let path = run.dir.path().join("run.mcap");
    let whole = std::fs::read(&path).expect("run.mcap");
    let name = path.display().to_string();
    // Cut in the middle of the data (the chunk), and just before the footer's end magic.
    for cut in [whole.len() / 2, whole.len() - 4] {
        std::fs::write(&path, &whole[..cut]).expect("truncate");
        let o = dpisim().arg("replay").arg(run.dir.path()).arg("--zenoh").output().expect("dpisim runs");
        assert_refused(&o, &name, "");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("truncated") || err.contains("not a valid MCAP"), "cut at {cut} of {}: {err}", whole.len());
    }
    // One flipped byte inside the chunk: its CRC no longer matches.
    let mut corrupt = whole.clone();
    corrupt[whole.len() / 2] ^= 0xff;
    std::fs::write(&path, &corrupt).expect("corrupt");
    let o = dpisim().arg("replay").arg(run.dir.path()).arg("--zenoh").output().expect("dpisim runs");
    assert_refused(&o, &name, "not a valid MCAP");
}

#[test]
fn an_unknown_key_in_output_mcap_is_refused_by_name() {
    let o = dpisim().arg("check").arg(repo("cases/lumped_60lpm_0.3s.toml")).args(["--set", "output.mcap.enable=true"]).output().expect("dpisim runs");
    assert_refused(&o, "enable", "");
}

/// Messages per topic of a recording, counted by the Python mcap reader over every message (no
/// decoding: a plain iteration, so a dropped or duplicated frame shows).
fn message_counts(mcap: &Path) -> BTreeMap<String, u64> {
    let script = "import sys, json, collections\nfrom mcap.reader import make_reader\nc = collections.Counter()\n\
                  with open(sys.argv[1], 'rb') as f:\n    for _, ch, _ in make_reader(f).iter_messages():\n        c[ch.topic] += 1\n\
                  print(json.dumps(c))";
    let o = Command::new(python()).args(["-c", script]).arg(mcap).output().expect("python3 runs");
    assert!(o.status.success(), "the mcap reader failed on {}: {}", mcap.display(), String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).expect("counts as JSON")
}

/// Fault cases of DESIGN.md §7 in one run, beside the lossless MCAP recording: a zenoh
/// subscriber that attaches mid-run, and stream channels that overflow (a drive-only run offers
/// a frame per drive step, 140,001 of them, faster than a network takes them). The stream may lose
/// what was published before the subscriber came and what its channel dropped (counted: sent +
/// dropped = frames); what arrives is an in-order subset of series.csv, bit for bit; the recording
/// loses nothing: one message per frame on every scalar topic and on the status.
#[test]
fn a_late_subscriber_and_an_overflowing_stream_leave_the_recording_whole() {
    // The peer is on the run's network from the start but subscribes to the run's keys only once
    // the status of step 1000 has arrived: it attaches mid-run whatever the machine's load.
    let peer = Peer::listen_with("lumped_60lpm_0.3s", &["--late-step", "1000"]);
    let dir = tempfile::tempdir().expect("temp dir");
    let connect = format!("stream.zenoh.connect=[\"tcp/127.0.0.1:{}\"]", peer.port);
    let o = dpisim()
        .arg("run")
        .arg(repo("cases/lumped_60lpm_0.3s.toml"))
        .arg("--out")
        .arg(dir.path())
        .args(["--set", "output.mcap.enabled=true", "--set", "output.interval_s=1e-5", "--set", "stream.zenoh.enabled=true", "--set", &connect])
        .output()
        .expect("dpisim runs");
    assert!(o.status.success(), "dpisim run failed: {}", String::from_utf8_lossy(&o.stderr));
    let received = peer.received();

    let summary: Value = serde_json::from_str(&std::fs::read_to_string(dir.path().join("summary.json")).expect("summary.json")).expect("json");
    let series = read_columns(&dir.path().join("series.csv"));
    let rows = series["time_s"].len() as u64;
    let count = |key: &str| summary[key].as_u64().unwrap_or_else(|| panic!("no {key} in {summary}"));
    let (sent, dropped) = (count("stream_zenoh_frames_sent"), count("stream_zenoh_frames_dropped"));
    // (+1: when a dropped frame held events, they go out in one more, events-only frame at the end.)
    assert!((rows..=rows + 1).contains(&(sent + dropped)), "every frame sent or counted as dropped: {sent} + {dropped} vs {rows}");
    assert_eq!((count("stream_mcap_frames_sent"), count("stream_mcap_frames_dropped")), (rows, 0), "the recording takes every frame");
    let counts = message_counts(&dir.path().join("run.mcap"));
    for topic in SCALARS.iter().copied().chain(["/dpisim/status"]) {
        assert_eq!(counts.get(topic).copied(), Some(rows), "{topic}: one message per frame in the file: {counts:?}");
    }

    let pressure: Vec<&Value> = received.iter().filter(|s| s["key"] == "dpisim/lumped_60lpm_0.3s/pressure_drop").collect();
    assert!(!pressure.is_empty(), "the late subscriber got samples");
    let mut last_step = None;
    for s in &pressure {
        let step = s["step"].as_u64().expect("step");
        assert!(last_step.is_none_or(|l| step > l), "in order, no duplicate: step {step} after {last_step:?}");
        last_step = Some(step);
        assert_eq!(s["value"].as_f64(), Some(series["pressure_drop_pa"][step as usize]), "step {step}: the row's value, bit for bit");
    }
    let first = pressure[0]["step"].as_u64().unwrap();
    assert!(first >= 1000, "the subscriber attached after step 1000 (first step received {first})");
    let events: Vec<&str> = received.iter().filter(|s| s["key"] == "dpisim/lumped_60lpm_0.3s/events").map(|s| s["value"]["event"].as_str().unwrap()).collect();
    assert_eq!(events.last(), Some(&"run_finished"), "events are never dropped: {events:?}");
    eprintln!("{rows} frames: zenoh sent {sent}, dropped {dropped}; the late subscriber got {} from step {first}", pressure.len());
}
