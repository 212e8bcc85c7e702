//! The `[drive]` section of a case file: what the outlet boundary imposes, the profile in time,
//! and the lumped device model that gives the other quantity.
//!
//! ```toml
//! [drive]
//! mode = "pressure"                 # the outlet imposes the pressure drop ("flow": the flow rate)
//! [drive.profile]
//! kind = "paper_pressure_ramp"      # eq. (A2), Table B.1 row Q_max = 60 L/min, t_ramp = 0.3 s
//! q_max_lpm = 60.0
//! t_ramp_s = 0.3
//! [drive.device]
//! resistance_kpa05_min_per_l = 0.0355
//! inertance_pa_s2_per_m3 = 0.0
//! ```
//!
//! The defaults are the paper's reference case (all its results are pressure driven, eq. A2 at
//! 60 L/min, 0.3 s). Units are in the keys. Pressure drops are positive magnitudes, inlet minus
//! outlet (see [`super::laws`] for the sign of eq. A2 as printed).

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::laws::{self, PatientCurve};
use super::series::{self, CsvUnit};
use super::units::{l_to_m3, lpm_to_m3_s};
use crate::case::Problems;
use crate::case::problems::join;

/// A profile's quantity: the one its numbers are given in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Quantity {
    FlowRate,
    PressureDrop,
}

impl Quantity {
    pub fn name(self) -> &'static str {
        match self {
            Quantity::FlowRate => "flow rate",
            Quantity::PressureDrop => "pressure drop",
        }
    }
}

/// What the outlet boundary imposes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DriveMode {
    /// The inlet-outlet pressure drop (inlets at ambient, outlet at -dp(t)); the flow rate
    /// develops freely. The paper's choice for all its results. Default.
    #[default]
    Pressure,
    /// The outlet flow rate; the pressure drop develops freely.
    Flow,
}

impl DriveMode {
    pub fn quantity(self) -> Quantity {
        match self {
            DriveMode::Pressure => Quantity::PressureDrop,
            DriveMode::Flow => Quantity::FlowRate,
        }
    }
}

/// The `[drive]` section.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DriveConfig {
    /// What the outlet boundary imposes: "pressure" (default) or "flow". The profile must give
    /// that quantity.
    pub mode: DriveMode,
    /// The profile in time; default: eq. (A2), Table B.1 row 60 L/min / 0.3 s.
    pub profile: ProfileConfig,
    /// The lumped device model relating flow rate and pressure drop.
    pub device: DeviceConfig,
}

/// `[drive.device]`: the lumped device model dp = (R Q)^2 + I dQ/dt.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DeviceConfig {
    /// R, kPa^0.5 min/L, such that the steady dp in kPa is (R * Q in L/min)^2. Default 0.0355,
    /// the NEXThaler value of the paper's Table B.1 (sqrt(4.53 kPa) / 60 L/min).
    pub resistance_kpa05_min_per_l: f64,
    /// I, Pa s^2/m^3: the inertia of the air column (rho L / A for a pipe). Default 0 (quasi-steady).
    pub inertance_pa_s2_per_m3: f64,
}

impl Default for DeviceConfig {
    fn default() -> Self {
        Self { resistance_kpa05_min_per_l: 0.0355, inertance_pa_s2_per_m3: 0.0 }
    }
}

/// `[drive.profile]`: the profile in time, chosen by `kind`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ProfileConfig {
    /// Eq. (A2): pressure-drop ramp, a Table B.1 row or explicit coefficients.
    PaperPressureRamp(PaperPressureRamp),
    /// Eq. (A1): flow-rate ramp.
    PaperFlowRamp(PaperFlowRamp),
    /// Linear ramp to a peak, then hold.
    LinearRamp(LinearRampConfig),
    /// A step from 0 to a value at t = 0 (relaxation studies).
    Constant(ConstantConfig),
    /// A measured time series from a CSV file.
    Csv(CsvConfig),
    /// A parametric patient inhalation (flow rate).
    Patient(PatientConfig),
    /// Time-stamped samples streamed while the run goes (a spirometer or a test bench).
    Live(LiveConfig),
}

impl Default for ProfileConfig {
    fn default() -> Self {
        ProfileConfig::PaperPressureRamp(PaperPressureRamp::default())
    }
}

