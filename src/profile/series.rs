//! Time series profiles: a measured flow rate or pressure drop read from a CSV file.
//!
//! ## File format
//!
//! ```text
//! time_s,flow_rate_lpm          # or pressure_drop_kpa, or pressure_drop_pa
//! 0.0,0.0
//! 0.05,22.5
//! ...
//! ```
//!
//! - Line 1 is the header. Its second column names the quantity and its unit
//!   (`flow_rate_lpm`, `pressure_drop_kpa`, `pressure_drop_pa`) and its first column is `time_s`;
//!   or the case gives the unit (`unit = "..."` in `[drive.profile]`), and the header names are
//!   then free, except that a header naming a different unit is refused.
//! - Exactly two columns; lines starting with `#` are comments; fields are trimmed.
//! - Every value finite; time >= 0 s and strictly increasing; flow rate and pressure drop >= 0
//!   (the pressure drop is the positive magnitude inlet minus outlet, see [`super::laws`]);
//!   at least two data rows.
//!
//! Each refusal names the file, the 1-based line (header = line 1) and what was wrong.
//!
//! ## Interpolation
//!
//! Linear between samples; the first value is held from t = 0 to the first sample, the last value
//! after the last sample; zero for t < 0. The interpolant is clamped to the two end values of its
//! segment, so that rounding can never take it outside them.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::Quantity;
use super::error::ProfileError;

/// The quantity and unit of a CSV's value column, as written in its header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CsvUnit {
    /// Flow rate in L/min.
    FlowRateLpm,
    /// Pressure drop (inlet minus outlet) in kPa.
    PressureDropKpa,
    /// Pressure drop (inlet minus outlet) in Pa.
    PressureDropPa,
}

impl CsvUnit {
    pub const ALL: [CsvUnit; 3] = [CsvUnit::FlowRateLpm, CsvUnit::PressureDropKpa, CsvUnit::PressureDropPa];

    /// The header name of the value column.
    pub fn header(self) -> &'static str {
        match self {
            CsvUnit::FlowRateLpm => "flow_rate_lpm",
            CsvUnit::PressureDropKpa => "pressure_drop_kpa",
            CsvUnit::PressureDropPa => "pressure_drop_pa",
        }
    }

    pub fn from_header(name: &str) -> Option<CsvUnit> {
        Self::ALL.into_iter().find(|u| u.header() == name)
    }

    pub fn quantity(self) -> Quantity {
        match self {
            CsvUnit::FlowRateLpm => Quantity::FlowRate,
            CsvUnit::PressureDropKpa | CsvUnit::PressureDropPa => Quantity::PressureDrop,
        }
    }

    /// Factor from the file's unit to SI (m^3/s or Pa).
    pub fn to_si(self) -> f64 {
        match self {
            CsvUnit::FlowRateLpm => 1.0 / super::units::LPM_PER_M3_S,
            CsvUnit::PressureDropKpa => 1000.0,
            CsvUnit::PressureDropPa => 1.0,
        }
    }
}

/// A sampled profile, SI inside (s; m^3/s or Pa).
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    time_s: Vec<f64>,
    value_si: Vec<f64>,
    quantity: Quantity,
    /// The unit of the file it was read from (None when built from samples).
    unit: Option<CsvUnit>,
}

impl Series {
    /// A series from samples in SI units. Refused (with the sample index in the message) unless
    /// there are at least two samples, all finite, times >= 0 and strictly increasing, values >= 0.
    pub fn new(time_s: Vec<f64>, value_si: Vec<f64>, quantity: Quantity) -> Result<Self, String> {
        if time_s.len() != value_si.len() {
            return Err(format!("{} times but {} values", time_s.len(), value_si.len()));
        }
        if time_s.len() < 2 {
            return Err(format!("too few samples: at least 2 needed, found {}", time_s.len()));
        }
        for i in 0..time_s.len() {
            let prev = (i > 0).then(|| time_s[i - 1]);
            if let Err(m) = check_sample(time_s[i], value_si[i], prev, quantity) {
                return Err(format!("sample {i}: {m}"));
            }
        }
        Ok(Self { time_s, value_si, quantity, unit: None })
    }

    pub fn quantity(&self) -> Quantity {
        self.quantity
    }

    /// The unit of the CSV file the series was read from.
    pub fn unit(&self) -> Option<CsvUnit> {
        self.unit
    }

    pub fn time_s(&self) -> &[f64] {
        &self.time_s
    }

    pub fn value_si(&self) -> &[f64] {
        &self.value_si
    }

    pub fn end_s(&self) -> f64 {
        self.time_s[self.time_s.len() - 1]
    }

    /// The interpolated value at t, SI.
    pub fn value_at(&self, t_s: f64) -> f64 {
        if t_s < 0.0 {
            return 0.0;
        }
        match interpolate(&self.time_s, &self.value_si, t_s) {
            None if t_s < self.time_s[0] => self.value_si[0],
            None => self.value_si[self.value_si.len() - 1],
            Some(v) => v,
        }
    }

    /// The slope of the segment holding t (SI per second); zero outside the samples.
    pub fn rate_at(&self, t_s: f64) -> f64 {
        if t_s < 0.0 {
            return 0.0;
        }
        match segment(&self.time_s, t_s) {
            None => 0.0,
            Some(i) => (self.value_si[i + 1] - self.value_si[i]) / (self.time_s[i + 1] - self.time_s[i]),
        }
    }
}

