//! Inhalation profiles: what drives the air through the inhaler, in time.
//!
//! The outlet boundary imposes either the inlet-outlet pressure drop dp(t) (`mode = "pressure"`,
//! the paper's choice: inlets at ambient pressure, outlet at -dp(t)) or the flow rate Q(t)
//! (`mode = "flow"`). The profile gives that quantity (its *native* quantity); the lumped device
//! model ([`device`]) gives the other one:
//!
//! ```text
//! dp = (R Q)^2 + I dQ/dt,        R = 0.0355 kPa^0.5 min/L (NEXThaler, Table B.1), I >= 0
//! ```
//!
//! Profiles ([`laws`], [`series`]):
//! - eq. (A2) of Ponzini et al. (2021), Appendix B: the pressure ramps fitted to the measured
//!   pressure drops, coefficients in Table B.1 — the paper's drive for all its results;
//! - eq. (A1): the flow ramps estimated from PIV;
//! - a linear ramp-and-hold of either quantity; a step (constant) of either quantity;
//! - a measured time series (CSV), linearly interpolated;
//! - a patient inhalation: half-sine rise to the peak inspiratory flow, raised-cosine fall sized
//!   to the inhaled volume, with four presets (see [`PatientPreset::parameters`]).
//!
//! **Sign convention:** pressure drops are positive magnitudes, inlet minus outlet. Eq. (A2) as
//! printed is negative (each bracket is -tanh(a_i (t/t_ramp)^2 / 2)); dpisim reports its
//! magnitude, which tends to 3 p0.
//!
//! The dose protector of the NEXThaler opens when dp reaches 2 kPa ([`DOSE_PROTECTOR_PA`], paper
//! section 2.2); [`Drive::trigger_time_s`] finds that instant: 38 ms for the 60 L/min, 0.3 s ramp
//! of Table B.1 (the fit; the experiments cited by the paper put the opening at 45 ms).
//!
//! SI inside (s, Pa, m^3/s); case files, CSV files and tables use L/min and kPa with the unit in
//! the key ([`units`]).

pub mod config;
pub mod device;
pub mod error;
pub mod laws;
pub mod live;
pub mod plot;
pub mod series;
pub mod units;

pub use config::{
    ConstantConfig, CsvConfig, DeviceConfig, DriveConfig, DriveMode, LinearRampConfig, LiveConfig, LivePacing,
    LiveSource, LiveTimeout, PaperFlowRamp, PaperPressureRamp, PatientConfig, PatientParameters, PatientPreset,
    ProfileConfig, Quantity,
};
pub use live::LiveTrace;
pub use device::DeviceModel;
pub use error::ProfileError;
pub use laws::{FlowRampA1, LinearRamp, PatientCurve, PressureRampA2, TABLE_A1, TABLE_B1, TableB1Row};
pub use plot::{table, write_plot_png};
pub use series::{CsvUnit, Series, read_csv, write_csv};
pub use units::{kpa_to_pa, l_to_m3, lpm_to_m3_s, m3_s_to_lpm, m3_to_l, pa_to_kpa};

use std::path::Path;

use crate::case::Problems;
use device::InertialResponse;

/// The NEXThaler dose protector opens at this pressure drop, Pa (paper, section 2.2 and Appendix B).
pub const DOSE_PROTECTOR_PA: f64 = 2000.0;

/// A profile in SI units of its quantity (m^3/s or Pa), ready to evaluate.
#[derive(Debug, Clone, PartialEq)]
pub enum Profile {
    PressureRampA2(PressureRampA2),
    FlowRampA1(FlowRampA1),
    LinearRamp { quantity: Quantity, ramp: LinearRamp },
    Constant { quantity: Quantity, value_si: f64 },
    Series(Series),
    Patient(PatientCurve),
    /// The samples of a live input received so far (grows while the run goes).
    Live(LiveTrace),
}

impl Profile {
    pub fn quantity(&self) -> Quantity {
        match self {
            Profile::PressureRampA2(_) => Quantity::PressureDrop,
            Profile::FlowRampA1(_) | Profile::Patient(_) => Quantity::FlowRate,
            Profile::LinearRamp { quantity, .. } | Profile::Constant { quantity, .. } => *quantity,
            Profile::Series(s) => s.quantity(),
            Profile::Live(l) => l.quantity(),
        }
    }

