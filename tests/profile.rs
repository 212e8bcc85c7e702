//! Inhalation profiles and the lumped device model (`dpisim::profile`).
//!
//! Laws checked, each against numbers that do not come from the code under test:
//! - eq. (A2) of Ponzini et al. (2021) with Table B.1 tends to 3 p0 = 4.53, 4.38, 7.92, 2.01 kPa
//!   (tolerance 0.005 kPa: the table prints p0 to 0.01 kPa, so its sums are exact to rounding) and
//!   reaches the dose-protector 2 kPa at 38, 69, 33 ms (tolerance 1 ms, the paper's rounding);
//! - eq. (A1) reaches Q_max (0.5 % at t_tot = 1.4 s) monotonically;
//! - the device model dp = (R Q)^2 inverts the table's asymptotes to Q_max within the rounding of
//!   the paper's per-row R (printed to 1e-4, a relative rounding of 0.5e-4 / R);
//! - with inertance, a pressure step gives Q = Q_inf tanh(t / tau), tau = I / (k Q_inf) exactly
//!   (tolerance 1e-6 relative: RK4 error at the chosen step is far below it), and flow -> pressure
//!   -> flow through a CSV returns the original flow to 1e-6 relative (dp sampled every 10 us and
//!   linearly interpolated: the interpolation error bounds the tolerance);
//! - CSV files round-trip exactly and bad files are refused naming the line;
//! - patient curves peak at PIF at t_peak and integrate to the inhaled volume (1e-3);
//! - the cross-field rule of `[drive]` (the profile must give what the mode imposes).
//!
//! If a Table B.1 coefficient, the sign convention, the tanh form, the unit conversions, the ODE
//! integrator or the interpolation were wrong, the corresponding test fails by more than its
//! tolerance (each test says how).

use std::path::{Path, PathBuf};

use dpisim::case::Problems;
use dpisim::profile::*;