/// `kind = "paper_pressure_ramp"`: eq. (A2), dp(t) = p0 sum_i tanh(a_i (t/t_ramp)^2 / 2).
/// Either `q_max_lpm` with `t_ramp_s` select a Table B.1 row (60/0.3, 60/0.7, 80/0.3, 40/1.2),
/// or `p0_kpa` and `a` give the coefficients explicitly (then `q_max_lpm` is not given).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PaperPressureRamp {
    /// Q_max, L/min, selecting the Table B.1 row with `t_ramp_s`. Default 60 when neither
    /// `p0_kpa` nor `a` is given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub q_max_lpm: Option<f64>,
    /// t_ramp, s. Default 0.3.
    pub t_ramp_s: f64,
    /// p0, kPa (explicit coefficients; the asymptote is 3 p0). No default.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub p0_kpa: Option<f64>,
    /// [a1, a2, a3], dimensionless (explicit coefficients). No default.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub a: Option<[f64; 3]>,
}

impl Default for PaperPressureRamp {
    fn default() -> Self {
        Self { q_max_lpm: None, t_ramp_s: 0.3, p0_kpa: None, a: None }
    }
}

/// `kind = "paper_flow_ramp"`: eq. (A1), Q(t) = Q_max/2 [tanh(b1 t/t_ramp) + tanh(b2 t/t_ramp)].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PaperFlowRamp {
    /// Q_max, L/min. Default 60.
    pub q_max_lpm: f64,
    /// t_ramp, s. Default 0.3. Without `b`, one of the paper's 0.3, 0.7, 1.2 s.
    pub t_ramp_s: f64,
    /// [b1, b2], dimensionless. Default: the paper's pair for `t_ramp_s`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub b: Option<[f64; 2]>,
}

impl Default for PaperFlowRamp {
    fn default() -> Self {
        Self { q_max_lpm: 60.0, t_ramp_s: 0.3, b: None }
    }
}

/// `kind = "linear_ramp"`: v(t) = peak min(t / t_ramp, 1). The peak's key carries its unit and
/// must match `quantity`: `peak_lpm` for "flow_rate", `peak_kpa` for "pressure_drop".
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinearRampConfig {
    /// "flow_rate" or "pressure_drop". Required.
    pub quantity: Quantity,
    /// Peak flow rate, L/min (quantity = "flow_rate"). No default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub peak_lpm: Option<f64>,
    /// Peak pressure drop, kPa (quantity = "pressure_drop"). No default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub peak_kpa: Option<f64>,
    /// Ramp duration, s. Default 0.3.
    #[serde(default = "default_t_ramp_s")]
    pub t_ramp_s: f64,
}

/// `kind = "constant"`: a step from 0 to the value at t = 0. The value's key carries its unit and
/// must match `quantity`: `value_lpm` for "flow_rate", `value_kpa` for "pressure_drop".
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConstantConfig {
    /// "flow_rate" or "pressure_drop". Required.
    pub quantity: Quantity,
    /// Flow rate, L/min (quantity = "flow_rate"). No default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub value_lpm: Option<f64>,
    /// Pressure drop, kPa (quantity = "pressure_drop"). No default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub value_kpa: Option<f64>,
}

fn default_t_ramp_s() -> f64 {
    0.3
}

/// `kind = "csv"`: a time series (format in [`super::series`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CsvConfig {
    /// The CSV file, relative to the case file's folder. Required.
    pub path: std::path::PathBuf,
    /// The value column's quantity and unit when the header does not name it:
    /// "flow_rate_lpm", "pressure_drop_kpa" or "pressure_drop_pa". Default: from the header.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unit: Option<CsvUnit>,
}

/// Patient groups with a parametric inhalation (see [`PatientPreset::parameters`] for the numbers
/// and their basis).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PatientPreset {
    HealthyAdult,
    Asthma,
    Copd,
    Child,
}

/// The three numbers of a patient inhalation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PatientParameters {
    pub pif_lpm: f64,
    pub t_peak_s: f64,
    pub volume_l: f64,
}

impl PatientPreset {
    pub const ALL: [PatientPreset; 4] =
        [PatientPreset::HealthyAdult, PatientPreset::Asthma, PatientPreset::Copd, PatientPreset::Child];

