//! Live streaming with a real peer (DESIGN.md §7): a Python process using the `eclipse-zenoh`
//! package (viz/zenoh_subscriber.py, peer mode, multicast and gossip scouting off, loopback only)
//! receives what `dpisim run` publishes and decodes it with the documented layouts.
//!
//! Contract: every `pressure_drop` sample the peer receives equals, bit for bit, the
//! `pressure_drop_pa` of the series.csv row of the same step (the attachment names the step; CSV
//! and JSON both print the shortest round-trip decimal, so equality is exact, no tolerance);
//! `flow_rate` is the same row's L/min in m^3/s (one division: 1e-12 relative); `status` names
//! the same step and time as the attachment; exactly one dose-protector event arrives, carrying
//! summary.json's `dose_protector_time_s`, and `run_finished` comes last with the step count.
//!
//! Which frames arrive: the drive-only solver is far faster than the stream (14 001 frames in a
//! few tens of ms), so the sink's bounded channel drops most of them and summary.json counts
//! them; sent + dropped must account for every frame. The peer listens and dpisim connects:
//! zenoh's open then waits for the peer's declarations, so the peer is attached before the first
//! frame. Of thousands of frames a second, zenoh (congestion control `Drop`) and a Python reader
//! on two cores may still lose some, so that test asserts an in-order, bit-exact subset of at
//! least 200 samples, never more than were sent; the coupled run's frames (~0.2 s of solver each)
//! must all arrive, every row counted. A peer that connects to dpisim's listen endpoint instead misses what was sent before it
//! attached; the run here is too short to test that direction reliably. The solver never waits
//! on the network: a run with nobody on its listen endpoint, or with a connect endpoint where
//! nothing answers, still finishes and accounts for every frame. The particle layout
//! (PointCloud2) is checked through the library, since `dpisim run` has no particle scene yet:
//! the peer decodes each cloud from its own field table, and every value must be the f32 of ours;
//! the same frames' `outlet/emitted_mass` arrives on its key, exact (f64).
//!
//! A coupled run through `dpisim run` (the paper's case shortened to 4 ms, tests/common.rs
//! `SHORT_COUPLED`: fluid, 5 carriers that leave through the outlet, 5 fines) is slow enough per
//! frame (~0.2 s) that nothing is dropped: the peer gets every row's `pressure_drop`,
//! `outlet/mass_flow` and `outlet/emitted_mass`, each series.csv's value bit for bit at its step,
//! and a cloud per row with a point per carrier in the device, the row's emitted mass being the
//! departed carriers' share of the bed's mass (1e-6: FLOAT32 diameters).
//!
//! These fail if a payload layout changes without the decoder, if frames are mislabelled,
//! reordered or lost between sink and peer, if events are lost, or if the solver blocks on the
//! network. They need `python3 -m pip install eclipse-zenoh==1.10.2` (.ci/run does it); without
//! it they fail, loudly.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

use crate::common::{
    COUPLED_CASE, COUPLED_RUN, SHORT_COUPLED, assert_carriers_leave, assert_clouds_follow_the_carriers, free_port, json_lines, python,
    read_columns, repo, wait_for_success, wait_until_ready,
};


fn subscriber_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("viz/zenoh_subscriber.py")
}

fn lumped_case() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("cases/lumped_60lpm_0.3s.toml")
}


/// The Python subscriber, listening on `tcp/127.0.0.1:<port>`, until `run_finished`.
struct Peer {
    child: Child,
    out: PathBuf,
    _dir: tempfile::TempDir,
}

impl Peer {
    fn listen(port: u16, run: &str) -> Peer {
        let dir = tempfile::tempdir().expect("temp dir");
        let out = dir.path().join("received.jsonl");
        let ready = dir.path().join("ready");
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let mut child = Command::new(python())
            .arg(subscriber_script())
            .args(["--listen", &endpoint, "--run", run, "--until-finished", "--timeout", "60", "--quiet"])
            .arg("--out")
            .arg(&out)
            .arg("--ready")
            .arg(&ready)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("python3 runs (set DPISIM_PYTHON to choose the interpreter)");
        wait_until_ready(&mut child, &ready, "the Python zenoh peer", "is eclipse-zenoh==1.10.2 installed (python3 -m pip install eclipse-zenoh==1.10.2)?", Duration::from_secs(60));
        Peer { child, out, _dir: dir }
    }