fn tmp(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("profile_tests");
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn drive_of(toml_text: &str) -> Drive {
    let cfg: DriveConfig = toml::from_str(toml_text).expect("valid TOML for [drive]");
    build(&cfg, Path::new(".")).expect("a valid drive")
}

fn a2_row(q_max_lpm: f64, t_ramp_s: f64) -> Drive {
    drive_of(&format!(
        "mode = \"pressure\"\n[profile]\nkind = \"paper_pressure_ramp\"\nq_max_lpm = {q_max_lpm}\nt_ramp_s = {t_ramp_s}\n"
    ))
}

/// Law: |dp(t)| of eq. (A2) -> 3 p0 for t >> t_ramp. The paper's asymptotes 4.53, 4.38, 7.92,
/// 2.01 kPa; tolerance 0.005 kPa (half the table's last digit). A wrong p0, a missing bracket or
/// a sign error (negative dp) misses by at least 0.67 kPa.
#[test]
fn table_b1_pressure_ramps_tend_to_three_p0() {
    for ((q, t_ramp), expected_kpa) in [((60.0, 0.3), 4.53), ((60.0, 0.7), 4.38), ((80.0, 0.3), 7.92), ((40.0, 1.2), 2.01)] {
        let drive = a2_row(q, t_ramp);
        let dp_kpa = pa_to_kpa(drive.pressure_drop_pa(20.0 * t_ramp));
        assert!((dp_kpa - expected_kpa).abs() < 0.005, "{q} L/min, {t_ramp} s: {dp_kpa} kPa vs {expected_kpa}");
        // And the default [drive] is the reference case, 60 L/min / 0.3 s.
    }
    let default = build(&DriveConfig::default(), Path::new(".")).unwrap();
    assert!((pa_to_kpa(default.pressure_drop_pa(6.0)) - 4.53).abs() < 0.005);
    assert_eq!(default.native_quantity(), Quantity::PressureDrop);
}

/// Law: the dose protector (2 kPa) opens at about 38 ms (60/0.3), 69 ms (60/0.7), 33 ms (80/0.3)
/// (paper, Appendix B); tolerance 1 ms (the paper's rounding). The 40 L/min row tends to
/// 2.01 kPa, so it crosses 2 kPa only near t_ramp and not at all in the first 0.5 s. Using the
/// printed quotient without the tanh identity, or t instead of (t/t_ramp)^2, moves these by
/// tens of ms.
#[test]
fn table_b1_ramps_reach_two_kpa_at_paper_times() {
    for ((q, t_ramp), expected_ms) in [((60.0, 0.3), 38.0), ((60.0, 0.7), 69.0), ((80.0, 0.3), 33.0)] {
        let drive = a2_row(q, t_ramp);
        let t = drive.trigger_time_s(DOSE_PROTECTOR_PA, 1.4).expect("reaches 2 kPa");
        println!("{q} L/min, t_ramp {t_ramp} s: 2 kPa at {:.3} ms", t * 1e3);
        assert!((t * 1e3 - expected_ms).abs() <= 1.0, "{q}/{t_ramp}: {} ms vs {expected_ms}", t * 1e3);
        // The bisection is converged: dp is at the threshold there.
        assert!((drive.pressure_drop_pa(t) - DOSE_PROTECTOR_PA).abs() < 1e-3);
    }
    let slow = a2_row(40.0, 1.2);
    assert_eq!(slow.trigger_time_s(DOSE_PROTECTOR_PA, 0.5), None);
    let late = slow.trigger_time_s(DOSE_PROTECTOR_PA, 3.0).expect("2.01 kPa > 2 kPa eventually");
    println!("40 L/min, t_ramp 1.2 s: 2 kPa at {:.3} ms", late * 1e3);
    assert!(late > 0.5 && late < 3.0);
    // A step is already at the threshold at t = 0.
    let step = drive_of("[profile]\nkind = \"constant\"\nquantity = \"pressure_drop\"\nvalue_kpa = 3.0\n");
    assert_eq!(step.trigger_time_s(DOSE_PROTECTOR_PA, 1.0), Some(0.0));
}

/// Law: eq. (A1) rises monotonically to Q_max, within 0.5 % at t_tot = 1.4 s (the paper's total
/// duration) for each of its three ramps. With the device model, the 60 L/min, 0.3 s ramp is
/// below 2 kPa at 45 ms and below the (A2)-driven flow there, as the paper's Appendix B reports. Swapping b1/b2 into the wrong row does not break this,
/// but a missing factor 1/2, or t_ramp applied twice, does (by 100 % or ~30 % at 1.2 s).
#[test]
fn eq_a1_flow_ramps_rise_monotonically_to_q_max() {
    for t_ramp in [0.3, 0.7, 1.2] {
        for q_max in [40.0, 60.0, 80.0] {
            let drive = drive_of(&format!(
                "mode = \"flow\"\n[profile]\nkind = \"paper_flow_ramp\"\nq_max_lpm = {q_max}\nt_ramp_s = {t_ramp}\n"
            ));
            let q_end = drive.flow_rate_lpm(1.4);
            if (q_max, t_ramp) == (60.0, 0.3) {
                // The paper (Appendix B): driven by (A1), dp is still below 2 kPa at 45 ms, where
                // the experiments put the dose protector's opening. The device model agrees.
                let dp_45ms = drive.pressure_drop_pa(0.045);
                println!("A1 60 L/min, 0.3 s: Q(45 ms) = {:.2} L/min, dp = {dp_45ms:.0} Pa", drive.flow_rate_lpm(0.045));
                assert!(dp_45ms < DOSE_PROTECTOR_PA);
                // ... and under (A2) "the flow rate grows quicker" (the paper's CFD: up to
                // 10 L/min more, largest near 45 ms). Through the quasi-steady device model:
                let a2 = a2_row(60.0, 0.3);
                let (diff_max, t_max) = (1..300)
                    .map(|i| (a2.flow_rate_lpm(i as f64 * 1e-3) - drive.flow_rate_lpm(i as f64 * 1e-3), i as f64 * 1e-3))
                    .fold((f64::MIN, 0.0), |m, d| if d.0 > m.0 { d } else { m });
                println!("Q(A2) - Q(A1) at 45 ms: {:.2} L/min; largest {diff_max:.2} L/min at {:.0} ms",
                    a2.flow_rate_lpm(0.045) - drive.flow_rate_lpm(0.045), t_max * 1e3);
                assert!(a2.flow_rate_lpm(0.045) > drive.flow_rate_lpm(0.045));
            }
            assert!(q_end <= q_max && (q_max - q_end) / q_max < 0.005, "{q_max}/{t_ramp}: Q(1.4 s) = {q_end}");
            let mut prev = drive.flow_rate_lpm(0.0);
            assert_eq!(prev, 0.0);
            for i in 1..=1400 {
                let q = drive.flow_rate_lpm(i as f64 * 1e-3);
                assert!(q >= prev, "not monotone at {} ms", i);
                prev = q;
            }
        }
    }
}

/// Law: the steady device model Q = sqrt(dp) / R gives back Q_max from each Table B.1 asymptote
/// when R is the paper's per-row value (0.0355, 0.0349, 0.0352, 0.0354 kPa^0.5 min/L). Tolerance:
/// R is printed to 1e-4, so Q is known to 0.5e-4 / R relative (0.14 % at most). A unit slip
/// (kPa vs Pa: factor 31.6; L/min vs m^3/s: 60 000) fails by orders of magnitude.
#[test]
fn device_model_inverts_table_b1_asymptotes_to_q_max() {
    for ((q, t_ramp), r) in [((60.0, 0.3), 0.0355), ((60.0, 0.7), 0.0349), ((80.0, 0.3), 0.0352), ((40.0, 1.2), 0.0354)] {
        let drive = drive_of(&format!(
            "[profile]\nkind = \"paper_pressure_ramp\"\nq_max_lpm = {q}\nt_ramp_s = {t_ramp}\n\
             [device]\nresistance_kpa05_min_per_l = {r}\n"
        ));
        let q_lpm = drive.flow_rate_lpm(10.0 * t_ramp);
        let tolerance = 0.5e-4 / r;
        assert!(((q_lpm - q) / q).abs() <= tolerance, "{q}/{t_ramp}: {q_lpm} L/min (tolerance {tolerance})");
        // The same model forwards: (R Q)^2 in kPa.
        let device = drive.device();
        let dp = device.pressure_drop_pa(lpm_to_m3_s(q), 0.0);
        assert!((dp - 1000.0 * (r * q).powi(2)).abs() < 1e-9 * dp);
    }
}

/// Law: with inertance, a pressure step dp imposed on air at rest gives
/// Q(t) = Q_inf tanh(t / tau), Q_inf = sqrt(dp / k), tau = I / (k Q_inf) (the exact solution of
/// I dQ/dt = dp - k Q^2) — the tanh(t/tau*) relaxation of the paper's eq. (1). I = 20 000
/// Pa s^2/m^3 gives tau = 4.4 ms at 4.53 kPa (the paper's tau* is a few ms). Tolerance 1e-6
/// relative to Q_inf: RK4 at <= tau/2 steps with Hermite interpolation is far better; an Euler
/// step, a missing |Q|, or a table misindexed by one node fails by > 1e-3.
#[test]
fn inertial_step_response_is_tanh() {
    let inertance = 20_000.0;
    let drive = drive_of(&format!(
        "[profile]\nkind = \"constant\"\nquantity = \"pressure_drop\"\nvalue_kpa = 4.53\n\
         [device]\ninertance_pa_s2_per_m3 = {inertance}\n"
    ));
    let k = drive.device().k_pa_s2_per_m6();
    let q_inf = (4530.0 / k).sqrt();
    let tau = inertance / (k * q_inf);
    println!("tau = {:.3} ms, Q_inf = {:.3} L/min", tau * 1e3, m3_s_to_lpm(q_inf));
    for i in 0..=4000 {
        let t = i as f64 * 0.7e-3 + 0.13e-4; // off the table nodes, past the table's 2 s end too
        let q = drive.flow_rate_m3_s(t);
        let exact = q_inf * (t / tau).tanh();
        assert!((q - exact).abs() < 1e-6 * q_inf, "t = {t}: {q} vs {exact}");
    }
    // Extending the table past its end gives the same flow as integrating on at each call.
    assert!(drive.horizon_s() < 5.0);
    let mut extended = drive.clone();
    extended.extend_horizon(5.0);
    assert!(extended.horizon_s() >= 5.0);
    for t in [2.5, 3.3301, 4.99] {
        let (a, b) = (drive.flow_rate_m3_s(t), extended.flow_rate_m3_s(t));
        assert!((a - b).abs() < 1e-9 * q_inf, "t = {t}: {a} vs {b}");
    }
}

/// Law: flow -> pressure (dp = (R Q)^2 + I dQ/dt) -> flow (the ODE) is the identity. The A1 ramp
/// (60 L/min, 0.3 s) with I = 2000 Pa s^2/m^3 (rho L / A of a 7 mm, 66 mm air column) is turned
/// into a pressure-drop CSV sampled every 10 us, read back as a pressure-driven drive, and its
/// flow compared with the original at every ms from 1 ms to 0.6 s. Tolerance 1e-6 relative (the brief asked for
/// 1e-3; measured 3e-9): the linear interpolation of dp between 10 us samples, h^2 dp''/8, bounds
/// it. Without the inertance term the error at the start of the ramp is about 3 %, which the test
/// checks too, so the inertance is really exercised.
#[test]
fn flow_pressure_flow_round_trip_with_inertance() {
    let inertance = 2000.0;
    let flow_drive = drive_of(&format!(
        "mode = \"flow\"\n[profile]\nkind = \"paper_flow_ramp\"\nq_max_lpm = 60\nt_ramp_s = 0.3\n\
         [device]\ninertance_pa_s2_per_m3 = {inertance}\n"
    ));
    let dt = 1e-5;
    let samples: Vec<(f64, f64)> = (0..=60_000).map(|i| (i as f64 * dt, flow_drive.pressure_drop_pa(i as f64 * dt))).collect();
    let path = tmp("round_trip_dp.csv");
    write_csv(&path, CsvUnit::PressureDropPa, &samples).unwrap();
    let pressure_cfg: DriveConfig = toml::from_str(&format!(
        "[profile]\nkind = \"csv\"\npath = {:?}\n[device]\ninertance_pa_s2_per_m3 = {inertance}\n",
        path.display().to_string()
    ))
    .unwrap();
    let pressure_drive = build(&pressure_cfg, Path::new("/")).unwrap();
    assert_eq!(pressure_drive.native_quantity(), Quantity::PressureDrop);
    let quasi_steady = DeviceModel { inertance_pa_s2_per_m3: 0.0, ..*pressure_drive.device() };
    let mut worst = 0.0f64;
    let mut worst_quasi_steady = 0.0f64;
    for i in 1..=600 {
        let t = i as f64 * 1e-3 + 3.3e-6;
        let q0 = flow_drive.flow_rate_m3_s(t);
        worst = worst.max(((pressure_drive.flow_rate_m3_s(t) - q0) / q0).abs());
        let q_qs = quasi_steady.steady_flow_rate_m3_s(pressure_drive.pressure_drop_pa(t));
        worst_quasi_steady = worst_quasi_steady.max(((q_qs - q0) / q0).abs());
    }
    println!("round trip worst relative error {worst:.2e}; quasi-steady {worst_quasi_steady:.2e}");
    assert!(worst < 1e-6, "worst relative error {worst}");
    assert!(worst_quasi_steady > 1e-2, "the inertance should matter here: {worst_quasi_steady}");
}

/// Law: a series written to CSV and read back interpolates linear data exactly (to 1e-12
/// relative: values are written in shortest round-trip form, so only the interpolation's own
/// rounding remains); kPa is converted to Pa; the last value is held after the end and the first
/// before the first sample. A wrong segment index or weight fails by a whole segment's change.
#[test]
fn csv_round_trip_interpolates_linear_data_exactly() {
    let times: Vec<f64> = (0..50).map(|i| 0.002 * (i as f64).powf(1.5) + 0.01).collect();
    let flow = |t: f64| 5.0 + 250.0 * t;
    let path = tmp("linear_flow.csv");
    write_csv(&path, CsvUnit::FlowRateLpm, &times.iter().map(|&t| (t, flow(t))).collect::<Vec<_>>()).unwrap();
    let series = read_csv(&path, None).unwrap();
    assert_eq!(series.quantity(), Quantity::FlowRate);
    let drive = Drive::new(Profile::Series(series), DeviceModel { resistance_kpa05_min_per_l: 0.0355, inertance_pa_s2_per_m3: 0.0 }, "csv");
    for w in times.windows(2) {
        let mid = 0.5 * (w[0] + w[1]);
        let q = drive.flow_rate_lpm(mid);
        assert!((q - flow(mid)).abs() < 1e-12 * flow(mid), "t = {mid}: {q} vs {}", flow(mid));
    }
    let t_last = *times.last().unwrap();
    assert!((drive.flow_rate_lpm(t_last + 5.0) - flow(t_last)).abs() < 1e-12 * flow(t_last));
    assert!((drive.flow_rate_lpm(0.001) - flow(times[0])).abs() < 1e-12 * flow(times[0]));

    let path_kpa = tmp("linear_dp_kpa.csv");
    write_csv(&path_kpa, CsvUnit::PressureDropKpa, &[(0.0, 0.0), (0.1, 2.0), (0.2, 4.0)]).unwrap();
    let dp = read_csv(&path_kpa, None).unwrap();
    assert_eq!(dp.quantity(), Quantity::PressureDrop);
    assert!((dp.value_at(0.15) - 3000.0).abs() < 1e-9);
}

fn csv_error(name: &str, text: &str, unit: Option<CsvUnit>) -> (Option<u64>, String) {
    let path = tmp(name);
    std::fs::write(&path, text).unwrap();
    match read_csv(&path, unit) {
        Err(e @ ProfileError::Csv { line, .. }) => {
            let message = e.to_string();
            assert!(message.contains(name), "message does not name the file: {message}");
            (line, message)
        }
        other => panic!("{name}: expected a CSV error, got {other:?}"),
    }
}

/// Law: a bad CSV is refused with its file name, the 1-based line (header = 1) and what was
/// wrong. Each file below has exactly one fault at a known line; reading the wrong line, or
/// accepting the file, fails the test.
#[test]
fn bad_csv_files_are_rejected_with_line_numbers() {
    let (line, msg) = csv_error("nan.csv", "time_s,flow_rate_lpm\n0.0,0\n0.1,10\n0.2,20\n0.3,NaN\n0.4,30\n", None);
    assert_eq!(line, Some(5), "{msg}");
    assert!(msg.contains("NaN") && msg.contains("line 5"), "{msg}");

    let (line, msg) = csv_error("backwards.csv", "time_s,pressure_drop_kpa\n0.0,0\n0.2,1\n0.1,2\n", None);
    assert_eq!(line, Some(4), "{msg}");
    assert!(msg.contains("does not increase"), "{msg}");

    let (line, msg) = csv_error("text.csv", "time_s,pressure_drop_pa\n0.0,0\n0.1,abc\n", None);
    assert_eq!(line, Some(3), "{msg}");
    assert!(msg.contains("'abc'") && msg.contains("not a number"), "{msg}");

    let (line, msg) = csv_error("negative.csv", "time_s,flow_rate_lpm\n0.0,0\n0.1,-3\n0.2,5\n", None);
    assert_eq!(line, Some(3), "{msg}");
    assert!(msg.contains("negative"), "{msg}");

    let (line, msg) = csv_error("no_unit.csv", "time,flow\n0.0,0\n0.1,10\n", None);
    assert_eq!(line, Some(1), "{msg}");
    assert!(msg.contains("missing unit"), "{msg}");
    // ... which the `unit` option supplies.
    let path = tmp("no_unit.csv");
    assert_eq!(read_csv(&path, Some(CsvUnit::FlowRateLpm)).unwrap().quantity(), Quantity::FlowRate);
    // A header naming another unit than the option is refused.
    let (line, msg) = csv_error("conflict.csv", "time_s,pressure_drop_pa\n0.0,0\n0.1,10\n", Some(CsvUnit::PressureDropKpa));
    assert_eq!(line, Some(1), "{msg}");

    let (line, msg) = csv_error("short_row.csv", "time_s,flow_rate_lpm\n0.0,0\n0.1\n0.2,5\n", None);
    assert_eq!(line, Some(3), "{msg}");
    assert!(msg.contains("expected 2 fields"), "{msg}");

    let (line, msg) = csv_error("one_row.csv", "time_s,flow_rate_lpm\n0.0,0\n", None);
    assert_eq!(line, None, "{msg}");
    assert!(msg.contains("too few rows"), "{msg}");

    // Validation of a case reports the same fault under drive.profile.path, with the line.
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("profile_tests");
    let cfg: DriveConfig = toml::from_str("mode = \"flow\"\n[profile]\nkind = \"csv\"\npath = \"nan.csv\"\n").unwrap();
    let mut problems = Problems::default();
    cfg.validate("drive", &dir, &mut problems);
    let p = problems.0.iter().find(|p| p.key == "drive.profile.path").expect("a problem at drive.profile.path");
    assert!(p.found.contains("line 5"), "{p}");
    let missing: DriveConfig = toml::from_str("[profile]\nkind = \"csv\"\npath = \"absent.csv\"\n").unwrap();
    let mut problems = Problems::default();
    missing.validate("drive", &dir, &mut problems);
    assert!(problems.0.iter().any(|p| p.key == "drive.profile.path"), "{problems}");
    assert!(matches!(build(&missing, &dir), Err(ProfileError::Invalid { .. })));
}

/// Law: the patient curve peaks at PIF exactly at t_peak (the half-sine's crest; 1e-12 relative)
/// and never exceeds it, and its integral (trapezoidal rule on 200 000 intervals, error ~1e-10)
/// equals the inhaled volume to 1e-3, for every preset and for overrides. A fall duration sized
/// without the rise volume, or a rise of the wrong length, misses the volume by > 5 %.
#[test]
fn patient_presets_peak_at_pif_and_integrate_to_inhaled_volume() {
    let mut cases: Vec<String> = ["healthy_adult", "asthma", "copd", "child"]
        .iter()
        .map(|p| format!("mode = \"flow\"\n[profile]\nkind = \"patient\"\npreset = \"{p}\"\n"))
        .collect();
    cases.push("mode = \"flow\"\n[profile]\nkind = \"patient\"\npreset = \"copd\"\npif_lpm = 30\nt_peak_s = 0.8\nvolume_l = 1.0\n".into());
    for text in cases {
        let cfg: DriveConfig = toml::from_str(&text).unwrap();
        let ProfileConfig::Patient(patient) = &cfg.profile else { unreachable!() };
        let p = patient.resolved();
        let drive = build(&cfg, Path::new(".")).unwrap();
        assert!((drive.flow_rate_lpm(p.t_peak_s) - p.pif_lpm).abs() < 1e-12 * p.pif_lpm, "{text}");
        let Profile::Patient(curve) = drive.profile() else { unreachable!() };
        let t_end = curve.end_s() + 0.1;
        let n = 200_000;
        let h = t_end / n as f64;
        let mut volume_m3 = 0.0;
        let mut peak = 0.0f64;
        for i in 0..n {
            let (a, b) = (drive.flow_rate_m3_s(i as f64 * h), drive.flow_rate_m3_s((i + 1) as f64 * h));
            volume_m3 += 0.5 * h * (a + b);
            peak = peak.max(b);
        }
        let volume_l = m3_to_l(volume_m3);
        println!("{}: PIF {} L/min at {} s, volume {volume_l:.5} L (preset {} L), ends at {:.3} s",
            drive.description(), p.pif_lpm, p.t_peak_s, p.volume_l, curve.end_s());
        assert!(((volume_l - p.volume_l) / p.volume_l).abs() < 1e-3, "{text}: {volume_l} L");
        assert!(m3_s_to_lpm(peak) <= p.pif_lpm * (1.0 + 1e-12));
    }
    // A volume below the rise's own is a problem under volume_l.
    let cfg: DriveConfig =
        toml::from_str("mode = \"flow\"\n[profile]\nkind = \"patient\"\npreset = \"healthy_adult\"\nvolume_l = 0.1\n").unwrap();
    let mut problems = Problems::default();
    cfg.validate("drive", Path::new("."), &mut problems);
    assert!(problems.0.iter().any(|p| p.key == "drive.profile.volume_l"), "{problems}");
}

/// Law: the profile must give what the outlet imposes — flow mode needs a flow-rate profile and
/// pressure mode a pressure-drop profile; a mismatch is one problem keyed `drive.profile`. Also:
/// an unknown Table B.1 row, mismatched unit keys and unknown keys are refused. The defaults
/// validate clean. Dropping the rule leaves `problems` empty and fails the test.
#[test]
fn drive_mode_must_match_profile_quantity() {
    let check = |text: &str| {
        let cfg: DriveConfig = toml::from_str(text).unwrap();
        let mut problems = Problems::default();
        cfg.validate("drive", Path::new("."), &mut problems);
        problems
    };
    assert!(check("").is_empty());
    let p = check("mode = \"flow\"\n[profile]\nkind = \"paper_pressure_ramp\"\n");
    assert_eq!(p.0.len(), 1, "{p}");
    assert_eq!(p.0[0].key, "drive.profile");
    assert!(p.0[0].expected.contains("flow rate"), "{p}");
    let p = check("[profile]\nkind = \"patient\"\npreset = \"asthma\"\n");
    assert_eq!(p.0.iter().map(|p| p.key.as_str()).collect::<Vec<_>>(), ["drive.profile"], "{p}");
    let p = check("mode = \"flow\"\n[profile]\nkind = \"linear_ramp\"\nquantity = \"flow_rate\"\npeak_lpm = 60\n");
    assert!(p.is_empty(), "{p}");
    let p = check("mode = \"flow\"\n[profile]\nkind = \"linear_ramp\"\nquantity = \"flow_rate\"\npeak_kpa = 4\n");
    let keys: Vec<_> = p.0.iter().map(|p| p.key.as_str()).collect();
    assert!(keys.contains(&"drive.profile.peak_lpm") && keys.contains(&"drive.profile.peak_kpa"), "{p}");
    let p = check("[profile]\nkind = \"paper_pressure_ramp\"\nq_max_lpm = 70\nt_ramp_s = 0.3\n");
    assert_eq!(p.0.iter().map(|p| p.key.as_str()).collect::<Vec<_>>(), ["drive.profile.q_max_lpm"], "{p}");
    let p = check("[profile]\nkind = \"paper_pressure_ramp\"\nt_ramp_s = 0.5\np0_kpa = 1.5\na = [6.0, 40.0, 250.0]\n");
    assert!(p.is_empty(), "{p}");
    assert!(build(&DriveConfig::default(), Path::new(".")).is_ok());
    assert!(matches!(
        build(&toml::from_str("mode = \"flow\"\n").unwrap(), Path::new(".")),
        Err(ProfileError::Invalid { problems }) if problems.contains("drive.profile")
    ));
    for bad in ["[profile]\nkind = \"paper_flow_ramp\"\nq_max = 60\n", "modus = \"flow\"\n", "[profile]\nkind = \"ramp\"\n"] {
        assert!(toml::from_str::<DriveConfig>(bad).is_err(), "accepted: {bad}");
    }
}

/// Law: the ramp-and-hold and the step follow their definitions through the device model —
/// a pressure ramp to 4 kPa over 0.2 s gives Q = sqrt(dp) / R at every instant (2 kPa and
/// sqrt(2)/0.0355 = 39.84 L/min at 0.1 s, 4 kPa held after); a flow ramp gives
/// dp = (R Q)^2 + I dQ/dt with the ramp's slope; a step is its value from t = 0 and zero before.
/// Tolerance 1e-9 relative (closed forms, only rounding). A ramp that does not hold, or an
/// inertance term with the wrong slope, fails by > 1 %.
#[test]
fn linear_ramp_and_step_follow_their_definitions() {
    let ramp = drive_of("[profile]\nkind = \"linear_ramp\"\nquantity = \"pressure_drop\"\npeak_kpa = 4.0\nt_ramp_s = 0.2\n");
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs().max(1e-12);
    assert!(close(ramp.pressure_drop_pa(0.1), 2000.0));
    assert!(close(ramp.flow_rate_lpm(0.1), 2.0f64.sqrt() / 0.0355));
    assert!(close(ramp.pressure_drop_pa(0.7), 4000.0) && close(ramp.flow_rate_lpm(0.7), 2.0 / 0.0355));
    assert!(close(ramp.trigger_time_s(DOSE_PROTECTOR_PA, 1.0).unwrap(), 0.1));

    let inertance = 3000.0;
    let flow = drive_of(&format!(
        "mode = \"flow\"\n[profile]\nkind = \"linear_ramp\"\nquantity = \"flow_rate\"\npeak_lpm = 60\nt_ramp_s = 0.3\n\
         [device]\ninertance_pa_s2_per_m3 = {inertance}\n"
    ));
    let slope = lpm_to_m3_s(60.0) / 0.3;
    let q = lpm_to_m3_s(30.0);
    let k = flow.device().k_pa_s2_per_m6();
    assert!(close(flow.pressure_drop_pa(0.15), k * q * q + inertance * slope));
    assert!(close(flow.pressure_drop_pa(0.5), 1000.0 * (0.0355f64 * 60.0).powi(2)));

    let step = drive_of("mode = \"flow\"\n[profile]\nkind = \"constant\"\nquantity = \"flow_rate\"\nvalue_lpm = 45\n");
    assert_eq!(step.flow_rate_lpm(-1e-3), 0.0);
    assert!(close(step.flow_rate_lpm(0.0), 45.0) && close(step.flow_rate_lpm(0.8), 45.0));
    // A flow step through an inertance would need an infinite pressure drop: refused.
    let cfg: DriveConfig = toml::from_str(
        "mode = \"flow\"\n[profile]\nkind = \"constant\"\nquantity = \"flow_rate\"\nvalue_lpm = 45\n[device]\ninertance_pa_s2_per_m3 = 10\n",
    )
    .unwrap();
    assert!(matches!(build(&cfg, Path::new(".")), Err(ProfileError::Invalid { problems }) if problems.contains("inertance")));
}

/// The figure: a 1200 x 900 PNG with both curves drawn (checked by decoding it and counting the
/// red pressure-drop and blue flow-rate pixels: an empty or one-panel figure fails).
#[test]
fn profile_figure_shows_both_quantities() {
    let drive = a2_row(60.0, 0.3);
    let trigger = drive.trigger_time_s(DOSE_PROTECTOR_PA, 0.5);
    let path = tmp("profile_60_0.3.png");
    write_plot_png(&drive, 0.5, Some((DOSE_PROTECTOR_PA, trigger)), &path).unwrap();
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), (1200, 900));
    let px: Vec<&[u8]> = buf[..info.buffer_size()].chunks(info.color_type.samples()).collect();
    let red = px.iter().filter(|p| p[0] > 200 && p[1] < 60 && p[2] < 60).count();
    let blue = px.iter().filter(|p| p[2] > 200 && p[0] < 60 && p[1] < 60).count();
    assert!(red > 1000 && blue > 1000, "red {red}, blue {blue}");
    // A flow-driven patient inhalation with inertance: dp from the device model.
    let patient = drive_of("mode = \"flow\"\n[profile]\nkind = \"patient\"\npreset = \"asthma\"\n[device]\ninertance_pa_s2_per_m3 = 20000\n");
    let t = patient.trigger_time_s(DOSE_PROTECTOR_PA, 4.0);
    write_plot_png(&patient, 4.0, Some((DOSE_PROTECTOR_PA, t)), &tmp("profile_patient_asthma.png")).unwrap();
    assert!(write_plot_png(&patient, 0.0, None, &tmp("never.png")).is_err());
    fn shareable<T: Send + Sync>(_: &T) {}
    shareable(&drive); // the simulation may read the drive from worker threads
    assert_eq!(drive.suggested_duration_s(), 1.4);
    let rows = table(&drive, 0.5, 11);
    assert_eq!(rows.len(), 11);
    assert_eq!(rows[10].0, 0.5);
    assert!((rows[5].1 - drive.pressure_drop_pa(0.25)).abs() < 1e-9);
}

