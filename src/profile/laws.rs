//! The analytic profile laws, in SI (s, Pa, m^3/s), each with its value and time derivative.
//!
//! ## Paper eq. (A2): pressure ramp (Ponzini et al. 2021, Appendix B, Table B.1)
//!
//! ```text
//! dp(t) = p0 * sum_{i=1..3} [ 2 exp(-a_i s^2) / (1 + exp(-a_i s^2)) - 1 ],   s = t / t_ramp
//! ```
//!
//! Each bracket equals `-tanh(a_i s^2 / 2)`: as printed, (A2) is negative, the outlet pressure
//! relative to the ambient inlets. **Sign convention of dpisim:** the pressure drop is reported
//! as a positive magnitude, inlet minus outlet,
//!
//! ```text
//! dp(t) = p0 * sum_i tanh(a_i s^2 / 2)        -> 3 p0 for t >> t_ramp,
//! ```
//!
//! so that the outlet boundary sits at `-dp(t)` relative to the inlets. `tanh` is used rather
//! than the printed quotient because it is the same function and does not overflow.
//!
//! ## Paper eq. (A1): flow ramp
//!
//! ```text
//! Q(t) = Q_max / 2 [ tanh(b1 t / t_ramp) + tanh(b2 t / t_ramp) ]
//! ```
//!
//! with (b1, b2) = (2.92, 7.68), (3.33, 16.08), (3.39, 40.93) for t_ramp = 0.3, 0.7, 1.2 s.
//!
//! ## Ramp-and-hold, step, and the patient curve
//!
//! - linear ramp: `v(t) = peak * min(t / t_ramp, 1)`;
//! - step (constant): `v(t) = value` for `t >= 0`;
//! - patient inhalation, peak inspiratory flow `PIF` at `t_peak`, inhaled volume `V`:
//!
//!   ```text
//!   Q(t) = PIF sin(pi t / (2 t_peak))                        0 <= t <= t_peak     (half-sine rise)
//!   Q(t) = PIF [1 + cos(pi (t - t_peak) / t_fall)] / 2        t_peak < t <= t_peak + t_fall
//!   Q(t) = 0                                                  after
//!   ```
//!
//!   The rise holds `PIF 2 t_peak / pi`, the fall `PIF t_fall / 2`, so the volume fixes
//!   `t_fall = 2 (V - 2 PIF t_peak / pi) / PIF`, which must be positive. Q and dQ/dt are
//!   continuous (dQ/dt = 0 at the peak and at the end), so dp = (R Q)^2 + I dQ/dt has no jump.
//!
//! Every law is zero for t < 0 (fluid at rest before the inhalation starts).

use std::f64::consts::PI;

/// One row of the paper's Table B.1 (fit of eq. A2 to the measured pressure drops).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TableB1Row {
    pub q_max_lpm: f64,
    pub t_ramp_s: f64,
    pub p0_kpa: f64,
    pub a: [f64; 3],
}

/// Table B.1 of Ponzini et al. (2021), as printed.
pub const TABLE_B1: [TableB1Row; 4] = [
    TableB1Row { q_max_lpm: 60.0, t_ramp_s: 0.3, p0_kpa: 1.51, a: [6.22, 39.82, 247.66] },
    TableB1Row { q_max_lpm: 60.0, t_ramp_s: 0.7, p0_kpa: 1.46, a: [8.55, 69.89, 1448.78] },
    TableB1Row { q_max_lpm: 80.0, t_ramp_s: 0.3, p0_kpa: 2.64, a: [6.98, 24.10, 107.20] },
    TableB1Row { q_max_lpm: 40.0, t_ramp_s: 1.2, p0_kpa: 0.67, a: [7.06, 67.34, 2932.65] },
];

/// (t_ramp_s, [b1, b2]) of eq. (A1), as printed.
pub const TABLE_A1: [(f64, [f64; 2]); 3] =
    [(0.3, [2.92, 7.68]), (0.7, [3.33, 16.08]), (1.2, [3.39, 40.93])];

fn same(x: f64, y: f64) -> bool {
    (x - y).abs() <= 1e-9 * y.abs().max(1.0)
}

/// The Table B.1 row for (Q_max, t_ramp), if the paper has one.
pub fn table_b1_row(q_max_lpm: f64, t_ramp_s: f64) -> Option<TableB1Row> {
    TABLE_B1.iter().copied().find(|r| same(r.q_max_lpm, q_max_lpm) && same(r.t_ramp_s, t_ramp_s))
}

/// (b1, b2) of eq. (A1) for t_ramp, if the paper has them.
pub fn table_a1_b(t_ramp_s: f64) -> Option<[f64; 2]> {
    TABLE_A1.iter().find(|(t, _)| same(*t, t_ramp_s)).map(|(_, b)| *b)
}

/// Eq. (A2) as a positive pressure drop (inlet minus outlet), Pa.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PressureRampA2 {
    pub p0_pa: f64,
    pub a: [f64; 3],
    pub t_ramp_s: f64,
}

