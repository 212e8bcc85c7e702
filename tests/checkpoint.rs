//! Checkpoint and resume (`output.checkpoint_interval_s`, `dpisim run --resume`, sim::checkpoint).
//!
//! The law: a checkpoint is the state alone, so save -> restore -> step gives identical results
//! (STYLE.md). Checked bitwise, tolerance zero: the short rig of `fluid_scene` (1 mm, 4,000-odd
//! cells) with k-omega SST under a constant 2 kPa drop, two probes and sections every 0.5 ms,
//! run 2 ms straight and run 1 ms then resumed to 2 ms; series.csv, probes.csv,
//! probe_spectra.csv and every section VTK must be the same bytes, and summary.json the same
//! values but for the wall times and the checkpoint keys. The drop is constant because the
//! initial k and omega come from the drive's speed at `case.end_time_s` (sim::checkpoint), so
//! only then is a 1 ms run the first half of a 2 ms one. It fails if any state the next step
//! reads is left out of the checkpoint (the eddy viscosity the solver holds, the pressure
//! correction the next solve starts from, k or omega: the rows after 1 ms would differ in their
//! last digits), if the probe samples or the section schedule are not carried over, or if the
//! rows written after the checkpoint are not dropped (a run resumed from a checkpoint older than
//! its last row).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const SHORT_SST_2KPA: [&str; 18] = [
    "--set", "drive.mode=pressure",
    "--set", "drive.profile.kind=constant",
    "--set", "drive.profile.quantity=pressure_drop",
    "--set", "drive.profile.value_kpa=2.0",
    "--set", "geometry.cell_size_mm=1.0",
    "--set", "fluid.turbulence=k_omega_sst",
    "--set", "output.interval_s=0.0001",
    "--set", "output.section_interval_s=0.0005",
    "--set", "output.probes_mm=[[0, 10, 0], [1, 5, 1]]",
];

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("checkpoint").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

/// `dpisim run` of the short rig with the SST 2 kPa settings and `extra`, into `out`.
fn run(case: &Path, out: &Path, extra: &[&str]) -> Output {
    run_as_given(case, out, &[&SHORT_SST_2KPA[..], extra].concat())
}

