//! The command-line contract (DESIGN.md §6), exercised through the real `dpisim` binary.
//!
//! Law: every shipped case validates; a bad case (misspelt key, out-of-range value, missing
//! file, bad override) is refused with a non-zero exit code and a one-line message naming the key
//! or file — never a panic (exit code 101) and never a partial result. These tests fail if a
//! schema loses `deny_unknown_fields`, if validation misses a range, or if `run` pretends.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn dpisim(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dpisim")).args(args).output().expect("the dpisim binary runs")
}

fn text(o: &Output) -> (String, String) {
    (String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

fn cases_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("cases")
}

fn shipped_cases() -> Vec<PathBuf> {
    let mut cases: Vec<_> = std::fs::read_dir(cases_dir())
        .expect("cases/ exists")
        .map(|e| e.expect("readable entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    cases.sort();
    cases
}

/// A case file in a fresh temporary folder.
fn temp_case(body: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("case.toml");
    std::fs::write(&path, body).expect("write case");
    (dir, path)
}

/// Asserts a refusal: non-zero exit, no panic, and the first error line names `needle`.
fn assert_refused(o: &Output, needle: &str) {
    let (_, err) = text(o);
    assert!(!o.status.success(), "expected failure, got success; stderr: {err}");
    assert_ne!(o.status.code(), Some(101), "panicked: {err}");
    assert!(!err.contains("panicked"), "panicked: {err}");
    let first = err.lines().find(|l| l.starts_with("error:")).unwrap_or("");
    assert!(first.contains(needle), "error line should name '{needle}': {err}");
}

#[test]
fn every_shipped_case_passes_check() {
    let cases = shipped_cases();
    assert!(cases.len() >= 8, "the paper's 8 cases are shipped, found {}", cases.len());
    for case in cases {
        let o = dpisim(&["check", case.to_str().unwrap()]);
        let (out, err) = text(&o);
        assert!(o.status.success(), "{}: {err}", case.display());
        assert!(out.contains("# ok:"), "{}: {out}", case.display());
    }
}

#[test]
fn check_prints_every_default_with_units() {
    let (_d, path) = temp_case("[case]\nname = \"minimal\"\n");
    let o = dpisim(&["check", path.to_str().unwrap()]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    for key in ["end_time_s = 1.4  # default", "diameter_min_um = 212.0  # default", "density_kg_m3 = 1.16  # default"] {
        assert!(out.contains(key), "missing '{key}' in:\n{out}");
    }
    assert!(out.contains("name = \"minimal\"\n"), "given values are not marked as defaults:\n{out}");
    // The printed resolution is itself a valid case that resolves to the same values.
    let (_d2, again) = temp_case(&out);
    let o2 = dpisim(&["check", again.to_str().unwrap()]);
    assert!(o2.status.success(), "{}", text(&o2).1);
}

#[test]
fn misspelt_key_is_refused_naming_it() {
    let (_d, path) = temp_case("[case]\nname = \"x\"\n[carriers]\ndiamter_min_um = 200\n");
    let o = dpisim(&["check", path.to_str().unwrap()]);
    assert_refused(&o, "diamter_min_um");
    assert_refused(&o, "carriers");
}

#[test]
fn negative_diameter_is_refused_naming_the_key() {
    let (_d, path) = temp_case("[case]\nname = \"x\"\n[carriers]\ndiameter_min_um = -5\n");
    let o = dpisim(&["check", path.to_str().unwrap()]);
    assert_refused(&o, "carriers.diameter_min_um: expected a finite value > 0, found -5");
}

#[test]
fn missing_stl_is_refused_naming_the_file() {
    let (_d, path) = temp_case("[case]\nname = \"x\"\n[geometry]\nsource = \"stl\"\n[geometry.stl]\npath = \"nowhere.stl\"\n");
    let o = dpisim(&["check", path.to_str().unwrap()]);
    let (_, err) = text(&o);
    assert!(!o.status.success() && o.status.code() != Some(101), "{err}");
    assert!(err.contains("geometry.stl") && err.contains("nowhere.stl"), "{err}");
}

#[test]
fn open_stl_is_refused_at_check_naming_the_file() {
    let (dir, path) = temp_case("[case]\nname = \"x\"\n[geometry]\nsource = \"stl\"\n[geometry.stl]\npath = \"open.stl\"\n");
    let one_triangle = "solid a\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid a\n";
    std::fs::write(dir.path().join("open.stl"), one_triangle).unwrap();
    let o = dpisim(&["check", path.to_str().unwrap()]);
    assert_refused(&o, "open.stl");
    assert_refused(&o, "not closed");
}

#[test]
fn override_is_validated_like_the_file() {
    let case = cases_dir().join("nexthaler_60lpm_0.3s.toml");
    let check = |set: &str| dpisim(&["check", case.to_str().unwrap(), "--set", set]);
    // `--set set` passes check, and the resolved case it prints holds `printed`
    let accepted = |set: &str, printed: &str| {
        let o = check(set);
        let (out, err) = text(&o);
        assert!(o.status.success(), "{set}: {err}");
        assert!(out.contains(printed), "{set}: {out}");
    };
    assert_refused(&check("carriers.restitution_unknown=1"), "restitution_unknown");
    assert_refused(&check("fluid.density_kg_m3=-1"), "fluid.density_kg_m3");
    assert_refused(&check("stream.zenoh.close_linger_s=-1"), "stream.zenoh.close_linger_s");
    assert_refused(&check("fluid.initial_perturbation_m_s=-0.1"), "fluid.initial_perturbation_m_s");
    assert_refused(&check("fluid.limiter=superbee"), "fluid.limiter: unknown variant `superbee`, expected one of `van_leer`, `koren`, `quick`");
    accepted("carriers.particle_wall.restitution=0.3", "restitution = 0.3\n");
    accepted("fluid.limiter=koren", "limiter = \"koren\"\n");
    assert_refused(&check("fluid.projection=never"), "fluid.projection: unknown variant `never`, expected `each_stage` or `final`");
    accepted("fluid.projection=final", "projection = \"final\"\n");
    let sudden = cases_dir().join("rig_sudden_dp_60lpm.toml");
    let o = dpisim(&["check", sudden.to_str().unwrap(), "--set", "fluid.fidelity=steady", "--set", "fluid.steady_pressure_drop_window_s=0.01"]);
    assert_refused(&o, "fluid.steady_pressure_drop_window_s: expected 0 under drive.mode = \"pressure\"");
}

#[test]
fn syntax_error_names_the_file() {
    let (_d, path) = temp_case("[case\nname = \"x\"\n");
    let o = dpisim(&["check", path.to_str().unwrap()]);
    assert_refused(&o, "case.toml");
}

/// Every stage exists since e19910c: the paper's coupled case is no longer refused (exit code 2,
/// "this build lacks stages"); it runs, naming its stages. Shortened to 0.5 ms with 5 inserted
/// carriers and 5 fines (the case itself would fill the cup and run up to 1.4 s).
#[test]
fn run_of_the_coupled_case_names_its_stages() {
    let case = cases_dir().join("nexthaler_60lpm_0.3s.toml");
    let out = tempfile::tempdir().expect("temp dir");
    let mut args = vec!["run", case.to_str().unwrap(), "--out", out.path().to_str().unwrap()];
    for set in ["carriers.initial=insert", "carriers.insertion.count=5", "fines.count=5", "case.end_time_s=0.0005", "output.interval_s=0.0005", "output.section_interval_s=0"] {
        args.extend(["--set", set]);
    }
    let o = dpisim(&args);
    let (_, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("(stages: drive, fluid, coupling_to_particles, dem, coupling_to_fluid, tracers, observe)"), "{err}");
    assert!(out.path().join("series.csv").is_file() && out.path().join("particles.csv").is_file());
}

/// The drive-only scene runs today: series.csv and summary.json follow the output contract, the
/// dose protector opens when eq. (A2) at 60 L/min / 0.3 s reaches 2 kPa (38.1 ms, the paper's
/// Table B.1 fit; ±0.1 ms since the instant is found by bisection, not at the 1 ms output step),
/// the final flow rate is the lumped model's sqrt(4.53 kPa)/R (R = 0.0355: 59.95 L/min, to 1e-9),
/// and the summary's inhaled volume is the trapezoid of the series' flow column (to 1e-9 L).
#[test]
fn lumped_run_follows_the_output_contract() {
    let case = cases_dir().join("lumped_60lpm_0.3s.toml");
    let out = tempfile::tempdir().expect("temp dir");
    let o = dpisim(&["run", case.to_str().unwrap(), "--out", out.path().to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o).1);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("summary.json")).unwrap()).unwrap();
    for key in ["case_name", "sim_time_s", "wall_time_s", "real_time_factor", "drive_steps"] {
        assert!(summary.get(key).is_some(), "summary lacks {key}: {summary}");
    }
    let t_dp = summary["dose_protector_time_s"].as_f64().unwrap();
    assert!((t_dp - 0.0381).abs() < 1e-4, "dose protector at {t_dp} s");
    let q_final = summary["final_flow_rate_lpm"].as_f64().unwrap();
    assert!((q_final - 4.53f64.sqrt() / 0.0355).abs() < 1e-9, "{q_final}");

    let mut reader = csv::Reader::from_path(out.path().join("series.csv")).unwrap();
    let header: Vec<String> = reader.headers().unwrap().iter().map(String::from).collect();
    assert_eq!(header, ["time_s", "pressure_drop_pa", "flow_rate_lpm", "inhaled_volume_l", "dose_protector_open"]);
    let rows: Vec<Vec<f64>> =
        reader.records().map(|r| r.unwrap().iter().map(|v| v.parse().unwrap()).collect()).collect();
    assert_eq!(rows.len(), 1401, "one row per 1 ms output interval over 1.4 s, plus t = 0");
    let volume_l: f64 = rows.windows(2).map(|w| 0.5 * (w[1][0] - w[0][0]) * (w[0][2] + w[1][2]) / 60.0).sum();
    let summary_volume = summary["inhaled_volume_l"].as_f64().unwrap();
    assert!((volume_l - summary_volume).abs() < 1e-9, "{volume_l} vs {summary_volume}");
    let first_open = rows.iter().find(|r| r[4] == 1.0).unwrap()[0];
    assert!(first_open >= t_dp && first_open < t_dp + 1e-3, "{first_open}");
}

/// Progress in a log (stderr not a terminal): a line every `DPISIM_PROGRESS_S` seconds of wall
/// time with the simulated time, its share of the end time and the time left; none for the last
/// row (the summary follows). Here every row but the last, the interval being a microsecond.
#[test]
fn run_reports_progress_lines_in_a_log() {
    let dir = tempfile::tempdir().expect("temp dir");
    let case = cases_dir().join("lumped_60lpm_0.3s.toml");
    let out = dir.path().join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_dpisim"))
        .args(["run", case.to_str().unwrap(), "--out", out.to_str().unwrap(), "--set", "output.interval_s=0.05"])
        .env("DPISIM_PROGRESS_S", "0.000001")
        .output()
        .expect("the dpisim binary runs");
    let (_, err) = text(&o);
    assert!(o.status.success(), "{err}");
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("dpisim run: t ")).collect();
    let rows = std::fs::read_to_string(out.join("series.csv")).expect("series.csv").lines().count() - 1;
    assert!(!lines.is_empty() && lines.len() < rows, "{} progress lines for {rows} rows:\n{err}", lines.len());
    assert!(lines.iter().any(|l| l.contains(" of 1.4 s, Q ") && l.contains(" %), wall ") && l.contains("s left at this pace")), "{err}");
}

/// `dpisim estimate --json` on the paper's reference case: the report's keys and physically sane
/// values (the paper's own ranges are checked by the library's unit tests in observe::estimate).
#[test]
fn estimate_prints_the_paper_estimates_as_json() {
    let case = cases_dir().join("nexthaler_60lpm_0.3s.toml");
    let o = dpisim(&["estimate", case.to_str().unwrap(), "--json"]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    let r: serde_json::Value = serde_json::from_str(&out).expect("the report is JSON");
    assert_eq!(r["device"], "test_rig");
    assert_eq!(r["dose_protector_enabled"], true);
    let trigger = r["trigger_time_s"].as_f64().expect("trigger reached");
    assert!(trigger > 0.0 && trigger < 0.1, "trigger at {trigger} s");
    let rig = &r["rig"];
    let plateau = &rig["plateau"];
    let q = plateau["flow_rate_lpm"].as_f64().unwrap();
    assert!((q - 60.0).abs() < 1.0, "plateau flow {q} L/min");
    let delta = plateau["thickness_um"].as_f64().unwrap();
    assert!(delta > 100.0 && delta < 1000.0, "plateau delta {delta} um");
    // The layer thins as the flow grows.
    let rows = rig["boundary_layer"].as_array().unwrap();
    assert!(rows.len() >= 5);
    let deltas: Vec<f64> = rows.iter().map(|l| l["thickness_um"].as_f64().unwrap()).collect();
    assert!(deltas.windows(2).all(|w| w[1] <= w[0]), "delta not decreasing: {deltas:?}");
    for f in rig["fine_at_rest"].as_array().unwrap() {
        for key in ["drag_n", "lift_n", "weight_n", "drag_over_weight", "lift_over_weight"] {
            let v = f[key].as_f64().unwrap_or(f64::NAN);
            assert!(v.is_finite() && v > 0.0, "{key} = {v}");
        }
        assert!(f["air_lifts_it"].is_boolean());
    }
    let residence = rig["residence"].as_array().unwrap();
    assert_eq!(residence.len(), 4);
    for row in residence {
        let release = row["release_time_s"].as_f64().unwrap();
        let exit = row["exit_time_s"].as_f64().expect("exits");
        let with_layer = row["exit_time_with_boundary_layer_s"].as_f64().expect("exits");
        assert!(release < exit && exit <= with_layer && with_layer < 1.4, "{row}");
        assert!(row["paper"].is_string());
    }
    assert_eq!(residence.iter().filter(|r| r["is_case_release"] == true).count(), 2);
    assert!(r["not_estimated"].as_array().is_some_and(|n| !n.is_empty()));
}

/// `dpisim estimate --run DIR` prints a run's measured values beside the estimates, and a
/// folder without summary.json is refused by name.
#[test]
fn estimate_beside_a_run_prints_its_measured_values_and_names_a_missing_summary() {
    let dir = tempfile::tempdir().expect("temp dir");
    let case = cases_dir().join("nexthaler_60lpm_0.3s.toml");
    let missing = dpisim(&["estimate", case.to_str().unwrap(), "--run", dir.path().to_str().unwrap()]);
    let (_, err) = text(&missing);
    assert!(!missing.status.success() && err.contains("summary.json") && !err.contains("panicked"), "{err}");
    std::fs::write(dir.path().join("summary.json"), r#"{"dose_protector_time_s": 0.0381, "fines_peak_time_s": 0.0535}"#).unwrap();
    let o = dpisim(&["estimate", case.to_str().unwrap(), "--run", dir.path().to_str().unwrap()]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    let beside = out.split("## Beside the run").nth(1).expect("the beside-the-run table");
    assert!(beside.lines().any(|l| l.starts_with("dose protector opens") && l.contains("38.1")), "{beside}");
    assert!(beside.lines().any(|l| l.starts_with("fines exit") && l.contains("53.5")), "{beside}");
}

/// `dpisim validate` exits 0 when every claim holds and 1 when one leaves its tolerance, naming
/// it; here on the lumped 60/0.3 case (milliseconds): its final pressure drop is eq. (A2)'s
/// plateau 3 p0 = 4.53 kPa, a claim of 4.53 kPa +-1 % holds, one of 4.0 kPa +-1 % does not.
#[test]
fn validate_exits_one_when_a_claim_leaves_its_tolerance() {
    let dir = tempfile::tempdir().expect("temp dir");
    let lumped = cases_dir().join("lumped_60lpm_0.3s.toml");
    let claims = |reference: f64| {
        format!(
            "[[claim]]\nname = \"plateau\"\nclaim = \"eq. (A2) plateau\"\ncase = \"{}\"\nmeasure = {{ summary = \"final_pressure_drop_pa\" }}\n\
             reference = {reference:?}\nreference_source = \"Table B.1\"\ntolerance = 0.01\n\n\
             [[claim]]\nname = \"peak_flow\"\nclaim = \"Q_max\"\ncase = \"{}\"\nmeasure = {{ series_at = {{ column = \"flow_rate_lpm\", time_s = 1.4 }} }}\n\
             reference = 60.0\nreference_source = \"the profile\"\ntolerance = 0.01\n",
            lumped.display(),
            lumped.display()
        )
    };
    for (reference, code) in [(4530.0, 0), (4000.0, 1)] {
        let file = dir.path().join(format!("claims_{code}.toml"));
        std::fs::write(&file, claims(reference)).unwrap();
        let out = dir.path().join(format!("out_{code}"));
        let o = dpisim(&["validate", file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
        let (stdout, err) = text(&o);
        assert_eq!(o.status.code(), Some(code), "reference {reference}: {stdout}{err}");
        let results: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("validate.json")).unwrap()).unwrap();
        assert_eq!(results[0]["passed"], code == 0, "{results}");
        assert_eq!(results[1]["passed"], true, "{results}");
        let line = stdout.lines().find(|l| l.starts_with("plateau")).expect("the claim's line");
        assert!(line.ends_with(if code == 0 { "ok" } else { "FAIL: outside the tolerance" }), "{line}");
    }
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, claims(4530.0).replace("tolerance = 0.01\n\n", "tolerance = 3.0\n\n")).unwrap();
    let o = dpisim(&["validate", bad.to_str().unwrap()]);
    let (_, err) = text(&o);
    assert!(!o.status.success() && err.contains("bad.toml") && err.contains("tolerance") && !err.contains("panicked"), "{err}");
}