/// Law: `dpisim check` prints the resolved `[drive]` and a case can be written back: every
/// profile kind serialises to TOML and parses back to the same configuration (a variant whose
/// tag or field names differ between the two directions fails).
#[test]
fn drive_config_round_trips_through_toml() {
    let texts = [
        "",
        "[profile]\nkind = \"paper_pressure_ramp\"\nt_ramp_s = 0.5\np0_kpa = 1.5\na = [6.0, 40.0, 250.0]\n",
        "mode = \"flow\"\n[profile]\nkind = \"paper_flow_ramp\"\nq_max_lpm = 80\nt_ramp_s = 1.2\n",
        "[profile]\nkind = \"linear_ramp\"\nquantity = \"pressure_drop\"\npeak_kpa = 4.0\nt_ramp_s = 0.2\n",
        "mode = \"flow\"\n[profile]\nkind = \"constant\"\nquantity = \"flow_rate\"\nvalue_lpm = 60\n",
        "mode = \"flow\"\n[profile]\nkind = \"csv\"\npath = \"x.csv\"\nunit = \"flow_rate_lpm\"\n",
        "mode = \"flow\"\n[profile]\nkind = \"patient\"\npreset = \"child\"\nvolume_l = 0.9\n[device]\ninertance_pa_s2_per_m3 = 1500\n",
    ];
    for text in texts {
        let cfg: DriveConfig = toml::from_str(text).unwrap();
        let written = toml::to_string(&cfg).unwrap();
        let back: DriveConfig = toml::from_str(&written).unwrap_or_else(|e| panic!("{written}\n{e}"));
        assert_eq!(back, cfg, "{written}");
    }
    // The resolved form shows every default: the Table B.1 row, the preset's numbers, the unit
    // a CSV header declares.
    let resolved = toml::to_string(&DriveConfig::default().resolved(Path::new("."))).unwrap();
    println!("{resolved}");
    for line in ["mode = \"pressure\"", "kind = \"paper_pressure_ramp\"", "q_max_lpm = 60.0", "t_ramp_s = 0.3",
        "resistance_kpa05_min_per_l = 0.0355", "inertance_pa_s2_per_m3 = 0.0"] {
        assert!(resolved.contains(line), "{line} missing in\n{resolved}");
    }
    let patient: DriveConfig = toml::from_str(texts[6]).unwrap();
    let ProfileConfig::Patient(p) = patient.resolved(Path::new(".")).profile else { unreachable!() };
    assert_eq!((p.pif_lpm, p.t_peak_s, p.volume_l), (Some(40.0), Some(0.25), Some(0.9)));
    let csv_path = tmp("resolved_unit.csv");
    write_csv(&csv_path, CsvUnit::PressureDropKpa, &[(0.0, 0.0), (0.1, 1.0)]).unwrap();
    let csv_cfg: DriveConfig = toml::from_str("[profile]\nkind = \"csv\"\npath = \"resolved_unit.csv\"\n").unwrap();
    let ProfileConfig::Csv(c) = csv_cfg.resolved(csv_path.parent().unwrap()).profile else { unreachable!() };
    assert_eq!(c.unit, Some(CsvUnit::PressureDropKpa));
}

proptest::proptest! {
    /// Law: linear interpolation of an increasing series stays within the two samples around the
    /// query time (the segment found independently here by a linear scan). A wrong segment or a
    /// weight outside [0, 1] leaves that interval.
    #[test]
    fn interpolation_stays_within_neighbouring_samples(
        steps in proptest::collection::vec((1e-4f64..0.1, 0.0f64..100.0), 2..40),
        fraction in 0.0f64..=1.0,
    ) {
        let mut t = 0.0;
        let (mut times, mut values) = (Vec::new(), Vec::new());
        for (dt, v) in &steps {
            t += dt;
            times.push(t);
            values.push(*v);
        }
        let series = Series::new(times.clone(), values.clone(), Quantity::FlowRate).unwrap();
        let query = times[0] + fraction * (times[times.len() - 1] - times[0]);
        let i = (0..times.len() - 1).find(|&i| query <= times[i + 1]).unwrap();
        let v = series.value_at(query);
        let (lo, hi) = (values[i].min(values[i + 1]), values[i].max(values[i + 1]));
        proptest::prop_assert!(v >= lo && v <= hi, "{} not in [{}, {}] at t = {}", v, lo, hi, query);
    }
}