fn check_sample(t: f64, v: f64, prev_t: Option<f64>, quantity: Quantity) -> Result<(), String> {
    if !t.is_finite() {
        return Err(format!("time_s is {t}, expected a finite number"));
    }
    if !v.is_finite() {
        return Err(format!("the {} is {v}, expected a finite number", quantity.name()));
    }
    if t < 0.0 {
        return Err(format!("time_s is {t}, expected >= 0"));
    }
    if let Some(p) = prev_t.filter(|&p| t <= p) {
        return Err(format!("time_s {t} does not increase (previous row has {p})"));
    }
    if v < 0.0 {
        return Err(format!("negative {} {v}, expected >= 0", quantity.name()));
    }
    Ok(())
}

/// Reads a profile CSV (format in the module doc). `unit` is the case's `unit` option, if given.
pub fn read_csv(path: &Path, unit: Option<CsvUnit>) -> Result<Series, ProfileError> {
    let csv_err = |line: Option<u64>, message: String| ProfileError::Csv { path: path.to_path_buf(), line, message };
    let file = std::fs::File::open(path).map_err(|source| ProfileError::Io { path: path.to_path_buf(), source })?;
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .flexible(true)
        .trim(csv::Trim::All)
        .comment(Some(b'#'))
        .from_reader(file);

    let header = reader.headers().map_err(|e| csv_err(e.position().map(|p| p.line()), e.to_string()))?.clone();
    let header_line = header.position().map(|p| p.line()).or(Some(1));
    let expected_header = "a header 'time_s,<quantity>' with <quantity> one of flow_rate_lpm, pressure_drop_kpa, pressure_drop_pa";
    if header.len() != 2 {
        return Err(csv_err(
            header_line,
            format!("expected 2 columns ({expected_header}), found {} ('{}')", header.len(), header.iter().collect::<Vec<_>>().join(",")),
        ));
    }
    let named = CsvUnit::from_header(&header[1]);
    let unit = match (unit, named) {
        (Some(u), Some(n)) if u != n => {
            return Err(csv_err(
                header_line,
                format!("the header names the unit '{}' but the case sets unit = '{}'", n.header(), u.header()),
            ));
        }
        (Some(u), _) => u,
        (None, Some(n)) => {
            if &header[0] != "time_s" {
                return Err(csv_err(header_line, format!("the first column must be 'time_s' (seconds), found '{}'", &header[0])));
            }
            n
        }
        (None, None) => {
            return Err(csv_err(
                header_line,
                format!("missing unit: expected {expected_header} (or a `unit` option in the case), found '{}'", &header[1]),
            ));
        }
    };
    let quantity = unit.quantity();
    let (mut times, mut values) = (Vec::new(), Vec::new());
    for record in reader.records() {
        let record = record.map_err(|e| csv_err(e.position().map(|p| p.line()), e.to_string()))?;
        let line = record.position().map(|p| p.line());
        if record.len() != 2 {
            return Err(csv_err(line, format!("expected 2 fields (time_s, {}), found {}", unit.header(), record.len())));
        }
        let parse = |i: usize, name: &str| -> Result<f64, ProfileError> {
            record[i].parse::<f64>().map_err(|_| csv_err(line, format!("{name} '{}' is not a number", &record[i])))
        };
        let t = parse(0, "time_s")?;
        let v = parse(1, unit.header())?;
        check_sample(t, v, times.last().copied(), quantity).map_err(|m| csv_err(line, m))?;
        times.push(t);
        values.push(v * unit.to_si());
    }
    if times.len() < 2 {
        return Err(csv_err(None, format!("too few rows: at least 2 data rows needed, found {}", times.len())));
    }
    let series = Series::new(times, values, quantity).map_err(|m| csv_err(None, m))?;
    Ok(Series { unit: Some(unit), ..series })
}

/// Writes `(time_s, value)` samples, the value in `unit` (the file's own unit, not SI), with a
/// header `time_s,<unit>`. Values are written in Rust's shortest round-trip form, so reading the
/// file back gives the same numbers.
pub fn write_csv(path: &Path, unit: CsvUnit, samples: &[(f64, f64)]) -> Result<(), ProfileError> {
    let io = |e: std::io::Error| ProfileError::Io { path: path.to_path_buf(), source: e };
    let mut writer = csv::Writer::from_path(path).map_err(|e| io(e.into()))?;
    writer.write_record(["time_s", unit.header()]).map_err(|e| io(e.into()))?;
    for (t, v) in samples {
        writer.write_record([t.to_string(), v.to_string()]).map_err(|e| io(e.into()))?;
    }
    writer.flush().map_err(io)
}

/// Index i of the segment [t_i, t_{i+1}] of the increasing `time_s` holding t; None outside
/// [t_0, t_n] and with fewer than two samples.
pub fn segment(time_s: &[f64], t_s: f64) -> Option<usize> {
    let n = time_s.len();
    if n < 2 || !(t_s >= time_s[0] && t_s <= time_s[n - 1]) {
        return None;
    }
    // First index whose time exceeds t, minus one; capped at the last segment for t = t_n.
    let i = time_s.partition_point(|&ti| ti <= t_s);
    Some(i.saturating_sub(1).min(n - 2))
}

/// The samples `(time_s, value)` linearly interpolated at t, never outside the segment's two
/// values; None outside [t_0, t_n] ([`segment`]).
pub fn interpolate(time_s: &[f64], value: &[f64], t_s: f64) -> Option<f64> {
    segment(time_s, t_s).map(|i| {
        let (t0, t1) = (time_s[i], time_s[i + 1]);
        let (v0, v1) = (value[i], value[i + 1]);
        let w = (t_s - t0) / (t1 - t0);
        (v0 + (v1 - v0) * w).clamp(v0.min(v1), v0.max(v1))
    })
}
