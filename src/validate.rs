//! `dpisim validate`: the headline claims of VALIDATION.md that need a full run, each checked
//! against its tolerance, with a non-zero exit when one leaves it.
//!
//! A claims file (`cases/validate/claims.toml`) lists `[[claim]]` tables: a case file
//! (relative to the claims file), `--set` overrides, what to measure in the run's outputs, the reference value,
//! where the reference comes from and the relative tolerance. Claims on the same case and
//! overrides share one run. Every run is a `dpisim run` process of this binary (its own output
//! folder under the validation folder, `RAYON_NUM_THREADS` set so that `jobs` runs at once do not
//! oversubscribe the cores); a run that fails, or a measure that cannot be read, fails its claims
//! with the reason. `validate.json` in the validation folder holds every claim's result.
//!
//! What can be measured ([`Measure`]): a number of summary.json; a series.csv column at a time
//! (linear interpolation between rows); the start-up relaxation time tau* of eq. (1) fitted to a
//! series column (`observe::relaxation`, as `dpisim fit-relaxation` does).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use serde::{Deserialize, Serialize};

/// The claims file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClaimsFile {
    pub claim: Vec<Claim>,
}

/// One claim: a run, a measure, a reference and a tolerance.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Claim {
    /// Short unique name (`--only` matches a part of it).
    pub name: String,
    /// The claim as VALIDATION.md words it.
    pub claim: String,
    /// Case file, relative to the claims file.
    pub case: PathBuf,
    /// `--set` overrides of the run.
    #[serde(default)]
    pub set: Vec<String>,
    pub measure: Measure,
    pub reference: f64,
    /// Where the reference comes from (the paper's table, an analytic value, a pinned measurement).
    pub reference_source: String,
    /// Relative tolerance: |measured - reference| <= tolerance |reference|.
    pub tolerance: f64,
}

/// What a claim reads from its run's outputs.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Measure {
    /// A number of summary.json, by key.
    Summary(String),
    /// A series.csv column at a time, s (linear between rows; the time within the series).
    SeriesAt { column: String, time_s: f64 },
    /// tau* of eq. (1), in ms, fitted to a series.csv column (default `flow_rate_lpm`) with
    /// `sines` damped sines over t <= `to_s`.
    RelaxationTauMs {
        #[serde(default = "default_relaxation_column")]
        column: String,
        sines: usize,
        to_s: f64,
    },
}

fn default_relaxation_column() -> String {
    "flow_rate_lpm".into()
}

/// One claim's result.
#[derive(Debug, Clone, Serialize)]
pub struct ClaimResult {
    pub name: String,
    pub claim: String,
    pub command: String,
    pub measured: Option<f64>,
    pub reference: f64,
    pub reference_source: String,
    pub tolerance: f64,
    /// (measured - reference) / |reference|.
    pub relative_error: Option<f64>,
    pub passed: bool,
    /// Why there is no measured value (a failed run, a missing key or column).
    pub error: Option<String>,
    /// Wall time of the claim's run, s.
    pub run_wall_s: f64,
}

/// Errors of the claims file.
#[derive(Debug, thiserror::Error)]
pub enum ValidateError {
    #[error("{path}: {message}")]
    File { path: String, message: String },
}

/// Reads and checks the claims file: unique names, finite references, tolerances in (0, 1],
/// case files that exist.
pub fn load(path: &Path) -> Result<(ClaimsFile, PathBuf), ValidateError> {
    let err = |message: String| ValidateError::File { path: path.display().to_string(), message };
    let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
    let file: ClaimsFile = toml::from_str(&text).map_err(|e| err(e.to_string()))?;
    let base = path.parent().unwrap_or(Path::new(".")).to_path_buf();
    let mut seen = std::collections::BTreeSet::new();
    for (i, c) in file.claim.iter().enumerate() {
        let at = format!("claim[{i}] (`{}`)", c.name);
        if !seen.insert(c.name.clone()) {
            return Err(err(format!("{at}: the name is used twice")));
        }
        if !c.reference.is_finite() {
            return Err(err(format!("{at}: reference must be a finite number, found {}", c.reference)));
        }
        if !(c.tolerance > 0.0 && c.tolerance <= 1.0) {
            return Err(err(format!("{at}: tolerance is relative, in (0, 1]; found {}", c.tolerance)));
        }
        if !base.join(&c.case).is_file() {
            return Err(err(format!("{at}: case file {} not found", base.join(&c.case).display())));
        }
    }
    Ok((file, base))
}