/// `dpisim run` of the short rig with `args` only.
fn run_as_given(case: &Path, out: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dpisim"))
        .args(["run", case.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .args(args)
        .output()
        .expect("the dpisim binary runs")
}

fn ok(o: &Output) {
    assert!(o.status.success(), "dpisim failed: {}", String::from_utf8_lossy(&o.stderr));
}

fn bytes(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn summary(dir: &Path) -> serde_json::Map<String, serde_json::Value> {
    let v: serde_json::Value = serde_json::from_slice(&bytes(&dir.join("summary.json"))).expect("JSON");
    v.as_object().expect("an object").clone()
}

/// The files a fluid run writes that must match byte for byte.
fn outputs(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = ["series.csv", "probes.csv", "probe_spectra.csv"].iter().map(|f| PathBuf::from(f)).collect();
    let mut vtk: Vec<PathBuf> = std::fs::read_dir(dir.join("sections"))
        .expect("sections/")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "vtk"))
        .map(|p| Path::new("sections").join(p.file_name().unwrap()))
        .collect();
    vtk.sort();
    assert!(vtk.len() >= 4, "sections at 0.5, 1.0, 1.5 and 2.0 ms: {vtk:?}");
    files.extend(vtk);
    files
}

fn assert_same_outputs(straight: &Path, resumed: &Path) {
    for f in outputs(straight) {
        assert!(bytes(&straight.join(&f)) == bytes(&resumed.join(&f)), "{} differs between the straight and the resumed run", f.display());
    }
    let (a, b) = (summary(straight), summary(resumed));
    let varies = |k: &str| k.contains("wall_time") || k.contains("per_second") || k == "real_time_factor" || k.starts_with("checkpoint") || k == "resumed_from_time_s";
    for (k, v) in &a {
        if !varies(k) {
            assert_eq!(Some(v), b.get(k), "summary.json key {k}");
        }
    }
}

#[test]
fn resumed_run_reproduces_the_uninterrupted_run_bitwise() {
    let dir = scratch("bitwise");
    let case = crate::fluid_scene::short_case(&dir);
    let straight = dir.join("straight");
    ok(&run(&case, &straight, &["--set", "case.end_time_s=0.002"]));
    // The first half, with checkpoints every 0.5 ms (the last one at its end, 1 ms).
    let resumed = dir.join("resumed");
    ok(&run(&case, &resumed, &["--set", "case.end_time_s=0.001", "--set", "output.checkpoint_interval_s=0.0005"]));
    let first_half = bytes(&resumed.join("checkpoint.bin"));
    let o = run(&case, &resumed, &["--set", "case.end_time_s=0.002", "--resume"]);
    ok(&o);
    assert!(String::from_utf8_lossy(&o.stderr).contains("resumed from"), "{}", String::from_utf8_lossy(&o.stderr));
    assert_same_outputs(&straight, &resumed);
    assert_eq!(summary(&resumed)["resumed_from_time_s"], 0.001);

    // Resumed from a checkpoint older than the folder's last row: the straight run's folder with
    // the 1 ms checkpoint; rows, probe samples and sections after 1 ms are written again.
    let again = dir.join("again");
    std::fs::create_dir_all(&again).expect("folder");
    for f in outputs(&straight).iter().chain([PathBuf::from("summary.json")].iter()) {
        if let Some(parent) = again.join(f).parent() {
            std::fs::create_dir_all(parent).expect("folder");
        }
        std::fs::copy(straight.join(f), again.join(f)).expect("copy");
    }
    std::fs::write(again.join("checkpoint.bin"), &first_half).expect("checkpoint copied");
    ok(&run(&case, &again, &["--set", "case.end_time_s=0.002", "--resume"]));
    assert_same_outputs(&straight, &again);

    // Format 1 (before the steady held value, the encoding's last field, a transient scene's
    // None: one zero byte) is read too: the same checkpoint in format 1 resumes the same way.
    assert_eq!((&first_half[8..12], first_half.last()), (&2u32.to_le_bytes()[..], Some(&0u8)), "format 2, ending in None");
    let mut v1 = first_half[..first_half.len() - 1].to_vec();
    v1[8..12].copy_from_slice(&1u32.to_le_bytes());
    std::fs::write(again.join("checkpoint.bin"), &v1).expect("checkpoint written");
    ok(&run(&case, &again, &["--set", "case.end_time_s=0.002", "--resume"]));
    assert_same_outputs(&straight, &again);
}

/// Bad input: a checkpoint of another case (the differing key named), a damaged one, none at all.
/// Each is refused with a non-zero exit before anything is written: the folder's series.csv is
/// left as it was.
#[test]
fn resume_refuses_another_case_a_damaged_checkpoint_and_a_missing_one() {
    let dir = scratch("refusals");
    let case = crate::fluid_scene::short_case(&dir);
    let out = dir.join("out");
    ok(&run(&case, &out, &["--set", "case.end_time_s=0.0005", "--set", "output.checkpoint_interval_s=0.0005"]));
    let series = bytes(&out.join("series.csv"));
    let checkpoint = bytes(&out.join("checkpoint.bin"));
    let refused = |extra: &[&str], expect: &str| {
        let mut args = vec!["--resume"];
        args.extend_from_slice(extra);
        let o = run(&case, &out, &args);
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        assert!(!o.status.success(), "resume accepted: {err}");
        assert!(err.contains(expect), "expected '{expect}' in: {err}");
        assert!(!err.contains("panicked"), "{err}");
        assert!(bytes(&out.join("series.csv")) == series, "series.csv changed by a refused resume");
    };
    refused(&["--set", "case.end_time_s=0.001", "--set", "fluid.limiter=quick"], "fluid.limiter");
    refused(&["--set", "case.end_time_s=0.001", "--set", "output.rerun.enabled=true"], "output.rerun.enabled");
    std::fs::write(out.join("checkpoint.bin"), &checkpoint[..checkpoint.len() / 2]).expect("truncated");
    refused(&["--set", "case.end_time_s=0.001"], "truncated or damaged");
    std::fs::write(out.join("checkpoint.bin"), b"not a checkpoint at all").expect("written");
    refused(&["--set", "case.end_time_s=0.001"], "not a dpisim checkpoint");
    std::fs::remove_file(out.join("checkpoint.bin")).expect("removed");
    refused(&["--set", "case.end_time_s=0.001"], "no checkpoint to resume from");

    // A steady run holds the drive at its value at the end time: on a ramp a later end time
    // would hold another value, so it is refused (the first run fails unconverged, its
    // checkpoint kept: a constant drive could be extended from it).
    let steady = dir.join("steady");
    let ramp = ["--set", "drive.mode=flow", "--set", "drive.profile.kind=paper_flow_ramp", "--set", "fluid.fidelity=steady",
        "--set", "geometry.cell_size_mm=1.0", "--set", "output.interval_s=0.0001", "--set", "output.section_interval_s=0",
        "--set", "output.checkpoint_interval_s=0.0001"];
    let first = run_as_given(&case, &steady, &[&ramp[..], &["--set", "case.end_time_s=0.0002"]].concat());
    assert!(!first.status.success() && steady.join("checkpoint.bin").exists(), "{}", String::from_utf8_lossy(&first.stderr));
    let o = run_as_given(&case, &steady, &[&ramp[..], &["--set", "case.end_time_s=0.0003", "--resume"]].concat());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("case.end_time_s: a steady run holds the drive"), "{err}");
}

