//! The lumped device model: the whole inhaler as one resistance and one inertance,
//!
//! ```text
//! dp = (R Q)^2 + I dQ/dt          (R in kPa^0.5 min/L with Q in L/min gives dp in kPa)
//! ```
//!
//! In SI, dp_Pa = k Q_m3s |Q_m3s| + I dQ/dt with k = 1000 (60 000 R)^2 Pa s^2/m^6 (4.54e9 for the
//! paper's R = 0.0355). The quadratic law is the usual one for inhalers (pressure drop of a
//! turbulent orifice); the paper's Table B.1 gives R = sqrt(dp_steady)/Q_max = 0.0355, 0.0349,
//! 0.0352, 0.0354 for its four ramps.
//!
//! - Flow imposed: dp(t) follows directly from Q and dQ/dt.
//! - Pressure imposed, I = 0: Q = sqrt(dp) / R (quasi-steady).
//! - Pressure imposed, I > 0: the ODE `I dQ/dt = dp(t) - k Q |Q|`, Q(0) = 0 (air at rest), is
//!   integrated by classical RK4 onto a table with nodes every `TABLE_STEP_S` (sub-stepped so that
//!   each RK4 step is at most half the smallest time constant I / (2 k Q_peak)); between nodes Q
//!   is a cubic Hermite interpolant using dQ/dt from the ODE, so the table is accurate to the
//!   RK4 error. Past the table's end, the ODE is integrated on from its last node at each call.
//!   When I / (2 k Q_peak) is below [`NEGLIGIBLE_TAU_S`] (1 us, half the paper's CFD step), the
//!   inertance has no effect at any time scale the simulation resolves, and the quasi-steady
//!   relation is used instead.
//!
//! A pressure step dp on air at rest has the closed-form response
//!
//! ```text
//! Q(t) = Q_inf tanh(t / tau),    Q_inf = sqrt(dp / k),    tau = I / (k Q_inf) = I / sqrt(k dp),
//! ```
//!
//! the leading term of the paper's relaxation law, eq. (1), Q(t) = Q_max [tanh(t/tau*) + ...].
//! So an inertance calibrated to the CFD's relaxation time is I = tau* sqrt(k dp); tau* of a few
//! ms at 60 L/min (k = 4.54e9 Pa s^2/m^6, dp = 4.53 kPa) means I of order 10^4 Pa s^2/m^3.

use super::units::LPM_PER_M3_S;

/// Spacing of the flow-rate table nodes under pressure driving with inertance, s.
pub const TABLE_STEP_S: f64 = 1.0e-4;
/// Time constants below this are treated as zero (quasi-steady), s.
pub const NEGLIGIBLE_TAU_S: f64 = 1.0e-6;

/// R and I of the device.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviceModel {
    pub resistance_kpa05_min_per_l: f64,
    pub inertance_pa_s2_per_m3: f64,
}

impl DeviceModel {
    /// k = dp / Q^2 in SI, Pa s^2/m^6.
    pub fn k_pa_s2_per_m6(&self) -> f64 {
        let r_si = self.resistance_kpa05_min_per_l * LPM_PER_M3_S;
        1000.0 * r_si * r_si
    }

    /// dp = k Q |Q| + I dQ/dt, Pa.
    pub fn pressure_drop_pa(&self, flow_rate_m3_s: f64, flow_rate_rate_m3_s2: f64) -> f64 {
        self.k_pa_s2_per_m6() * flow_rate_m3_s * flow_rate_m3_s.abs() + self.inertance_pa_s2_per_m3 * flow_rate_rate_m3_s2
    }

    /// The steady flow rate under dp: Q = sign(dp) sqrt(|dp| / k), m^3/s.
    pub fn steady_flow_rate_m3_s(&self, pressure_drop_pa: f64) -> f64 {
        pressure_drop_pa.signum() * (pressure_drop_pa.abs() / self.k_pa_s2_per_m6()).sqrt()
    }

    /// dQ/dt of the ODE I dQ/dt = dp - k Q |Q|.
    fn rate(&self, dp_pa: f64, q: f64) -> f64 {
        (dp_pa - self.k_pa_s2_per_m6() * q * q.abs()) / self.inertance_pa_s2_per_m3
    }
}

/// Q(t) under an imposed dp(t) with inertance: the RK4 table described in the module doc.
#[derive(Debug, Clone)]
pub(crate) struct InertialResponse {
    device: DeviceModel,
    node_dt_s: f64,
    substeps: usize,
    /// Q at t = i * node_dt_s.
    flow_m3_s: Vec<f64>,
}