/// The measured value of `measure` in the run folder `dir`.
pub fn measure(measure: &Measure, dir: &Path) -> Result<f64, String> {
    match measure {
        Measure::Summary(key) => {
            let path = dir.join("summary.json");
            let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
            let summary: serde_json::Value = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
            summary.get(key).and_then(serde_json::Value::as_f64).ok_or_else(|| format!("summary.json has no number `{key}`"))
        }
        Measure::SeriesAt { column, time_s } => {
            let (t, v) = crate::observe::relaxation::read_series(&dir.join("series.csv"), column, 0.0, f64::INFINITY).map_err(|e| e.to_string())?;
            interpolate(&t, &v, *time_s).ok_or_else(|| format!("series.csv covers {:?}..{:?} s, not {time_s} s", t.first(), t.last()))
        }
        Measure::RelaxationTauMs { column, sines, to_s } => {
            let (t, q) = crate::observe::relaxation::read_series(&dir.join("series.csv"), column, 0.0, *to_s).map_err(|e| e.to_string())?;
            let fit = crate::observe::relaxation::fit(&t, &q, *sines).map_err(|e| e.to_string())?;
            Ok(fit.eq1.tau_s * 1e3)
        }
    }
}

/// Linear interpolation of (t, v) at `at` (None outside the samples, by more than 1e-12 s).
fn interpolate(t: &[f64], v: &[f64], at: f64) -> Option<f64> {
    let (first, last) = (*t.first()?, *t.last()?);
    if at < first - 1e-12 || at > last + 1e-12 {
        return None;
    }
    if t.len() == 1 {
        return Some(v[0]);
    }
    crate::profile::series::interpolate(t, v, at.clamp(first, last))
}

/// Whether `measured` lies within the claim's tolerance, and its relative error.
pub fn check(claim: &Claim, measured: f64) -> (bool, f64) {
    let rel = (measured - claim.reference) / claim.reference.abs();
    (measured.is_finite() && rel.abs() <= claim.tolerance, rel)
}

/// How the claims are run.
#[derive(Debug, Clone)]
pub struct Options {
    /// The dpisim binary to run the cases with.
    pub exe: PathBuf,
    /// The validation folder: a run folder per distinct run, and validate.json.
    pub out: PathBuf,
    /// Runs at once.
    pub jobs: usize,
    /// Threads per run (`RAYON_NUM_THREADS`).
    pub threads: usize,
    /// Take a run folder whose summary.json says "completed" as it is instead of running again.
    pub reuse: bool,
}

/// A distinct run: the case (relative to the claims file) and its overrides.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
struct RunKey {
    case: PathBuf,
    set: Vec<String>,
}

/// `a/b/../c` as `a/c` (lexically: the claims' cases are `../x.toml` beside the claims folder).
pub fn tidy(path: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in path.components() {
        match c {
            std::path::Component::ParentDir if out.file_name().is_some() => {
                out.pop();
            }
            std::path::Component::CurDir => {}
            c => out.push(c),
        }
    }
    out
}

/// The command line of a run, as a user would type it (for the report).
pub fn command_line(case: &Path, set: &[String]) -> String {
    let mut s = format!("dpisim run {}", tidy(case).display());
    for o in set {
        s.push_str(&format!(" --set '{o}'"));
    }
    s
}

/// Runs the claims (`jobs` runs at once), prints a line as each run ends, and returns every
/// claim's result in the file's order.
pub fn run(claims: &[Claim], base: &Path, opts: &Options) -> std::io::Result<Vec<ClaimResult>> {
    std::fs::create_dir_all(&opts.out)?;
    let mut runs: BTreeMap<RunKey, String> = BTreeMap::new();
    for c in claims {
        let key = RunKey { case: c.case.clone(), set: c.set.clone() };
        let n = runs.len();
        runs.entry(key).or_insert_with(|| format!("run{n:02}_{}", c.case.file_stem().map_or("case".into(), |s| s.to_string_lossy().into_owned())));
    }
    let list: Vec<(RunKey, String)> = runs.into_iter().collect();
    let next = AtomicUsize::new(0);
    let outcomes: Mutex<BTreeMap<String, (Result<(), String>, f64)>> = Mutex::new(BTreeMap::new());
    std::thread::scope(|s| {
        for _ in 0..opts.jobs.max(1) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    let Some((key, folder)) = list.get(i) else { break };
                    let dir = opts.out.join(folder);
                    let started = Instant::now();
                    let result = run_one(opts, &base.join(&key.case), &key.set, &dir);
                    let wall = started.elapsed().as_secs_f64();
                    eprintln!(
                        "dpisim validate: {} in {wall:.0} s: {}",
                        command_line(&base.join(&key.case), &key.set),
                        result.as_ref().map_or_else(|e| format!("FAILED ({e})"), |_| "completed".into())
                    );
                    outcomes.lock().expect("no poisoned lock").insert(folder.clone(), (result, wall));
                }
            });
        }
    });
    let outcomes = outcomes.into_inner().expect("no poisoned lock");
    let folder_of: BTreeMap<&RunKey, &String> = list.iter().map(|(k, f)| (k, f)).collect();
    let results = claims
        .iter()
        .map(|c| {
            let key = RunKey { case: c.case.clone(), set: c.set.clone() };
            let folder = folder_of[&key];
            let (outcome, wall) = &outcomes[folder.as_str()];
            let value = outcome.clone().and_then(|()| measure(&c.measure, &opts.out.join(folder)));
            let (measured, error) = match value {
                Ok(v) => (Some(v), None),
                Err(e) => (None, Some(e)),
            };
            let (passed, rel) = measured.map_or((false, None), |m| {
                let (p, r) = check(c, m);
                (p, Some(r))
            });
            ClaimResult {
                name: c.name.clone(),
                claim: c.claim.clone(),
                command: command_line(&base.join(&c.case), &c.set),
                measured,
                reference: c.reference,
                reference_source: c.reference_source.clone(),
                tolerance: c.tolerance,
                relative_error: rel,
                passed,
                error,
                run_wall_s: *wall,
            }
        })
        .collect();
    Ok(results)
}

