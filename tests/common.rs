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
