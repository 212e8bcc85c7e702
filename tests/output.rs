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

/// `SeriesWriter::resume` keeps the header and the first N rows byte for byte and appends after
/// them; a file with another header or fewer rows is refused, naming the file.
#[test]
fn series_resume_keeps_the_rows_up_to_the_checkpoint_and_appends() {
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("series_resume");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("series.csv");
    let mut w = dpisim::io::SeriesWriter::create(&path, &["time_s", "q"]).unwrap();
    for k in 0..5 {
        w.write_row(&[k as f64 * 0.1, 1.0 / 3.0 + k as f64]).unwrap();
    }
    drop(w);
    let full = std::fs::read_to_string(&path).unwrap();
    let mut w = dpisim::io::SeriesWriter::resume(&path, &["time_s", "q"], 3).unwrap();
    for k in 3..5 {
        w.write_row(&[k as f64 * 0.1, 1.0 / 3.0 + k as f64]).unwrap();
    }
    drop(w);
    assert_eq!(std::fs::read_to_string(&path).unwrap(), full);
    let err = dpisim::io::SeriesWriter::resume(&path, &["time_s", "p"], 3).err().expect("another header accepted").to_string();
    assert!(err.contains("series.csv") && err.contains("header"), "{err}");
    let err = dpisim::io::SeriesWriter::resume(&path, &["time_s", "q"], 9).err().expect("missing rows accepted").to_string();
    assert!(err.contains("holds 5 whole rows"), "{err}");
}