    /// Peak inspiratory flow (PIF), time to peak and inhaled volume of each preset, for a forceful
    /// inhalation through a medium-to-high resistance DPI such as the NEXThaler
    /// (R = 0.0355 kPa^0.5 min/L).
    ///
    /// **All four are assumptions, not values taken from a cited study.** Their reasoning:
    /// - healthy adult, 80 L/min, 0.3 s, 2.5 L: the paper's highest ramp (80 L/min, 0.3 s, Table
    ///   B.1), i.e. an inhalation a healthy adult can produce through this device (dp at the peak
    ///   (0.0355 * 80)^2 = 8.1 kPa); 2.5 L is a deep breath of an adult (a fraction of a vital
    ///   capacity of 4-5 L).
    /// - asthma, 60 L/min, 0.4 s, 1.8 L: the paper's reference flow with a slower rise and a
    ///   smaller volume, for moderate obstruction.
    /// - COPD, 40 L/min, 0.6 s, 1.2 L: the paper's lowest ramp flow; COPD patients are commonly
    ///   reported to reach lower PIF through resistive inhalers, with a slow rise and small volume
    ///   from hyperinflation. 40 L/min gives dp = 2.0 kPa at the peak: just the dose-protector
    ///   threshold, a deliberate borderline case.
    /// - child, 40 L/min, 0.25 s, 0.8 L: a school-age child; smaller lungs (volume) and lower PIF,
    ///   but a short rise.
    pub fn parameters(self) -> PatientParameters {
        let (pif_lpm, t_peak_s, volume_l) = match self {
            PatientPreset::HealthyAdult => (80.0, 0.3, 2.5),
            PatientPreset::Asthma => (60.0, 0.4, 1.8),
            PatientPreset::Copd => (40.0, 0.6, 1.2),
            PatientPreset::Child => (40.0, 0.25, 0.8),
        };
        PatientParameters { pif_lpm, t_peak_s, volume_l }
    }
}

/// `kind = "patient"`: half-sine rise to PIF at t_peak, raised-cosine fall sized so that the
/// integral of Q is the inhaled volume (see [`super::laws`]). A flow-rate profile.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PatientConfig {
    /// "healthy_adult", "asthma", "copd" or "child". Required.
    pub preset: PatientPreset,
    /// Override of the preset's peak inspiratory flow, L/min.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pif_lpm: Option<f64>,
    /// Override of the preset's time to peak flow, s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t_peak_s: Option<f64>,
    /// Override of the preset's inhaled volume, L.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub volume_l: Option<f64>,
}

impl PatientConfig {
    /// The preset's numbers with the overrides applied.
    pub fn resolved(&self) -> PatientParameters {
        let p = self.preset.parameters();
        PatientParameters {
            pif_lpm: self.pif_lpm.unwrap_or(p.pif_lpm),
            t_peak_s: self.t_peak_s.unwrap_or(p.t_peak_s),
            volume_l: self.volume_l.unwrap_or(p.volume_l),
        }
    }
}

/// Where the samples of a live profile come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LiveSource {
    /// A zenoh subscriber on `key`, in the run's zenoh session (`[stream.zenoh]` endpoints).
    #[default]
    Zenoh,
    /// A ROS 2 topic over DDS (`std_msgs/Float64MultiArray`, `data = [time_s, value]`) on
    /// `/dpisim/input/<quantity>`, or `/` + `key`; participant as `[stream.ros2]` (domain,
    /// loopback). Needs the `ros2` cargo feature.
    Ros2,
}

/// How the run keeps pace with a live input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LivePacing {
    /// The run never runs ahead of its input: before computing time t it waits for a sample
    /// stamped >= t. Default.
    #[default]
    Live,
    /// The run never waits: it uses the samples received so far and holds the last value past
    /// them (the silence timeout still applies).
    Buffered,
}

/// What a run does once its live source has been silent (no accepted sample) for `timeout_s`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LiveTimeout {
    /// Stop cleanly: every output written up to the last time computed; summary.json says why.
    /// Default.
    #[default]
    Stop,
    /// Hold the last value to the end of the run.
    Hold,
    /// Ramp linearly from the last value to zero over `ramp_s` of simulated time, then hold zero.
    RampToZero,
}

