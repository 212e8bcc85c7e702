//! The output-folder contract (DESIGN.md §6): series.csv rows are on disk as soon as they are
//! written (nothing computed is lost if the run dies later), a non-finite value is refused with
//! its column and time named instead of being written (NaN policy), and summary.json carries the
//! clock keys of every run. Exact comparisons: these are I/O invariants, not numerics.

use dpisim::io::{OutputDir, OutputError, SeriesWriter, Summary};

#[test]
fn series_rows_are_on_disk_once_written() {
    let dir = tempfile::tempdir().unwrap();
    let out = OutputDir::create(&dir.path().join("run")).unwrap();
    let path = out.file("series.csv");
    let mut series = SeriesWriter::create(&path, &["time_s", "pressure_drop_pa", "flow_rate_lpm"]).unwrap();
    series.write_row(&[0.0, 0.0, 0.0]).unwrap();
    series.write_row(&[0.001, 12.5, 3.25]).unwrap();
    // Read while the writer is still open: the rows must already be there.
    let text = std::fs::read_to_string(&path).unwrap();
    assert_eq!(text, "time_s,pressure_drop_pa,flow_rate_lpm\n0,0,0\n0.001,12.5,3.25\n");
}

#[test]
fn series_refuses_non_finite_and_wrong_length() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("series.csv");
    let mut series = SeriesWriter::create(&path, &["time_s", "pressure_drop_pa"]).unwrap();
    match series.write_row(&[0.002, f64::NAN]) {
        Err(OutputError::NonFinite { column, time_s, .. }) => {
            assert_eq!(column, "pressure_drop_pa");
            assert_eq!(time_s, 0.002);
        }
        other => panic!("expected NonFinite, got {other:?}"),
    }
    assert!(matches!(series.write_row(&[1.0]), Err(OutputError::RowLength { expected: 2, found: 1, .. })));
    assert_eq!(std::fs::read_to_string(&path).unwrap(), "time_s,pressure_drop_pa\n");
}

#[test]
fn summary_has_the_clock_keys_and_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("summary.json");
    let mut s = Summary::new("demo");
    s.set("pressure_drop_pa", 4530.0);
    s.finish(0.5, 2.0, &[("fluid", 100), ("dem", 1000)]);
    s.write(&path).unwrap();
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(v["case_name"], "demo");
    assert_eq!(v["sim_time_s"], 0.5);
    assert_eq!(v["wall_time_s"], 2.0);
    assert_eq!(v["real_time_factor"], 0.25);
    assert_eq!(v["fluid_steps"], 100);
    assert_eq!(v["dem_steps"], 1000);
    assert_eq!(v["pressure_drop_pa"], 4530.0);
    assert!(!dir.path().join("summary.json.tmp").exists());
}