impl InertialResponse {
    /// Integrates up to `horizon_s`; `dp_peak_pa` sets the sub-step (largest flow, fastest mode).
    pub(crate) fn new(device: DeviceModel, dp: &dyn Fn(f64) -> f64, horizon_s: f64, dp_peak_pa: f64) -> Self {
        let q_peak = device.steady_flow_rate_m3_s(dp_peak_pa.abs()).max(1e-12);
        let tau = device.inertance_pa_s2_per_m3 / (2.0 * device.k_pa_s2_per_m6() * q_peak);
        let node_dt_s = TABLE_STEP_S;
        let substeps = ((node_dt_s / (0.5 * tau)).ceil() as usize).max(1);
        let n = (horizon_s / node_dt_s).ceil() as usize + 1;
        let mut flow_m3_s = Vec::with_capacity(n);
        flow_m3_s.push(0.0);
        let mut q = 0.0;
        for i in 1..n {
            q = Self::advance(&device, dp, (i - 1) as f64 * node_dt_s, q, node_dt_s, substeps);
            flow_m3_s.push(q);
        }
        Self { device, node_dt_s, substeps, flow_m3_s }
    }

    /// The end of the table, s.
    pub(crate) fn horizon_s(&self) -> f64 {
        (self.flow_m3_s.len() - 1) as f64 * self.node_dt_s
    }

    /// Continues the table to at least `horizon_s` (the same RK4 steps, so values already in the
    /// table and values past its old end are those of one integration).
    pub(crate) fn extend_to(&mut self, dp: &dyn Fn(f64) -> f64, horizon_s: f64) {
        let n = (horizon_s / self.node_dt_s).ceil() as usize + 1;
        let mut q = self.flow_m3_s[self.flow_m3_s.len() - 1];
        for i in self.flow_m3_s.len()..n {
            q = Self::advance(&self.device, dp, (i - 1) as f64 * self.node_dt_s, q, self.node_dt_s, self.substeps);
            self.flow_m3_s.push(q);
        }
    }

    /// The time constant I / (2 k Q) at the flow that dp_peak drives.
    pub(crate) fn time_constant_s(device: &DeviceModel, dp_peak_pa: f64) -> f64 {
        let q_peak = device.steady_flow_rate_m3_s(dp_peak_pa.abs()).max(1e-12);
        device.inertance_pa_s2_per_m3 / (2.0 * device.k_pa_s2_per_m6() * q_peak)
    }

    /// RK4 from (t0, q0) over `span` in `substeps` equal steps.
    fn advance(device: &DeviceModel, dp: &dyn Fn(f64) -> f64, t0: f64, q0: f64, span: f64, substeps: usize) -> f64 {
        let h = span / substeps as f64;
        let mut q = q0;
        for j in 0..substeps {
            let t = t0 + j as f64 * h;
            let k1 = device.rate(dp(t), q);
            let k2 = device.rate(dp(t + 0.5 * h), q + 0.5 * h * k1);
            let k3 = device.rate(dp(t + 0.5 * h), q + 0.5 * h * k2);
            let k4 = device.rate(dp(t + h), q + h * k3);
            q += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
        }
        q
    }

    pub(crate) fn flow_rate_m3_s(&self, dp: &dyn Fn(f64) -> f64, t_s: f64) -> f64 {
        if t_s <= 0.0 {
            return 0.0;
        }
        let last = self.flow_m3_s.len() - 1;
        let t_last = last as f64 * self.node_dt_s;
        if t_s >= t_last {
            // Past the table: integrate on from the last node, in steps no longer than the table's.
            let span = t_s - t_last;
            let steps = ((span / self.node_dt_s).ceil() as usize).max(1) * self.substeps;
            return Self::advance(&self.device, dp, t_last, self.flow_m3_s[last], span, steps);
        }
        let i = ((t_s / self.node_dt_s).floor() as usize).min(last - 1);
        let (t0, t1) = (i as f64 * self.node_dt_s, (i + 1) as f64 * self.node_dt_s);
        let (q0, q1) = (self.flow_m3_s[i], self.flow_m3_s[i + 1]);
        let (d0, d1) = (self.device.rate(dp(t0), q0), self.device.rate(dp(t1), q1));
        // Cubic Hermite on [t0, t1] with end slopes from the ODE.
        let h = t1 - t0;
        let s = (t_s - t0) / h;
        let (s2, s3) = (s * s, s * s * s);
        (2.0 * s3 - 3.0 * s2 + 1.0) * q0 + (s3 - 2.0 * s2 + s) * h * d0 + (-2.0 * s3 + 3.0 * s2) * q1 + (s3 - s2) * h * d1
    }
}