/// `kind = "live"`: the profile arrives as time-stamped samples while the run goes (format of a
/// sample: `io::live`). Values are flow rate in L/min (quantity = "flow_rate") or pressure drop
/// in Pa (quantity = "pressure_drop"), time in s of simulated time; linear interpolation between
/// samples. After the timeout the source counts as lost: later samples are rejected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LiveConfig {
    /// "flow_rate" (L/min) or "pressure_drop" (Pa). Required.
    pub quantity: Quantity,
    /// "zenoh" (default) or "ros2".
    #[serde(default)]
    pub source: LiveSource,
    /// The zenoh key of the samples. Default `dpisim/<run>/input/flow_rate` or
    /// `dpisim/<run>/input/pressure_drop` (`<run>` = `stream.run_name`, else `case.name`). With
    /// `source = "ros2"` the topic is `/` + key (default `/dpisim/input/<quantity>`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub key: Option<String>,
    /// "live" (default: wait for the sample covering t) or "buffered" (never wait).
    #[serde(default)]
    pub pacing: LivePacing,
    /// Wall seconds without an accepted sample after which the source is silent. Default 2.
    #[serde(default = "default_live_timeout_s")]
    pub timeout_s: f64,
    /// "stop" (default), "hold" or "ramp_to_zero".
    #[serde(default)]
    pub on_timeout: LiveTimeout,
    /// Duration of the ramp of `on_timeout = "ramp_to_zero"`, s of simulated time. Default 0.1.
    #[serde(default = "default_live_ramp_s")]
    pub ramp_s: f64,
}

fn default_live_timeout_s() -> f64 {
    2.0
}

fn default_live_ramp_s() -> f64 {
    0.1
}

impl ProfileConfig {
    pub fn kind_name(&self) -> &'static str {
        match self {
            ProfileConfig::PaperPressureRamp(_) => "paper_pressure_ramp",
            ProfileConfig::PaperFlowRamp(_) => "paper_flow_ramp",
            ProfileConfig::LinearRamp(_) => "linear_ramp",
            ProfileConfig::Constant(_) => "constant",
            ProfileConfig::Csv(_) => "csv",
            ProfileConfig::Patient(_) => "patient",
            ProfileConfig::Live(_) => "live",
        }
    }

    /// The quantity of the profile; for a CSV it comes from the `unit` option, else from the
    /// file header (None if the file cannot say).
    fn quantity(&self, base_dir: &Path) -> Option<Quantity> {
        match self {
            ProfileConfig::PaperPressureRamp(_) => Some(Quantity::PressureDrop),
            ProfileConfig::PaperFlowRamp(_) | ProfileConfig::Patient(_) => Some(Quantity::FlowRate),
            ProfileConfig::LinearRamp(c) => Some(c.quantity),
            ProfileConfig::Constant(c) => Some(c.quantity),
            ProfileConfig::Live(c) => Some(c.quantity),
            ProfileConfig::Csv(c) => match c.unit {
                Some(u) => Some(u.quantity()),
                None => series::read_csv(&base_dir.join(&c.path), None).ok().map(|s| s.quantity()),
            },
        }
    }
}

/// The kinds that can give each quantity (for messages).
fn kinds_for(q: Quantity) -> &'static str {
    match q {
        Quantity::PressureDrop => {
            "paper_pressure_ramp, linear_ramp, constant or live with quantity = \"pressure_drop\", \
             or csv with a pressure_drop_kpa / pressure_drop_pa column"
        }
        Quantity::FlowRate => {
            "paper_flow_ramp, patient, linear_ramp, constant or live with quantity = \"flow_rate\", \
             or csv with a flow_rate_lpm column"
        }
    }
}

/// Checks a value given under the key that matches the quantity and nothing under the other key.
fn check_unit_keys(
    at: &str,
    quantity: Quantity,
    (flow_key, flow): (&str, Option<f64>),
    (dp_key, dp): (&str, Option<f64>),
    problems: &mut Problems,
) {
    let (want_key, want, other_key, other) = match quantity {
        Quantity::FlowRate => (flow_key, flow, dp_key, dp),
        Quantity::PressureDrop => (dp_key, dp, flow_key, flow),
    };
    match want {
        Some(v) => problems.positive(at, want_key, v),
        None => problems.push(join(at, want_key), format!("a value (the {} with quantity)", quantity.name()), "nothing"),
    }
    if other.is_some() {
        problems.push(join(at, other_key), format!("no {other_key} with quantity = {}", quantity.name()), "a value");
    }
}