/// Checkpoints hold the drive and fluid state only: a case with carriers (DEM contacts) or a live
/// drive (its input cannot be replayed) is refused at load, naming the key; a drive-only case
/// with a profile is accepted.
#[test]
fn checkpoints_are_refused_where_the_state_is_not_in_one() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("cases");
    let set = ["output.checkpoint_interval_s=0.001".to_string()];
    for (case, why) in [("dem_fill_cup.toml", "carriers"), ("lumped_live_input.toml", "live drive")] {
        let err = dpisim::case::load(&root.join(case), &set).expect_err("a checkpoint interval accepted").to_string();
        assert!(err.contains("output.checkpoint_interval_s") && err.contains(why), "{case}: {err}");
    }
    dpisim::case::load(&root.join("lumped_60lpm_0.3s.toml"), &set).expect("a drive-only case with checkpoints");
}

/// SIGINT stops a run cleanly at its next output row, as a control stop does: exit code 130,
/// summary.json `stopped` with reason `signal`, the checkpoint at the time of the last row; the
/// run then resumes from it to its end. Fails if the signal kills the process outright (no
/// summary, no checkpoint) or the stop leaves a checkpoint that does not match series.csv.
#[test]
fn interrupt_stops_cleanly_with_a_checkpoint_of_the_last_row() {
    let dir = scratch("interrupt");
    let case = crate::fluid_scene::short_case(&dir);
    let out = dir.join("out");
    let args = ["--set", "geometry.cell_size_mm=1.0", "--set", "output.interval_s=0.0001", "--set", "output.checkpoint_interval_s=0.01"];
    let child = Command::new(env!("CARGO_BIN_EXE_dpisim"))
        .args(["run", case.to_str().unwrap(), "--out", out.to_str().unwrap(), "--set", "case.end_time_s=1.0"])
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("dpisim runs");
    let rows = || std::fs::read_to_string(out.join("series.csv")).map_or(0, |t| t.lines().count().saturating_sub(1));
    let waited = std::time::Instant::now();
    while rows() < 3 {
        assert!(waited.elapsed().as_secs() < 120, "no rows after 120 s");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let killed = Command::new("kill").args(["-INT", &child.id().to_string()]).status().expect("kill runs");
    assert!(killed.success());
    let o = child.wait_with_output().expect("dpisim ends");
    assert_eq!(o.status.code(), Some(130), "{}", String::from_utf8_lossy(&o.stderr));
    let s = summary(&out);
    assert_eq!((s["status"].as_str(), s["stop_reason"].as_str()), (Some("stopped"), Some("signal")), "{s:?}");
    let text = std::fs::read_to_string(out.join("series.csv")).expect("series.csv");
    let last_time: f64 = text.lines().last().and_then(|l| l.split(',').next()).and_then(|t| t.parse().ok()).expect("a last row");
    assert_eq!(s["checkpoint_time_s"].as_f64(), Some(last_time), "the checkpoint is not of the last row");
    assert!(last_time < 1.0, "the run was not stopped early");
    let end = format!("case.end_time_s={}", last_time + 0.0003);
    ok(&run_as_given(&case, &out, &[&args[..], &["--resume", "--set", &end]].concat()));
    let s = summary(&out);
    assert_eq!((s["status"].as_str(), s["resumed_from_time_s"].as_f64()), (Some("completed"), Some(last_time)), "{s:?}");
    assert_eq!(rows(), text.lines().count() - 1 + 3, "three more rows after the resumed checkpoint");
}