/// One `dpisim run` into `dir` (or the folder as it is, with `reuse` and a completed summary).
fn run_one(opts: &Options, case: &Path, set: &[String], dir: &Path) -> Result<(), String> {
    let completed = |dir: &Path| {
        std::fs::read_to_string(dir.join("summary.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .is_some_and(|s| s["status"] == "completed")
    };
    if opts.reuse && completed(dir) {
        return Ok(());
    }
    let mut cmd = Command::new(&opts.exe);
    cmd.arg("run").arg(case).arg("--out").arg(dir).env("RAYON_NUM_THREADS", opts.threads.to_string());
    for o in set {
        cmd.args(["--set", o]);
    }
    let output = cmd.output().map_err(|e| format!("{}: {e}", opts.exe.display()))?;
    std::fs::write(dir.join("validate_run.log"), &output.stderr).map_err(|e| format!("{}: {e}", dir.display()))?;
    if !output.status.success() || !completed(dir) {
        let tail: String = String::from_utf8_lossy(&output.stderr).lines().rev().take(3).collect::<Vec<_>>().join(" | ");
        return Err(format!("exit {}: {tail}", output.status));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn claim(measure: Measure, reference: f64, tolerance: f64) -> Claim {
        Claim {
            name: "c".into(),
            claim: "c".into(),
            case: "x.toml".into(),
            set: vec![],
            measure,
            reference,
            reference_source: "test".into(),
            tolerance,
        }
    }

    /// The tolerance is relative to |reference| and inclusive; NaN never passes.
    #[test]
    fn check_is_relative_inclusive_and_refuses_nan() {
        let c = claim(Measure::Summary("k".into()), -4.0, 0.25);
        assert_eq!(check(&c, -5.0), (true, -0.25));
        assert!(!check(&c, -5.01).0 && !check(&c, f64::NAN).0);
    }

    /// The three measures read a run folder: a summary key, a column at a time between rows,
    /// and eq. (1)'s tau* of a series that is exactly Q tanh(t / tau).
    #[test]
    fn measures_read_the_summary_the_series_and_fit_tau() {
        let dir = tempfile::tempdir().expect("temp dir");
        std::fs::write(dir.path().join("summary.json"), r#"{"final_pressure_drop_pa": 4422.5, "status": "completed"}"#).unwrap();
        let mut csv = String::from("time_s,flow_rate_lpm\n");
        for i in 0..=200 {
            let t = i as f64 * 5e-5;
            csv.push_str(&format!("{t},{}\n", 60.0 * (t / 0.9e-3).tanh()));
        }
        std::fs::write(dir.path().join("series.csv"), csv).unwrap();
        assert_eq!(measure(&Measure::Summary("final_pressure_drop_pa".into()), dir.path()), Ok(4422.5));
        assert!(measure(&Measure::Summary("nope".into()), dir.path()).unwrap_err().contains("nope"));
        let at = measure(&Measure::SeriesAt { column: "flow_rate_lpm".into(), time_s: 1.025e-3 }, dir.path()).unwrap();
        let (a, b) = (60.0 * (1.0e-3f64 / 0.9e-3).tanh(), 60.0 * (1.05e-3f64 / 0.9e-3).tanh());
        assert!((at - 0.5 * (a + b)).abs() < 1e-9, "{at}");
        assert!(measure(&Measure::SeriesAt { column: "flow_rate_lpm".into(), time_s: 0.5 }, dir.path()).is_err());
        let tau = measure(&Measure::RelaxationTauMs { column: "flow_rate_lpm".into(), sines: 0, to_s: 0.01 }, dir.path()).unwrap();
        assert!((tau - 0.9).abs() < 1e-3, "tau* {tau} ms");
    }

    #[test]
    fn tidy_drops_parent_steps_lexically() {
        assert_eq!(tidy(Path::new("cases/validate/../rig.toml")), PathBuf::from("cases/rig.toml"));
        assert_eq!(tidy(Path::new("../x/./y.toml")), PathBuf::from("../x/y.toml"));
    }

    /// The shipped claims file loads: unique names, existing cases, sane tolerances.
    #[test]
    fn shipped_claims_file_loads() {
        let (file, _) = load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/cases/validate/claims.toml"))).expect("cases/validate/claims.toml");
        assert!(file.claim.len() >= 8, "{} claims", file.claim.len());
    }
}