impl DriveConfig {
    /// The configuration with every default made explicit, for `dpisim check` to print: the
    /// Table B.1 row's `q_max_lpm`, eq. (A1)'s `b`, a CSV's `unit` from its header, a patient
    /// preset's three numbers. Unresolvable parts (an unknown row, an unreadable file) are left
    /// as they are; `validate` reports them.
    pub fn resolved(&self, base_dir: &Path) -> DriveConfig {
        let mut out = self.clone();
        match &mut out.profile {
            ProfileConfig::PaperPressureRamp(c) => {
                if c.p0_kpa.is_none() && c.a.is_none() {
                    c.q_max_lpm = Some(c.q_max_lpm.unwrap_or(60.0));
                }
            }
            ProfileConfig::PaperFlowRamp(c) => c.b = c.b.or_else(|| laws::table_a1_b(c.t_ramp_s)),
            ProfileConfig::Csv(c) => {
                if c.unit.is_none() {
                    c.unit = series::read_csv(&base_dir.join(&c.path), None).ok().and_then(|s| s.unit());
                }
            }
            ProfileConfig::Patient(c) => {
                let p = c.resolved();
                (c.pif_lpm, c.t_peak_s, c.volume_l) = (Some(p.pif_lpm), Some(p.t_peak_s), Some(p.volume_l));
            }
            ProfileConfig::LinearRamp(_) | ProfileConfig::Constant(_) | ProfileConfig::Live(_) => {}
        }
        out
    }