    /// The value at t, SI (Pa or m^3/s); zero for t < 0.
    pub fn value_si(&self, t_s: f64) -> f64 {
        match self {
            Profile::PressureRampA2(p) => p.pressure_drop_pa(t_s),
            Profile::FlowRampA1(p) => p.flow_rate_m3_s(t_s),
            Profile::LinearRamp { ramp, .. } => ramp.value_si(t_s),
            Profile::Constant { value_si, .. } => {
                if t_s < 0.0 { 0.0 } else { *value_si }
            }
            Profile::Series(s) => s.value_at(t_s),
            Profile::Patient(p) => p.flow_rate_m3_s(t_s),
            Profile::Live(l) => l.value_at(t_s),
        }
    }

    /// d(value)/dt at t, SI per second (the step of `Constant` at t = 0 is not represented).
    /// Only the flow-rate derivative is used (the inertance term); for eq. (A2) it is
    /// differentiated analytically too for completeness.
    pub fn rate_si(&self, t_s: f64) -> f64 {
        match self {
            Profile::PressureRampA2(p) => {
                if t_s < 0.0 {
                    return 0.0;
                }
                // d/dt tanh(a s^2 / 2) = a s / t_ramp (1 - tanh^2), s = t / t_ramp.
                let s = t_s / p.t_ramp_s;
                p.p0_pa * p.a.iter().map(|a| a * s / p.t_ramp_s * (1.0 - (0.5 * a * s * s).tanh().powi(2))).sum::<f64>()
            }
            Profile::FlowRampA1(p) => p.flow_rate_rate_m3_s2(t_s),
            Profile::LinearRamp { ramp, .. } => ramp.rate_si(t_s),
            Profile::Constant { .. } => 0.0,
            Profile::Series(s) => s.rate_at(t_s),
            Profile::Patient(p) => p.flow_rate_rate_m3_s2(t_s),
            Profile::Live(l) => l.rate_at(t_s),
        }
    }

    /// A time after which the profile is constant or settled, s (sizes the inertia table).
    pub fn settle_time_s(&self) -> f64 {
        match self {
            Profile::PressureRampA2(p) => 3.0 * p.t_ramp_s,
            Profile::FlowRampA1(p) => 3.0 * p.t_ramp_s,
            Profile::LinearRamp { ramp, .. } => ramp.t_ramp_s,
            Profile::Constant { .. } => 0.0,
            Profile::Series(s) => s.end_s(),
            Profile::Patient(p) => p.end_s(),
            Profile::Live(l) => l.end_s().unwrap_or(0.0),
        }
    }
}

/// The drive of a simulation: the profile and the device model, giving both quantities at any
/// time. Build it with [`build`] from a case's `[drive]` or with [`Drive::new`].
#[derive(Debug, Clone)]
pub struct Drive {
    profile: Profile,
    device: DeviceModel,
    description: String,
    /// Q(t) under pressure driving with a non-negligible inertance.
    response: Option<InertialResponse>,
}

impl Drive {
    /// A drive from a profile and a device model. With a pressure profile and an inertance whose
    /// time constant is not negligible, this integrates the flow-rate ODE over
    /// max(2 s, 1.5 x the profile's settle time) (see [`device`]).
    pub fn new(profile: Profile, device: DeviceModel, description: impl Into<String>) -> Drive {
        let mut response = None;
        if profile.quantity() == Quantity::PressureDrop && device.inertance_pa_s2_per_m3 > 0.0 {
            let horizon_s = (1.5 * profile.settle_time_s()).max(2.0);
            let n = (horizon_s / device::TABLE_STEP_S).ceil() as usize;
            let dp_peak_pa = (0..=n).map(|i| profile.value_si(i as f64 * device::TABLE_STEP_S).abs()).fold(0.0, f64::max);
            if InertialResponse::time_constant_s(&device, dp_peak_pa) >= device::NEGLIGIBLE_TAU_S {
                let dp = |t: f64| profile.value_si(t);
                response = Some(InertialResponse::new(device, &dp, horizon_s, dp_peak_pa));
            }
        }
        Drive { profile, device, description: description.into(), response }
    }

