//! The relaxation fit of the paper's eq. (1) (`observe::relaxation`, `dpisim fit-relaxation`):
//! Q(t) = Q_max [tanh(t/tau*) + e^(-t/tau*) sum_i a_i sin(w_i t)].
//!
//! Laws and contracts, each with its tolerance and why:
//! - a pure tanh (no noise, non-uniform t) is recovered exactly: tau*, Q_max to 1e-6 relative
//!   (the golden-section search closes its bracket to ~1e-14 in ln tau; 1e-6 leaves room for
//!   round-off of the least-squares solve, and fails on any bias of the method);
//! - a series from eq. (1) with tau* = 3 ms, Q_max = 60 L/min and one or two damped sines at
//!   non-uniform t over 20 ms, with 1 % Gaussian noise (sigma = 0.6 L/min): tau* within 2 %,
//!   Q_max within 0.5 %, each frequency within 2 %. Why these: the least-squares standard error
//!   with ~200 samples and sigma / Q_max = 1 % is about 0.3 % for tau* (the rise holds ~40
//!   samples), under 0.1 % for Q_max (the plateau ~130 samples: 1 % / sqrt(130)), and ~0.5 % for
//!   a sine seen over a few periods before it damps out; the bounds are about 5 standard errors,
//!   so a correct fit passes with any seed while a search stuck on a wrong periodogram peak, a
//!   biased tau or a missed sine (errors of 10 % and more) fails. The seed is fixed (the test is
//!   deterministic);
//! - bad input gives an error naming the problem (too few samples, a non-finite value with its
//!   index, time not increasing, a series that never rises), never a panic; the CLI names the
//!   file, line and column of a bad CSV value and a missing column, exit non-zero;
//! - a short run through `dpisim run` (the short rig of `fluid_scene`, laminar, 1 mm, a constant
//!   pressure drop from rest) fitted by `dpisim fit-relaxation`: tau* positive and finite, and
//!   the fitted eq. (1) reproduces the run's Q(t) within the tolerance stated at the test.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use dpisim::observe::relaxation::{self, Eq1Fit, RelaxationError};

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("relaxation").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

fn dpisim(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dpisim")).args(args).output().expect("the dpisim binary runs")
}

/// splitmix64: a fixed, dependency-free pseudo-random sequence in [0, 1).
struct Rng(u64);
impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Standard normal (Box-Muller).
    fn normal(&mut self) -> f64 {
        let (u, v) = (self.uniform().max(1e-300), self.uniform());
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }
}

/// `n` strictly increasing, non-uniform times over (0, span]: a stretched grid (denser early,
/// where the rise is) with each point jittered within its half cell.
fn nonuniform_times(n: usize, span: f64, rng: &mut Rng) -> Vec<f64> {
    (1..=n).map(|i| span * ((i as f64 - 0.5 * rng.uniform()) / n as f64).powf(1.25)).collect()
}