    /// Validates the section; `at` is its key path (normally "drive") and `base_dir` the folder
    /// that relative CSV paths are taken from.
    pub fn validate(&self, at: &str, base_dir: &Path, problems: &mut Problems) {
        let dev = join(at, "device");
        problems.positive(&dev, "resistance_kpa05_min_per_l", self.device.resistance_kpa05_min_per_l);
        problems.non_negative(&dev, "inertance_pa_s2_per_m3", self.device.inertance_pa_s2_per_m3);

        let pat = join(at, "profile");
        match &self.profile {
            ProfileConfig::PaperPressureRamp(c) => {
                problems.positive(&pat, "t_ramp_s", c.t_ramp_s);
                match (c.q_max_lpm, c.p0_kpa, c.a) {
                    (_, None, None) => {
                        let q = c.q_max_lpm.unwrap_or(60.0);
                        if laws::table_b1_row(q, c.t_ramp_s).is_none() {
                            problems.push(
                                join(&pat, "q_max_lpm"),
                                "a Table B.1 row (q_max_lpm, t_ramp_s) = (60, 0.3), (60, 0.7), (80, 0.3) or (40, 1.2), \
                                 or explicit p0_kpa and a",
                                format!("({q}, {})", c.t_ramp_s),
                            );
                        }
                    }
                    (None, Some(p0), Some(a)) => {
                        problems.positive(&pat, "p0_kpa", p0);
                        for (i, ai) in a.iter().enumerate() {
                            problems.positive(&pat, &format!("a[{i}]"), *ai);
                        }
                    }
                    (Some(_), Some(_), _) | (Some(_), _, Some(_)) => problems.push(
                        join(&pat, "q_max_lpm"),
                        "either q_max_lpm (a Table B.1 row) or explicit p0_kpa and a, not both",
                        "both",
                    ),
                    (None, None, Some(_)) => problems.push(join(&pat, "p0_kpa"), "p0_kpa together with a", "nothing"),
                    (None, Some(_), None) => problems.push(join(&pat, "a"), "a = [a1, a2, a3] together with p0_kpa", "nothing"),
                }
            }
            ProfileConfig::PaperFlowRamp(c) => {
                problems.positive(&pat, "q_max_lpm", c.q_max_lpm);
                problems.positive(&pat, "t_ramp_s", c.t_ramp_s);
                match c.b {
                    Some(b) => {
                        problems.positive(&pat, "b[0]", b[0]);
                        problems.positive(&pat, "b[1]", b[1]);
                    }
                    None if laws::table_a1_b(c.t_ramp_s).is_none() => problems.push(
                        join(&pat, "t_ramp_s"),
                        "one of the paper's eq. (A1) ramps 0.3, 0.7, 1.2 s, or explicit b = [b1, b2]",
                        c.t_ramp_s,
                    ),
                    None => {}
                }
            }
            ProfileConfig::LinearRamp(c) => {
                check_unit_keys(&pat, c.quantity, ("peak_lpm", c.peak_lpm), ("peak_kpa", c.peak_kpa), problems);
                problems.positive(&pat, "t_ramp_s", c.t_ramp_s);
            }
            ProfileConfig::Constant(c) => {
                check_unit_keys(&pat, c.quantity, ("value_lpm", c.value_lpm), ("value_kpa", c.value_kpa), problems);
                if c.quantity == Quantity::FlowRate && self.device.inertance_pa_s2_per_m3 > 0.0 {
                    problems.push(
                        join(&dev, "inertance_pa_s2_per_m3"),
                        "0 with a flow-rate step (a jump of Q through an inertance needs an infinite pressure drop)",
                        self.device.inertance_pa_s2_per_m3,
                    );
                }
            }
            ProfileConfig::Csv(c) => {
                let path = base_dir.join(&c.path);
                if !path.is_file() {
                    problems.file_exists(&pat, "path", &path);
                } else if let Err(e) = series::read_csv(&path, c.unit) {
                    problems.push(
                        join(&pat, "path"),
                        "a profile CSV (header time_s,flow_rate_lpm | pressure_drop_kpa | pressure_drop_pa; \
                         finite values, increasing time, non-negative values, at least 2 rows)",
                        e,
                    );
                }
            }
            // Checked below, with the device.
            ProfileConfig::Live(_) => {}
            ProfileConfig::Patient(c) => {
                let p = c.resolved();
                problems.in_range(&pat, "pif_lpm", p.pif_lpm, 1.0, 300.0);
                problems.in_range(&pat, "t_peak_s", p.t_peak_s, 0.01, 10.0);
                problems.in_range(&pat, "volume_l", p.volume_l, 0.01, 10.0);
                let (q, v) = (lpm_to_m3_s(p.pif_lpm), l_to_m3(p.volume_l));
                if p.pif_lpm > 0.0 && p.t_peak_s > 0.0 && PatientCurve::new(q, p.t_peak_s, v).is_none() {
                    let rise_l = 1000.0 * PatientCurve::rise_volume_m3(q, p.t_peak_s);
                    problems.push(
                        join(&pat, "volume_l"),
                        format!("more than the half-sine rise volume 2 PIF t_peak / pi = {rise_l:.3} L"),
                        p.volume_l,
                    );
                }
            }
        }

        if let ProfileConfig::Live(c) = &self.profile {
            if c.source == LiveSource::Ros2 && !cfg!(feature = "ros2") {
                problems.push(join(&pat, "source"), "\"zenoh\" (built without the `ros2` cargo feature)", "\"ros2\"");
            }
            problems.positive(&pat, "timeout_s", c.timeout_s);
            problems.positive(&pat, "ramp_s", c.ramp_s);
            if let Some(key) = &c.key {
                if key.is_empty() || key.contains(['*', '$', '#', '?']) || key.split('/').any(str::is_empty) {
                    problems.push(join(&pat, "key"), "a zenoh key without wildcards or empty '/' segments", format!("\"{key}\""));
                }
            }
            if c.quantity == Quantity::PressureDrop && self.device.inertance_pa_s2_per_m3 > 0.0 {
                problems.push(
                    join(&dev, "inertance_pa_s2_per_m3"),
                    "0 with a live pressure-drop input (the flow-rate ODE is tabulated ahead of time, which a live input cannot be)",
                    self.device.inertance_pa_s2_per_m3,
                );
            }
        }

        if let Some(q) = self.profile.quantity(base_dir) {
            let want = self.mode.quantity();
            if q != want {
                let mode = match self.mode {
                    DriveMode::Pressure => "pressure",
                    DriveMode::Flow => "flow",
                };
                problems.push(
                    pat,
                    format!("a {} profile for mode = \"{mode}\" ({})", want.name(), kinds_for(want)),
                    format!("kind = \"{}\", a {} profile", self.profile.kind_name(), q.name()),
                );
            }
        }
    }
}