    /// Waits for the peer to exit (it does after `run_finished`); the samples it received.
    fn received(self) -> Vec<Value> {
        wait_for_success(self.child, "the Python zenoh peer (waiting for run_finished)", Duration::from_secs(90));
        json_lines(&self.out)
    }
}

struct Run {
    summary: Value,
    /// series.csv by column name.
    series: BTreeMap<String, Vec<f64>>,
    wall: Duration,
}

fn dpisim_run(sets: &[String]) -> Run {
    dpisim_run_case(&lumped_case(), sets)
}

fn dpisim_run_case(case: &Path, sets: &[String]) -> Run {
    let dir = tempfile::tempdir().expect("temp dir");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_dpisim"));
    cmd.arg("run").arg(case).arg("--out").arg(dir.path());
    for s in sets {
        cmd.args(["--set", s]);
    }
    let started = Instant::now();
    let o = cmd.output().expect("dpisim runs");
    let wall = started.elapsed();
    assert!(o.status.success(), "dpisim run failed: {}", String::from_utf8_lossy(&o.stderr));
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("summary.json")).expect("summary.json")).expect("json");
    let series = read_columns(&dir.path().join("series.csv"));
    Run { summary, series, wall }
}

fn u64_of(v: &Value, key: &str) -> u64 {
    v[key].as_u64().unwrap_or_else(|| panic!("summary.json has no integer '{key}': {v}"))
}

fn samples<'a>(received: &'a [Value], key: &str) -> Vec<&'a Value> {
    received.iter().filter(|r| r["key"] == key).collect()
}

const RUN: &str = "lumped_60lpm_0.3s";

fn zenoh_sets(extra: &[String]) -> Vec<String> {
    let mut sets = vec!["stream.zenoh.enabled=true".to_string()];
    sets.extend_from_slice(extra);
    sets
}

/// Checks every received scalar of run `RUN` against series.csv; returns the number of
/// pressure_drop samples.
fn assert_scalars_match_series(received: &[Value], run: &Run) -> usize {
    assert_scalars_of_run_match_series(received, run, RUN)
}

fn assert_scalars_of_run_match_series(received: &[Value], run: &Run, name: &str) -> usize {
    let dp = &run.series["pressure_drop_pa"];
    let t = &run.series["time_s"];
    let q_lpm = &run.series["flow_rate_lpm"];
    let pressure = samples(received, &format!("dpisim/{name}/pressure_drop"));
    let mut last_step = None;
    for s in &pressure {
        let step = s["step"].as_u64().expect("attachment step") as usize;
        assert!(step < dp.len(), "step {step} beyond series.csv ({} rows)", dp.len());
        assert_eq!(s["value"].as_f64(), Some(dp[step]), "pressure_drop at step {step} vs series.csv");
        assert_eq!(s["time_s"].as_f64(), Some(t[step]), "time_s at step {step} vs series.csv");
        assert!(last_step.is_none_or(|l| l < step), "samples in step order: {last_step:?} then {step}");
        last_step = Some(step);
    }
    for s in samples(received, &format!("dpisim/{name}/flow_rate")) {
        let step = s["step"].as_u64().expect("attachment step") as usize;
        let q_m3_s = s["value"].as_f64().expect("a number");
        let expected = q_lpm[step] / 60_000.0;
        assert!((q_m3_s - expected).abs() <= 1e-12 * expected.abs(), "flow_rate at step {step}: {q_m3_s} vs {expected}");
    }
    pressure.len()
}

fn assert_events(received: &[Value], run: &Run) {
    let events: Vec<&Value> = samples(received, &format!("dpisim/{RUN}/events")).into_iter().map(|s| &s["value"]).collect();
    let opened: Vec<_> = events.iter().filter(|e| e["event"] == "dose_protector_opened").collect();
    assert_eq!(opened.len(), 1, "one dose_protector_opened event: {events:?}");
    assert_eq!(opened[0]["time_s"], run.summary["dose_protector_time_s"], "event time vs summary.json");
    let last = events.last().expect("events arrived");
    assert_eq!(last["event"], "run_finished", "run_finished comes last: {events:?}");
    assert_eq!(last["step"].as_u64(), Some(u64_of(&run.summary, "drive_steps")));
}

