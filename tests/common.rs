//! Helpers shared by the test modules that run real peers (Python processes) and read outputs.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::Child;
use std::time::{Duration, Instant};

/// The Python of the peers: `DPISIM_PYTHON`, else `python3`.
#[allow(dead_code)] // used by the peer modules only, which need the sink features
pub fn python() -> String {
    std::env::var("DPISIM_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// A path in the repository.
#[allow(dead_code)] // used by the peer modules only, which need the sink features
pub fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

/// A loopback port that was free a moment ago.
#[allow(dead_code)] // not used in a build without the zenoh feature
pub fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind a loopback port");
    l.local_addr().expect("local addr").port()
}

/// A numeric CSV (series.csv) by column name.
#[allow(dead_code)] // used by the peer modules only, which need the sink features
pub fn read_columns(path: &Path) -> BTreeMap<String, Vec<f64>> {
    let mut reader = csv::Reader::from_path(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let headers: Vec<String> = reader.headers().expect("header").iter().map(String::from).collect();
    let mut columns: BTreeMap<String, Vec<f64>> = headers.iter().map(|h| (h.clone(), Vec::new())).collect();
    for row in reader.records() {
        let row = row.expect("row");
        for (h, v) in headers.iter().zip(row.iter()) {
            columns.get_mut(h).expect("column").push(v.parse().expect("a number"));
        }
    }
    columns
}

/// Waits until a peer process has created its `ready` file, at most `limit`; fails the test if
/// the peer exits first (naming `what`, the `hint` and its stderr when piped) or time runs out.
#[allow(dead_code)] // not used in a build without the zenoh feature
pub fn wait_until_ready(child: &mut Child, ready: &Path, what: &str, hint: &str, limit: Duration) {
    let started = Instant::now();
    while !ready.exists() {
        if let Ok(Some(status)) = child.try_wait() {
            let mut stderr = String::new();
            if let Some(mut e) = child.stderr.take() {
                let _ = e.read_to_string(&mut stderr);
            }
            panic!("{what} exited ({status}) before it was ready — {hint}; stderr: {stderr}");
        }
        assert!(started.elapsed() < limit, "{what} was not ready within {limit:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits (at most `limit`) for a peer process to exit; fails the test naming `what` (and its
/// stderr, when piped) if it runs over or exits unsuccessfully.
#[allow(dead_code)] // not used in a build without the zenoh feature
pub fn wait_for_success(mut child: Child, what: &str, limit: Duration) {
    let started = Instant::now();
    while child.try_wait().expect("wait").is_none() {
        if started.elapsed() > limit {
            let _ = child.kill();
            panic!("{what} did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let o = child.wait_with_output().expect("output");
    assert!(o.status.success(), "{what} failed ({}): {}", o.status, String::from_utf8_lossy(&o.stderr));
}

/// The JSON objects of a JSON-lines file a peer wrote (one per line).
#[allow(dead_code)] // not used in a build without the zenoh feature
pub fn json_lines(path: &Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("the peer's output {}: {e}", path.display()));
    text.lines().map(|l| serde_json::from_str(l).expect("one JSON object per line")).collect()
}

/// The paper's case (fluid, carriers, fines), shortened for the real-peer tests of each sink.
#[allow(dead_code)] // used by the peer modules only, which need the sink features
pub const COUPLED_CASE: &str = "cases/nexthaler_60lpm_0.3s.toml";
/// Its run name (`case.name`): the zenoh key prefix `dpisim/<run>/`.
#[allow(dead_code)] // used by the peer modules only, which need the sink features
pub const COUPLED_RUN: &str = "nexthaler_60lpm_0.3s";

/// The coupled case shortened to 4 ms (17 frames at 0.25 ms, about 3 s of wall time): its own
/// drive (eq. A2, so the pressure drop differs from row to row), no dose protector (it opens at
/// t = 0), 5 fines, and 5 carriers launched at 8 m/s along the pipe axis from 44-54 mm up, 16-26
/// mm below the outlet: they leave in three output intervals between 2 and 3 ms (5, 4, 2, 0 in
/// the device), so the outlet mass flow is non-zero in some rows and the clouds shrink. A fluid
/// step of up to 1e-4 s (Courant ~0.04 at this low flow) with 50 DEM sub-steps (2e-6 s, 0.2 of
/// the carriers' Rayleigh time) keeps it short. Each sink's tests add their own `--set`s.
#[allow(dead_code)] // used by the peer modules only, which need the sink features
pub const SHORT_COUPLED: [&str; 13] = [
    "output.section_interval_s=0",
    "dose_protector.enabled=false",
    "carriers.initial=insert",
    "carriers.insertion.region=box",
    "carriers.insertion.count=5",
    "carriers.insertion.box_min_mm=[-1.5,44.0,-1.5]",
    "carriers.insertion.box_max_mm=[1.5,54.0,1.5]",
    "carriers.initial_velocity_m_s=[0.0,8.0,0.0]",
    "fines.count=5",
    "case.end_time_s=0.004",
    "output.interval_s=0.00025",
    "fluid.dt_max_s=1e-4",
    "carriers.substeps=50",
];

/// The short coupled run is the one the tests promise: 17 rows, the 5 carriers leave through
/// the outlet in more than one interval (none lost), the emitted mass ends at the bed's mass.
#[allow(dead_code)] // used by the peer modules only, which need the sink features
pub fn assert_carriers_leave(series: &BTreeMap<String, Vec<f64>>, summary: &serde_json::Value) {
    let particles = &series["particles"];
    assert_eq!(particles.len(), 17, "0..=4 ms every 0.25 ms");
    assert_eq!((particles.first(), particles.last()), (Some(&5.0), Some(&0.0)), "5 carriers, all gone: {particles:?}");
    let flowing = series["outlet_mass_flow_kg_s"].iter().filter(|m| **m > 0.0).count();
    assert!(flowing >= 2, "carriers leave in {flowing} intervals: {particles:?}");
    assert_eq!(summary["lost_particles"].as_u64(), Some(0), "{summary}");
    let bed_kg = summary["bed_mass_mg"].as_f64().expect("bed_mass_mg") * 1e-6;
    let emitted = *series["emitted_mass_kg"].last().expect("rows");
    assert!((emitted - bed_kg).abs() <= 1e-12 * bed_kg, "emitted {emitted} kg of the bed's {bed_kg} kg");
}

/// Particle clouds (`sensor_msgs/PointCloud2` as the peers decode them: `points` of x y z vx vy
/// vz diameter speed id) of the short coupled run, each with its series.csv row: a point per
/// carrier in the device (the row's `particles`), distinct ids, each cloud's ids among the first
/// cloud's (carriers only leave), and the row's emitted mass the bed's mass times the departed
/// carriers' share of sum d^3 (density cancels; 1e-6 relative: the diameters are FLOAT32 on the
/// wire, 6e-8 each, cubed and summed).
#[allow(dead_code)] // used by the peer modules only, which need the sink features
pub fn assert_clouds_follow_the_carriers(clouds: &[(usize, &serde_json::Value)], series: &BTreeMap<String, Vec<f64>>, summary: &serde_json::Value) {
    let bed_kg = summary["bed_mass_mg"].as_f64().expect("bed_mass_mg") * 1e-6;
    let cubes = |cloud: &serde_json::Value| -> BTreeMap<u64, f64> {
        let points = cloud["points"].as_array().expect("points");
        let ids: BTreeMap<u64, f64> =
            points.iter().map(|p| (p["id"].as_u64().expect("id"), p["diameter"].as_f64().expect("diameter").powi(3))).collect();
        assert_eq!(ids.len(), points.len(), "distinct ids in a cloud");
        ids
    };
    let (first_row, first) = clouds.first().expect("clouds arrived");
    assert_eq!(*first_row, 0, "the first cloud is of t = 0");
    let all = cubes(first);
    let total: f64 = all.values().sum();
    for (row, cloud) in clouds {
        let here = cubes(cloud);
        assert_eq!(here.len() as f64, series["particles"][*row], "row {row}: a point per carrier in the device");
        assert!(here.keys().all(|id| all.contains_key(id)), "row {row}: only carriers of t = 0: {here:?}");
        let departed: f64 = all.iter().filter(|(id, _)| !here.contains_key(id)).map(|(_, d3)| d3).sum();
        let expected = bed_kg * departed / total;
        let emitted = series["emitted_mass_kg"][*row];
        assert!((emitted - expected).abs() <= 1e-6 * bed_kg, "row {row}: emitted {emitted} kg vs the departed carriers' {expected} kg");
    }
}