impl PressureRampA2 {
    pub fn from_row(row: TableB1Row) -> Self {
        Self { p0_pa: row.p0_kpa * 1000.0, a: row.a, t_ramp_s: row.t_ramp_s }
    }

    /// dp(t) = p0 sum_i tanh(a_i s^2 / 2), s = t / t_ramp.
    pub fn pressure_drop_pa(&self, t_s: f64) -> f64 {
        if t_s < 0.0 {
            return 0.0;
        }
        let s2 = (t_s / self.t_ramp_s).powi(2);
        self.p0_pa * self.a.iter().map(|a| (0.5 * a * s2).tanh()).sum::<f64>()
    }

    /// The asymptote 3 p0, Pa.
    pub fn asymptote_pa(&self) -> f64 {
        3.0 * self.p0_pa
    }
}

/// Eq. (A1), m^3/s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlowRampA1 {
    pub q_max_m3_s: f64,
    pub b: [f64; 2],
    pub t_ramp_s: f64,
}

impl FlowRampA1 {
    pub fn flow_rate_m3_s(&self, t_s: f64) -> f64 {
        if t_s < 0.0 {
            return 0.0;
        }
        let s = t_s / self.t_ramp_s;
        0.5 * self.q_max_m3_s * self.b.iter().map(|b| (b * s).tanh()).sum::<f64>()
    }

    /// dQ/dt = Q_max / (2 t_ramp) sum_i b_i (1 - tanh^2(b_i s)), m^3/s^2.
    pub fn flow_rate_rate_m3_s2(&self, t_s: f64) -> f64 {
        if t_s < 0.0 {
            return 0.0;
        }
        let s = t_s / self.t_ramp_s;
        let sum: f64 = self.b.iter().map(|b| b * (1.0 - (b * s).tanh().powi(2))).sum();
        0.5 * self.q_max_m3_s * sum / self.t_ramp_s
    }
}

/// Ramp-and-hold in SI units of its quantity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearRamp {
    pub peak_si: f64,
    pub t_ramp_s: f64,
}

impl LinearRamp {
    pub fn value_si(&self, t_s: f64) -> f64 {
        if t_s < 0.0 { 0.0 } else { self.peak_si * (t_s / self.t_ramp_s).min(1.0) }
    }

    pub fn rate_si(&self, t_s: f64) -> f64 {
        if (0.0..self.t_ramp_s).contains(&t_s) { self.peak_si / self.t_ramp_s } else { 0.0 }
    }
}

/// Half-sine rise to the peak inspiratory flow, raised-cosine fall; see the module doc.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PatientCurve {
    pub pif_m3_s: f64,
    pub t_peak_s: f64,
    pub t_fall_s: f64,
}

impl PatientCurve {
    /// Volume of the half-sine rise, m^3.
    pub fn rise_volume_m3(pif_m3_s: f64, t_peak_s: f64) -> f64 {
        2.0 * pif_m3_s * t_peak_s / PI
    }

    /// The curve with the given inhaled volume; `None` when the volume does not exceed the rise
    /// volume 2 PIF t_peak / pi (no room for the fall).
    pub fn new(pif_m3_s: f64, t_peak_s: f64, volume_m3: f64) -> Option<Self> {
        let fall_volume = volume_m3 - Self::rise_volume_m3(pif_m3_s, t_peak_s);
        (fall_volume > 0.0 && pif_m3_s > 0.0 && t_peak_s > 0.0)
            .then(|| Self { pif_m3_s, t_peak_s, t_fall_s: 2.0 * fall_volume / pif_m3_s })
    }

    pub fn end_s(&self) -> f64 {
        self.t_peak_s + self.t_fall_s
    }

    /// Inhaled volume, m^3 (closed form of the integral).
    pub fn volume_m3(&self) -> f64 {
        Self::rise_volume_m3(self.pif_m3_s, self.t_peak_s) + 0.5 * self.pif_m3_s * self.t_fall_s
    }

    pub fn flow_rate_m3_s(&self, t_s: f64) -> f64 {
        if t_s < 0.0 || t_s > self.end_s() {
            0.0
        } else if t_s <= self.t_peak_s {
            self.pif_m3_s * (0.5 * PI * t_s / self.t_peak_s).sin()
        } else {
            0.5 * self.pif_m3_s * (1.0 + (PI * (t_s - self.t_peak_s) / self.t_fall_s).cos())
        }
    }

    pub fn flow_rate_rate_m3_s2(&self, t_s: f64) -> f64 {
        if t_s < 0.0 || t_s > self.end_s() {
            0.0
        } else if t_s <= self.t_peak_s {
            self.pif_m3_s * 0.5 * PI / self.t_peak_s * (0.5 * PI * t_s / self.t_peak_s).cos()
        } else {
            -0.5 * self.pif_m3_s * PI / self.t_fall_s * (PI * (t_s - self.t_peak_s) / self.t_fall_s).sin()
        }
    }
}