fn eq1(t: f64, tau: f64, q_max: f64, sines: &[(f64, f64)]) -> f64 {
    let osc: f64 = sines.iter().map(|(a, f)| a * (2.0 * std::f64::consts::PI * f * t).sin()).sum();
    q_max * ((t / tau).tanh() + (-t / tau).exp() * osc)
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

#[test]
fn pure_tanh_is_recovered_exactly() {
    let mut rng = Rng(7);
    let t = nonuniform_times(150, 0.02, &mut rng);
    let q: Vec<f64> = t.iter().map(|&t| eq1(t, 3e-3, 60.0, &[])).collect();
    let fit = relaxation::fit(&t, &q, 0).expect("fit");
    for f in [&fit.eq1, &fit.tanh_only] {
        assert!(rel(f.tau_s, 3e-3) < 1e-6, "tau* {} s, expected 3e-3", f.tau_s);
        assert!(rel(f.q_max, 60.0) < 1e-6, "Q_max {}, expected 60", f.q_max);
        assert!(f.rms_residual_rel < 1e-6, "rms {}", f.rms_residual_rel);
    }
    println!("pure tanh: tau* {:.9e} s, Q_max {:.9}, rms {:.1e}", fit.eq1.tau_s, fit.eq1.q_max, fit.eq1.rms_residual_rel);
}

fn check_noisy(sines: &[(f64, f64)], seed: u64) -> Eq1Fit {
    let (tau, q_max, span) = (3e-3, 60.0, 0.02);
    let mut rng = Rng(seed);
    let t = nonuniform_times(200, span, &mut rng);
    let q: Vec<f64> = t.iter().map(|&t| eq1(t, tau, q_max, sines) + 0.01 * q_max * rng.normal()).collect();
    let fit = relaxation::fit(&t, &q, sines.len()).expect("fit");
    let e = fit.eq1.clone();
    println!(
        "{} sine(s), seed {seed}: tau* {:.4} ms ({:+.2} %), Q_max {:.3} ({:+.3} %), f {:?} Hz, a {:?}, rms {:.3} %; tanh only tau* {:.4} ms",
        sines.len(),
        e.tau_s * 1e3,
        100.0 * (e.tau_s / tau - 1.0),
        e.q_max,
        100.0 * (e.q_max / q_max - 1.0),
        e.frequencies_hz,
        e.amplitudes,
        100.0 * e.rms_residual_rel,
        fit.tanh_only.tau_s * 1e3,
    );
    assert!(rel(e.tau_s, tau) < 0.02, "tau* {} s, expected {tau} (2 %)", e.tau_s);
    assert!(rel(e.q_max, q_max) < 0.005, "Q_max {}, expected {q_max} (0.5 %)", e.q_max);
    // Each true frequency is matched by one found (the order found is by strength).
    for &(_, f) in sines {
        let best = e.frequencies_hz.iter().map(|g| rel(*g, f)).fold(f64::INFINITY, f64::min);
        assert!(best < 0.02, "no frequency within 2 % of {f} Hz: found {:?}", e.frequencies_hz);
    }
    // The residual is the noise: 1 % of Q_max, to +-20 % (200 samples).
    assert!((e.rms_residual_rel - 0.01).abs() < 0.002, "rms residual {} of Q_max, noise 0.01", e.rms_residual_rel);
    e
}

#[test]
fn eq1_with_one_damped_sine_recovers_tau_q_max_and_frequency_under_1_percent_noise() {
    for seed in [1, 2, 3] {
        check_noisy(&[(0.3, 600.0)], seed);
    }
}

#[test]
fn eq1_with_two_damped_sines_recovers_tau_q_max_and_both_frequencies_under_1_percent_noise() {
    for seed in [11, 12, 13] {
        check_noisy(&[(0.35, 450.0), (-0.2, 1300.0)], seed);
    }
}

#[test]
fn bad_series_give_errors_not_panics() {
    let t: Vec<f64> = (1..=50).map(|i| i as f64 * 1e-4).collect();
    let q: Vec<f64> = t.iter().map(|&t| eq1(t, 1e-3, 10.0, &[])).collect();
    assert!(matches!(relaxation::fit(&t[..5], &q[..5], 0), Err(RelaxationError::TooFewSamples { found: 5, .. })));
    assert!(matches!(relaxation::fit(&t[..10], &q[..10], 2), Err(RelaxationError::TooFewSamples { found: 10, needed: 12, .. })));
    let mut bad = q.clone();
    bad[17] = f64::NAN;
    let e = relaxation::fit(&t, &bad, 1).unwrap_err();
    assert!(matches!(e, RelaxationError::NonFinite { index: 17, .. }), "{e}");
    let mut back = t.clone();
    back[30] = back[29];
    assert!(matches!(relaxation::fit(&back, &q, 1), Err(RelaxationError::NotIncreasing { index: 30, .. })));
    let flat = vec![3.0; t.len()];
    let e = relaxation::fit(&t, &flat, 1).unwrap_err();
    assert!(matches!(e, RelaxationError::NeverRises(_)), "{e}");
    let falling: Vec<f64> = q.iter().map(|v| -v).collect();
    assert!(matches!(relaxation::fit(&t, &falling, 0), Err(RelaxationError::NeverRises(_))));
    assert!(matches!(relaxation::fit(&t, &q[1..], 0), Err(RelaxationError::Length(50, 49))));
}

#[test]
fn fit_relaxation_cli_names_file_line_and_column_of_bad_input() {
    let dir = scratch("cli_bad");
    let path = dir.join("series.csv");
    std::fs::write(&path, "time_s,flow_rate_lpm\n0.0001,1.0\n0.0002,abc\n").unwrap();
    let o = dpisim(&["fit-relaxation", path.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("series.csv") && err.contains("line 3") && err.contains("flow_rate_lpm") && err.contains("abc"), "{err}");
    let o = dpisim(&["fit-relaxation", path.to_str().unwrap(), "--column", "nope"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("series.csv") && err.contains("line 1") && err.contains("'nope'"), "{err}");
    let o = dpisim(&["fit-relaxation", dir.join("missing.csv").to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("missing.csv"));
    // Too few rows: the fit's error, with the file named.
    let o = dpisim(&["fit-relaxation", path.to_str().unwrap(), "--to-s", "0.00015"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("series.csv") && err.contains("too few samples"), "{err}");
}

#[test]
fn fit_relaxation_cli_fits_a_written_series_and_plots_it() {
    let dir = scratch("cli_good");
    let path = dir.join("series.csv");
    let mut text = String::from("time_s,pressure_drop_pa,flow_rate_lpm\n");
    for i in 0..=200 {
        let t = i as f64 * 1e-4;
        text += &format!("{t},4530,{}\n", eq1(t, 3e-3, 60.0, &[(0.3, 600.0)]));
    }
    std::fs::write(&path, text).unwrap();
    let png = dir.join("fit.png");
    let o = dpisim(&["fit-relaxation", path.to_str().unwrap(), "--sines", "1", "--png", png.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON on stdout");
    let tau = v["eq1"]["tau_s"].as_f64().unwrap();
    let f = v["eq1"]["frequencies_hz"][0].as_f64().unwrap();
    assert!(rel(tau, 3e-3) < 1e-6 && rel(f, 600.0) < 1e-6, "{v}");
    assert!(v["tanh_only"]["tau_s"].as_f64().unwrap() > 0.0);
    assert!(std::fs::metadata(&png).map(|m| m.len() > 10_000).unwrap_or(false), "plot written");
}

/// The short rig (`fluid_scene`'s case: 8 mm pipe, 4 mm plenum, laminar) at 1 mm cells under a
/// constant pressure drop of 50 Pa from rest, 8 ms (0.25 ms rows, ~420 steps, seconds of wall
/// time), fitted with two sines. This short rig does not settle monotonically: Q rises to a
/// peak at ~3.5 ms and falls back by half by 8 ms (a recirculation growing in the short
/// plenum), which the damped sines of eq. (1) carry. Checked: tau* positive and finite, the
/// fitted model within 5 % of the run's peak Q at every row, RMS residual below 3 % of Q_max
/// (measured: about 1 %). Why 5 % / 3 %: eq. (1) is a model of the start-up, not the solver's exact
/// transient; the bounds are 3x the measured misfit, and fail if the fit misses the run (a
/// wrong tau, Q_max or frequency moves rows by tens of percent) or the search ends in a poor
/// local minimum (one found before the tau-per-frequency scan: 19 % RMS).
#[test]
fn short_rig_step_relaxes_as_eq1_and_the_fit_reproduces_the_run() {
    let dir = scratch("short_run");
    let case = crate::fluid_scene::short_case(&dir);
    let out = dir.join("out");
    let o = dpisim(&[
        "run", case.to_str().unwrap(), "--out", out.to_str().unwrap(),
        "--set", "drive.mode=pressure", "--set", "drive.profile.kind=constant",
        "--set", "drive.profile.quantity=pressure_drop", "--set", "drive.profile.value_kpa=0.05",
        "--set", "geometry.cell_size_mm=1.0",
        "--set", "case.end_time_s=0.008", "--set", "output.interval_s=0.00025", "--set", "output.section_interval_s=0",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let series = out.join("series.csv");
    let o = dpisim(&["fit-relaxation", series.to_str().unwrap(), "--sines", "2"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON on stdout");
    let fit: Eq1Fit = Eq1Fit {
        tau_s: v["eq1"]["tau_s"].as_f64().unwrap(),
        q_max: v["eq1"]["q_max"].as_f64().unwrap(),
        amplitudes: v["eq1"]["amplitudes"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect(),
        omegas_rad_s: v["eq1"]["omegas_rad_s"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect(),
        frequencies_hz: vec![],
        rms_residual_rel: v["eq1"]["rms_residual_rel"].as_f64().unwrap(),
    };
    assert!(fit.tau_s.is_finite() && fit.tau_s > 0.0, "tau* {}", fit.tau_s);
    let (t, q) = relaxation::read_series(&series, "flow_rate_lpm", 0.0, f64::INFINITY).expect("series");
    let q_peak = q.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    assert!(q_peak > 0.0, "the run's peak Q {q_peak}");
    let worst = t.iter().zip(&q).map(|(&t, &q)| (fit.eval(t) - q).abs() / q_peak).fold(0.0, f64::max);
    println!(
        "short rig, 50 Pa step: peak Q {q_peak:.3} L/min, {:.3} at {:.2} ms; eq. (1): tau* {:.4} ms, Q_max {:.4}, f {:?} Hz, rms {:.2} %, worst row {:.2} % of peak Q; tanh only tau* {:.4} ms",
        q.last().unwrap(),
        t.last().unwrap() * 1e3,
        fit.tau_s * 1e3,
        fit.q_max,
        v["eq1"]["frequencies_hz"],
        100.0 * fit.rms_residual_rel,
        100.0 * worst,
        v["tanh_only"]["tau_s"].as_f64().unwrap() * 1e3
    );
    assert!(worst < 0.05, "fitted model off the run by {:.2} % of the peak Q", 100.0 * worst);
    assert!(fit.rms_residual_rel < 0.03, "rms {}", fit.rms_residual_rel);
}