#[test]
fn zenoh_peer_receives_an_ordered_exact_subset_of_the_pressure_drop_series_under_overload() {
    let port = free_port();
    let peer = Peer::listen(port, RUN);
    // 1.4 s at 0.1 ms: 14 001 frames (step 0 included). The drive-only solver outruns the stream
    // (the channel drops most frames); a few thousand still go out.
    let run = dpisim_run(&zenoh_sets(&[
        "output.interval_s=0.0001".into(),
        "stream.zenoh.listen=[]".into(),
        format!("stream.zenoh.connect=[\"tcp/127.0.0.1:{port}\"]"),
    ]));
    let received = peer.received();
    let frames = run.series["time_s"].len() as u64;
    assert_eq!(frames, 14_001);
    let sent = u64_of(&run.summary, "stream_frames_sent");
    let dropped = u64_of(&run.summary, "stream_frames_dropped");
    // The frames the channel dropped are counted; their events ride on a later frame.
    assert!(sent + dropped >= frames, "every frame accounted for: sent {sent} + dropped {dropped} vs {frames}");
    let n = assert_scalars_match_series(&received, &run);
    // The sink's frames all carry pressure_drop except a final events-only flush.
    // A stream may lose samples under load (congestion control Drop, DESIGN §7: 14,001 frames in
    // well under a second to a Python reader on two loaded cores): a subset, in order and exact.
    assert!(n as u64 <= sent, "no sample invented: {n} of {sent}");
    assert!(n >= 200, "a few hundred frames go out and arrive: {n}");
    eprintln!("{frames} frames: {sent} sent, {dropped} dropped by the channel, {n} received");
    assert_events(&received, &run);
    let status = samples(&received, &format!("dpisim/{RUN}/status"));
    assert!(status.len() as u64 <= sent && status.len() >= 200, "status samples: {} of {sent}", status.len());
    for s in status {
        assert_eq!(s["value"]["step"], s["step"], "status step vs attachment");
        assert_eq!(s["value"]["sim_time_s"], s["time_s"], "status time vs attachment");
    }
}

#[test]
fn zenoh_peer_receives_every_frame_of_a_coupled_run_as_series_csv_has_it() {
    let port = free_port();
    let peer = Peer::listen(port, COUPLED_RUN);
    let mut sets = zenoh_sets(&[
        "stream.zenoh.listen=[]".into(),
        format!("stream.zenoh.connect=[\"tcp/127.0.0.1:{port}\"]"),
        // A cloud every frame (0.25 ms).
        "stream.particle_rate_hz=4000".into(),
    ]);
    sets.extend(SHORT_COUPLED.iter().map(|s| s.to_string()));
    let run = dpisim_run_case(&repo(COUPLED_CASE), &sets);
    let received = peer.received();
    assert_carriers_leave(&run.series, &run.summary);
    let rows = run.series["time_s"].len();
    // A coupled frame takes the solver ~0.2 s: the channel never fills, every frame goes out.
    assert_eq!((u64_of(&run.summary, "stream_frames_sent"), u64_of(&run.summary, "stream_frames_dropped")), (rows as u64, 0));
    assert_eq!(u64_of(&run.summary, "stream_zenoh_particle_frames_sent"), rows as u64, "a cloud per frame");
    let n = assert_scalars_of_run_match_series(&received, &run, COUPLED_RUN);
    assert_eq!(n, rows, "the pressure drop of every row arrived");
    let key = |topic: &str| format!("dpisim/{COUPLED_RUN}/{topic}");
    for (topic, column) in [("outlet/mass_flow", "outlet_mass_flow_kg_s"), ("outlet/emitted_mass", "emitted_mass_kg")] {
        let got: Vec<(Option<u64>, Option<f64>)> = samples(&received, &key(topic)).iter().map(|s| (s["step"].as_u64(), s["value"].as_f64())).collect();
        let want: Vec<(Option<u64>, Option<f64>)> = run.series[column].iter().enumerate().map(|(k, v)| (Some(k as u64), Some(*v))).collect();
        assert_eq!(got, want, "{topic}: one sample per row, series.csv's {column} bit for bit");
    }
    let clouds: Vec<(usize, &Value)> = samples(&received, &key("state/particles"))
        .into_iter()
        .map(|c| (c["step"].as_u64().expect("attachment step") as usize, &c["value"]))
        .collect();
    assert_eq!(clouds.iter().map(|(k, _)| *k).collect::<Vec<_>>(), (0..rows).collect::<Vec<_>>(), "a cloud per row, in order");
    for (k, c) in &clouds {
        assert!((c["stamp_s"].as_f64().expect("stamp") - run.series["time_s"][*k]).abs() < 1e-9, "cloud {k}: stamp = the row's time");
    }
    assert_clouds_follow_the_carriers(&clouds, &run.series, &run.summary);
    let events: Vec<&Value> = samples(&received, &key("events")).into_iter().map(|s| &s["value"]).collect();
    let names: Vec<&str> = events.iter().map(|e| e["event"].as_str().unwrap_or("?")).collect();
    assert_eq!(names, ["dose_protector_opened", "run_finished"], "{events:?}");
    assert_eq!(events[0]["time_s"], run.summary["dose_protector_time_s"]);
    assert_eq!(events[1]["step"].as_u64(), Some(u64_of(&run.summary, "drive_steps")));
    eprintln!(
        "coupled run over zenoh: {rows} frames, {} clouds of {:?} carriers, emitted {:.4e} kg; {:.1} s wall",
        clouds.len(),
        run.series["particles"],
        run.series["emitted_mass_kg"].last().unwrap(),
        run.wall.as_secs_f64()
    );
}