    /// A time window that shows the whole profile, s, for tables and figures: the paper's
    /// t_tot = 1.4 s for its ramps (or 3 t_ramp if longer), twice the ramp of a linear ramp,
    /// 0.1 s for a step, the series' end, the end of a patient's inhalation plus 10 %.
    pub fn suggested_duration_s(&self) -> f64 {
        match &self.profile {
            Profile::PressureRampA2(p) => (3.0 * p.t_ramp_s).max(1.4),
            Profile::FlowRampA1(p) => (3.0 * p.t_ramp_s).max(1.4),
            Profile::LinearRamp { ramp, .. } => 2.0 * ramp.t_ramp_s,
            Profile::Constant { .. } => 0.1,
            Profile::Series(s) => s.end_s(),
            Profile::Patient(p) => 1.1 * p.end_s(),
            Profile::Live(l) => l.end_s().unwrap_or(0.0),
        }
    }

    /// Up to when flow rates are read from a precomputed table, s (`f64::INFINITY` when no table
    /// is needed). Past it each call integrates the flow-rate ODE on from the table's end, which
    /// costs time in proportion to the distance: a simulation running longer calls
    /// [`Drive::extend_horizon`] once with its end time.
    pub fn horizon_s(&self) -> f64 {
        self.response.as_ref().map_or(f64::INFINITY, |r| r.horizon_s())
    }

    /// Extends the precomputed flow-rate table to cover [0, t_end] (no-op without a table).
    pub fn extend_horizon(&mut self, t_end_s: f64) {
        let profile = &self.profile;
        if let Some(r) = &mut self.response {
            r.extend_to(&|t| profile.value_si(t), t_end_s);
        }
    }

    pub fn profile(&self) -> &Profile {
        &self.profile
    }

    /// The samples of a live profile, for the live-input core to append to; None for any other
    /// profile.
    pub fn live_trace_mut(&mut self) -> Option<&mut LiveTrace> {
        match &mut self.profile {
            Profile::Live(trace) => Some(trace),
            _ => None,
        }
    }

    pub fn device(&self) -> &DeviceModel {
        &self.device
    }

    /// One line saying what the profile is (for tables and figure titles).
    pub fn description(&self) -> &str {
        &self.description
    }

    /// The quantity the profile gives; the other comes from the device model.
    pub fn native_quantity(&self) -> Quantity {
        self.profile.quantity()
    }

    /// Pressure drop, inlet minus outlet, at t, Pa.
    pub fn pressure_drop_pa(&self, t_s: f64) -> f64 {
        match self.profile.quantity() {
            Quantity::PressureDrop => self.profile.value_si(t_s),
            Quantity::FlowRate => self.device.pressure_drop_pa(self.profile.value_si(t_s), self.profile.rate_si(t_s)),
        }
    }

    /// Flow rate at t, m^3/s.
    pub fn flow_rate_m3_s(&self, t_s: f64) -> f64 {
        match (self.profile.quantity(), &self.response) {
            (Quantity::FlowRate, _) => self.profile.value_si(t_s),
            (Quantity::PressureDrop, None) => self.device.steady_flow_rate_m3_s(self.profile.value_si(t_s)),
            (Quantity::PressureDrop, Some(r)) => r.flow_rate_m3_s(&|t| self.profile.value_si(t), t_s),
        }
    }

    /// Flow rate at t, L/min.
    pub fn flow_rate_lpm(&self, t_s: f64) -> f64 {
        m3_s_to_lpm(self.flow_rate_m3_s(t_s))
    }

    /// The first time in [0, t_end] at which the pressure drop reaches `threshold_pa` (the dose
    /// protector opens at [`DOSE_PROTECTOR_PA`]); None if it never does. The pressure drop is
    /// sampled every 0.1 ms (finer for short windows) and the first crossing refined by bisection
    /// to 1e-12 s; a crossing and re-crossing inside one sample interval would be missed.
    pub fn trigger_time_s(&self, threshold_pa: f64, t_end_s: f64) -> Option<f64> {
        if t_end_s.is_nan() || t_end_s < 0.0 {
            return None;
        }
        let reached = |t: f64| self.pressure_drop_pa(t) >= threshold_pa;
        if reached(0.0) {
            return Some(0.0);
        }
        let n = ((t_end_s / 1e-4).ceil() as usize).max(1000);
        let mut prev = 0.0;
        for i in 1..=n {
            let t = t_end_s * i as f64 / n as f64;
            if reached(t) {
                let (mut lo, mut hi) = (prev, t);
                while hi - lo > 1e-12 {
                    let mid = 0.5 * (lo + hi);
                    if reached(mid) { hi = mid } else { lo = mid }
                }
                return Some(hi);
            }
            prev = t;
        }
        None
    }
}

/// Builds the drive of a case's `[drive]` section; `base_dir` is the folder relative CSV paths
/// are taken from. The section is validated first: every problem is in the error.
pub fn build(cfg: &DriveConfig, base_dir: &Path) -> Result<Drive, ProfileError> {
    let mut problems = Problems::default();
    cfg.validate("drive", base_dir, &mut problems);
    if !problems.is_empty() {
        return Err(ProfileError::Invalid { problems: problems.to_string() });
    }
    let device = DeviceModel {
        resistance_kpa05_min_per_l: cfg.device.resistance_kpa05_min_per_l,
        inertance_pa_s2_per_m3: cfg.device.inertance_pa_s2_per_m3,
    };
    let invalid = |key: &str, what: &str| ProfileError::Invalid { problems: format!("drive.profile.{key}: {what}") };
    let unit_value = |quantity: Quantity, lpm: Option<f64>, kpa: Option<f64>| match quantity {
        Quantity::FlowRate => lpm.map(lpm_to_m3_s),
        Quantity::PressureDrop => kpa.map(kpa_to_pa),
    };
    let (profile, description) = match &cfg.profile {
        ProfileConfig::PaperPressureRamp(c) => match (c.p0_kpa, c.a) {
            (Some(p0_kpa), Some(a)) => (
                Profile::PressureRampA2(PressureRampA2 { p0_pa: kpa_to_pa(p0_kpa), a, t_ramp_s: c.t_ramp_s }),
                format!("eq. (A2), p0 = {p0_kpa} kPa, a = {a:?}, t_ramp = {} s", c.t_ramp_s),
            ),
            _ => {
                let q = c.q_max_lpm.unwrap_or(60.0);
                let row = laws::table_b1_row(q, c.t_ramp_s).ok_or_else(|| invalid("q_max_lpm", "no Table B.1 row"))?;
                (
                    Profile::PressureRampA2(PressureRampA2::from_row(row)),
                    format!("eq. (A2), Table B.1 row Q_max = {q} L/min, t_ramp = {} s", c.t_ramp_s),
                )
            }
        },
        ProfileConfig::PaperFlowRamp(c) => {
            let b = c.b.or_else(|| laws::table_a1_b(c.t_ramp_s)).ok_or_else(|| invalid("t_ramp_s", "no eq. (A1) row"))?;
            (
                Profile::FlowRampA1(FlowRampA1 { q_max_m3_s: lpm_to_m3_s(c.q_max_lpm), b, t_ramp_s: c.t_ramp_s }),
                format!("eq. (A1), Q_max = {} L/min, t_ramp = {} s, b = {b:?}", c.q_max_lpm, c.t_ramp_s),
            )
        }
        ProfileConfig::LinearRamp(c) => {
            let peak_si = unit_value(c.quantity, c.peak_lpm, c.peak_kpa).ok_or_else(|| invalid("peak", "missing"))?;
            (
                Profile::LinearRamp { quantity: c.quantity, ramp: LinearRamp { peak_si, t_ramp_s: c.t_ramp_s } },
                format!("linear ramp of the {} over {} s", c.quantity.name(), c.t_ramp_s),
            )
        }
        ProfileConfig::Constant(c) => {
            let value_si = unit_value(c.quantity, c.value_lpm, c.value_kpa).ok_or_else(|| invalid("value", "missing"))?;
            (Profile::Constant { quantity: c.quantity, value_si }, format!("step of the {} at t = 0", c.quantity.name()))
        }
        ProfileConfig::Csv(c) => {
            let path = base_dir.join(&c.path);
            let series = read_csv(&path, c.unit)?;
            let description = format!("time series {} ({} samples)", c.path.display(), series.time_s().len());
            (Profile::Series(series), description)
        }
        ProfileConfig::Patient(c) => {
            let p = c.resolved();
            let curve = PatientCurve::new(lpm_to_m3_s(p.pif_lpm), p.t_peak_s, l_to_m3(p.volume_l))
                .ok_or_else(|| invalid("volume_l", "no room for the fall"))?;
            let preset = serde_json::to_value(c.preset).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default();
            (
                Profile::Patient(curve),
                format!("patient {preset}: PIF {} L/min at {} s, {} L", p.pif_lpm, p.t_peak_s, p.volume_l),
            )
        }
        ProfileConfig::Live(c) => {
            let key = c.key.as_deref().unwrap_or("dpisim/<run>/input/...");
            (Profile::Live(LiveTrace::new(c.quantity)), format!("live {} input on {key}", c.quantity.name()))
        }
    };
    Ok(Drive::new(profile, device, description))
}