#[test]
fn run_finishes_with_no_subscriber_on_its_listen_endpoint() {
    let port = free_port();
    let run = dpisim_run(&zenoh_sets(&[format!("stream.zenoh.listen=[\"tcp/127.0.0.1:{port}\"]")]));
    let frames = run.series["time_s"].len() as u64;
    let sent = u64_of(&run.summary, "stream_frames_sent");
    let dropped = u64_of(&run.summary, "stream_frames_dropped");
    assert!(sent + dropped == frames || sent + dropped == frames + 1, "sent {sent} + dropped {dropped} vs {frames}");
    assert!(sent > 0);
    assert_eq!(u64_of(&run.summary, "stream_zenoh_write_errors"), 0);
    assert!(run.wall < Duration::from_secs(20), "the run took {:?}", run.wall);
}

#[test]
fn run_finishes_when_nothing_answers_on_its_connect_endpoint() {
    let port = free_port(); // nobody listens there
    let run = dpisim_run(&zenoh_sets(&[
        "stream.zenoh.listen=[]".into(),
        format!("stream.zenoh.connect=[\"tcp/127.0.0.1:{port}\"]"),
    ]));
    let frames = run.series["time_s"].len() as u64;
    let sent = u64_of(&run.summary, "stream_frames_sent");
    let dropped = u64_of(&run.summary, "stream_frames_dropped");
    assert!(sent + dropped == frames || sent + dropped == frames + 1, "sent {sent} + dropped {dropped} vs {frames}");
    // zenoh's open waits at most its scouting delay (0.5 s) for a peer, then retries in the
    // background: the run itself never waits.
    assert!(run.wall < Duration::from_secs(20), "the run took {:?}", run.wall);
}

#[test]
fn zenoh_peer_decodes_the_particle_point_cloud() {
    use dpisim::Vec3;
    use dpisim::case::ZenohConfig;
    use dpisim::io::sinks::zenoh::ZenohSink;
    use dpisim::io::sinks::{Event, Frame, ParticleStates, Quantity, SinkSet};
    use std::sync::Arc;

    let run = "cloud_check";
    let port = free_port();
    let peer = Peer::listen(port, run);
    let cfg = ZenohConfig {
        enabled: true,
        listen: vec![],
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        ..Default::default()
    };
    let sink = ZenohSink::open(&cfg, run).expect("zenoh session");
    let mut set = SinkSet::default();
    set.add(Box::new(sink), 1e-3).expect("sink added");
    let n = 300usize;
    let states = Arc::new(ParticleStates {
        id: (0..n as u64).map(|i| 1000 + 7 * i).collect(),
        position: (0..n).map(|i| Vec3::new(1e-3 * i as f64, -2e-4 * i as f64, 0.05 + 1e-5 * i as f64)).collect(),
        velocity: (0..n).map(|i| Vec3::new(0.5, -(i as f64) * 0.01, 3.0)).collect(),
        diameter_m: (0..n).map(|i| 212e-6 + 1e-7 * i as f64).collect(),
    });
    let frames = 5u64;
    for step in 0..frames {
        let mut f = Frame::new(step as f64 * 1e-3, step, 0.0)
            .with_scalar(Quantity::PressureDrop, step as f64)
            .with_scalar(Quantity::EmittedMass, 3.25e-8 * step as f64);
        assert!(set.wants_particles(f.time_s));
        f.particles = Some(states.clone());
        if step == frames - 1 {
            f.events.push(Event::RunFinished { time_s: f.time_s, step });
        }
        set.offer(f);
    }
    let stats = set.finish();
    assert_eq!(stats[0].particle_frames_sent, frames, "{stats:?}");
    let received = peer.received();
    let clouds = samples(&received, &format!("dpisim/{run}/state/particles"));
    assert_eq!(clouds.len() as u64, frames, "every cloud arrived");
    // The outlet scalar of a scene with particles on its documented key, std_msgs/Float64 CDR.
    let emitted = samples(&received, &format!("dpisim/{run}/outlet/emitted_mass"));
    let got: Vec<(Option<u64>, Option<f64>)> = emitted.iter().map(|s| (s["step"].as_u64(), s["value"].as_f64())).collect();
    let want: Vec<(Option<u64>, Option<f64>)> = (0..frames).map(|k| (Some(k), Some(3.25e-8 * k as f64))).collect();
    assert_eq!(got, want, "outlet/emitted_mass: one exact sample per frame");
    for (k, c) in clouds.iter().enumerate() {
        let v = &c["value"];
        assert_eq!(c["step"].as_u64(), Some(k as u64));
        assert_eq!(v["frame_id"], "device");
        assert_eq!((v["height"].as_u64(), v["width"].as_u64()), (Some(1), Some(n as u64)));
        assert_eq!(v["point_step"].as_u64(), Some(36));
        assert!((v["stamp_s"].as_f64().unwrap() - k as f64 * 1e-3).abs() < 1e-9);
        let names: Vec<&str> = v["fields"].as_array().unwrap().iter().map(|f| f["name"].as_str().unwrap()).collect();
        assert_eq!(names, ["x", "y", "z", "vx", "vy", "vz", "diameter", "speed", "id"]);
        let points = v["points"].as_array().unwrap();
        assert_eq!(points.len(), n);
        for (i, p) in points.iter().enumerate() {
            let (x, u) = (states.position[i], states.velocity[i]);
            let expect = [
                ("x", x.x),
                ("y", x.y),
                ("z", x.z),
                ("vx", u.x),
                ("vy", u.y),
                ("vz", u.z),
                ("diameter", states.diameter_m[i]),
                ("speed", u.norm()),
            ];
            for (name, value) in expect {
                // FLOAT32 on the wire: the peer's value is the f32 of ours, exactly.
                assert_eq!(p[name].as_f64(), Some(value as f32 as f64), "point {i} field {name}");
            }
            assert_eq!(p["id"].as_u64(), Some(states.id[i]), "point {i} id");
        }
    }
}

/// Only in builds without some sink feature (`--no-default-features ...`): the default build has
/// every sink, so there is nothing to refuse (tests/ros2.rs and tests/rerun.rs use them).
#[cfg(not(all(feature = "ros2", feature = "rerun")))]
#[test]
fn a_sink_this_build_lacks_is_refused_before_any_output() {
    let mut lacking = Vec::new();
    if cfg!(not(feature = "ros2")) {
        lacking.push(("stream.ros2.enabled=true", "ros2"));
    }
    if cfg!(not(feature = "rerun")) {
        lacking.push(("output.rerun.enabled=true", "rerun"));
    }
    for (set, sink) in lacking {
        let dir = tempfile::tempdir().expect("temp dir");
        let o = Command::new(env!("CARGO_BIN_EXE_dpisim"))
            .arg("run")
            .arg(lumped_case())
            .arg("--out")
            .arg(dir.path())
            .args(["--set", set])
            .output()
            .expect("dpisim runs");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && o.status.code() != Some(101), "{set}: refused, no panic: {err}");
        assert!(err.contains(&format!("'{sink}'")), "{set}: the message names the sink: {err}");
        assert!(!dir.path().join("series.csv").exists(), "{set}: nothing computed, no series.csv");
    }
}
