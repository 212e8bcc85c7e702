//! The relaxation of the flow rate after a sudden constant pressure drop from rest, fitted with
//! the paper's eq. (1) (Ponzini et al. 2021, §3.1):
//!
//! ```text
//! Q(t) = Q_max [ tanh(t / tau*) + e^(-t / tau*) sum_i a_i sin(w_i t) ]
//! ```
//!
//! `Q_max` is the asymptotic flow rate, `tau*` the relaxation time, the damped sines the
//! start-up oscillation. With no sines (`N = 0`) the model is the tanh alone.
//!
//! ## Method (variable projection)
//!
//! For fixed outer parameters `(tau, w_1..w_N)` the model is linear in `(Q_max, Q_max a_i)`:
//! the columns `tanh(t/tau)` and `e^(-t/tau) sin(w_i t)`, solved by linear least squares (SVD,
//! so a column that vanishes, e.g. `w -> 0`, does not break the solve). The outer parameters are
//! found on the profiled sum of squares `S(tau, w)`:
//! 1. tanh only: `ln tau` on a 161-point grid over `[T/1000, 10 T]` (`T` the time span), then
//!    golden-section search in the bracket around the grid minimum;
//! 2. each further sine in turn: `w` scanned on a grid from `pi / T` (half a period in the
//!    window) to `pi / median dt` (the Nyquist rate of the median spacing) in steps of
//!    `pi / (4 T)` (4x oversampled against the window's resolution `2 pi / T`) with the other frequencies
//!    held: the least-squares periodogram of the residual, exact for non-uniform
//!    samples; at each `w` tau is tried on a coarse log grid (25 points over `[T/1000, 10 T]`,
//!    and the current tau), since a sine that damps more slowly than the current tau allows is
//!    invisible at that tau; the best `(w, tau)` is refined by golden section in `w`;
//!    frequencies closer than the resolution `2 pi / T` to one already found are skipped (and
//!    kept apart in step 3): unresolved pairs fit as a beat with huge opposite amplitudes;
//!    step 3 also keeps each `w` in `[w_min / 2, w_max]` (a `w -> 0` sine is a `t e^(-t/tau)`
//!    term with a diverging amplitude, not an oscillation);
//! 3. after each added sine, coordinate descent on `ln tau` and every `w_i` (golden section in
//!    a local bracket that moves while the minimum sits on its edge) until `S` changes by less
//!    than 1e-13 relative.
//!
//! The tanh-only fit is always reported next to the fit with sines: eq. (1) is the latter, the
//! former its `N = 0` case (a cruder `tau*` that absorbs the oscillation).

use std::path::{Path, PathBuf};

use nalgebra::{DMatrix, DVector};
use serde::Serialize;

/// Why a relaxation fit could not be made.
#[derive(Debug, thiserror::Error)]
pub enum RelaxationError {
    #[error("{path}: {message}")]
    Read { path: PathBuf, message: String },
    #[error("{path}, line {line}, column '{column}': {message}")]
    Value { path: PathBuf, line: u64, column: String, message: String },
    #[error("too few samples for the fit: {found} (with {sines} sines at least {needed})")]
    TooFewSamples { found: usize, needed: usize, sines: usize },
    #[error("sample {index} (t = {t} s): {what} is not finite ({value})")]
    NonFinite { index: usize, t: f64, what: &'static str, value: f64 },
    #[error("sample {index}: time {t} s does not increase (previous {previous} s)")]
    NotIncreasing { index: usize, t: f64, previous: f64 },
    #[error("the series never rises: {0}")]
    NeverRises(String),
    #[error("time and value series differ in length: {0} and {1}")]
    Length(usize, usize),
    #[error("the least-squares fit failed: {0}")]
    Solve(String),
    #[error("{path}: drawing the plot failed: {message}")]
    Plot { path: PathBuf, message: String },
}

/// One fit of eq. (1).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Eq1Fit {
    /// Relaxation time tau*, s.
    pub tau_s: f64,
    /// Asymptotic flow rate, in the unit of the samples.
    pub q_max: f64,
    /// Sine amplitudes a_i (relative to Q_max), in the order found.
    pub amplitudes: Vec<f64>,
    /// Angular frequencies w_i, rad/s.
    pub omegas_rad_s: Vec<f64>,
    /// Frequencies w_i / (2 pi), Hz.
    pub frequencies_hz: Vec<f64>,
    /// sqrt(mean (Q_i - model_i)^2) / |Q_max|.
    pub rms_residual_rel: f64,
}

impl Eq1Fit {
    /// The model at time `t` (from the step).
    pub fn eval(&self, t: f64) -> f64 {
        let damp = (-t / self.tau_s).exp();
        let sines: f64 = self.amplitudes.iter().zip(&self.omegas_rad_s).map(|(a, w)| a * (w * t).sin()).sum();
        self.q_max * ((t / self.tau_s).tanh() + damp * sines)
    }
}

/// The fit with the requested sines (eq. 1) and the tanh-only fit, over the same samples.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RelaxationFit {
    /// Eq. (1) with the sines asked for (the same as `tanh_only` when none were).
    pub eq1: Eq1Fit,
    /// Eq. (1) with no sines.
    pub tanh_only: Eq1Fit,
    pub samples: usize,
    /// Time span of the samples (from the step), s.
    pub t_first_s: f64,
    pub t_last_s: f64,
    /// The last sample's value.
    pub q_last: f64,
}

/// Fits eq. (1) with `n_sines` damped sines to samples `(t_i, q_i)`, `t` from the step (the
/// flow at rest at `t = 0`), strictly increasing, any spacing.
pub fn fit(t: &[f64], q: &[f64], n_sines: usize) -> Result<RelaxationFit, RelaxationError> {
    if t.len() != q.len() {
        return Err(RelaxationError::Length(t.len(), q.len()));
    }
    // Twice the parameters of the model and at least 8: fewer leaves a fit that passes through
    // the noise.
    let needed = (2 * (2 + 2 * n_sines)).max(8);
    if t.len() < needed {
        return Err(RelaxationError::TooFewSamples { found: t.len(), needed, sines: n_sines });
    }
    for (i, (&ti, &qi)) in t.iter().zip(q).enumerate() {
        if !ti.is_finite() {
            return Err(RelaxationError::NonFinite { index: i, t: ti, what: "time", value: ti });
        }
        if !qi.is_finite() {
            return Err(RelaxationError::NonFinite { index: i, t: ti, what: "value", value: qi });
        }
        if i > 0 && ti <= t[i - 1] {
            return Err(RelaxationError::NotIncreasing { index: i, t: ti, previous: t[i - 1] });
        }
    }
    if t[0] < 0.0 {
        return Err(RelaxationError::NonFinite { index: 0, t: t[0], what: "time (before the step, t < 0)", value: t[0] });
    }
    let q_peak = q.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let scale = q.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if !(q_peak > 0.0) || q_peak - q[0] <= 1e-9 * scale {
        return Err(RelaxationError::NeverRises(format!(
            "first value {}, largest {q_peak}: eq. (1) needs a flow that rises from rest to a positive Q_max",
            q[0]
        )));
    }
    let problem = Problem::new(t, q);
    let tanh_only = problem.fit_tanh()?;
    let mut state = tanh_only.clone();
    for _ in 0..n_sines {
        state = problem.add_sine(&state)?;
    }
    Ok(RelaxationFit {
        eq1: problem.report(&state)?,
        tanh_only: problem.report(&tanh_only)?,
        samples: t.len(),
        t_first_s: t[0],
        t_last_s: t[t.len() - 1],
        q_last: q[q.len() - 1],
    })
}

/// Outer parameters of the fit.
#[derive(Debug, Clone)]
struct Outer {
    tau: f64,
    omegas: Vec<f64>,
    ssr: f64,
}

struct Problem<'a> {
    t: &'a [f64],
    q: DVector<f64>,
    span: f64,
    /// Grid step of the frequency scan, rad/s.
    dw: f64,
    w_min: f64,
    w_max: f64,
}

const GOLDEN_ITERATIONS: usize = 80;

impl<'a> Problem<'a> {
    fn new(t: &'a [f64], q: &[f64]) -> Self {
        let span = t[t.len() - 1];
        let mut gaps: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
        gaps.sort_by(f64::total_cmp);
        let median_dt = gaps[gaps.len() / 2];
        let w_min = std::f64::consts::PI / span;
        let w_max = (std::f64::consts::PI / median_dt).max(2.0 * w_min);
        Self { t, q: DVector::from_column_slice(q), span, dw: std::f64::consts::PI / (4.0 * span), w_min, w_max }
    }

    /// Linear coefficients (Q_max, Q_max a_i) and the sum of squared residuals.
    fn solve(&self, tau: f64, omegas: &[f64]) -> Result<(DVector<f64>, f64), RelaxationError> {
        let (n, m) = (self.t.len(), 1 + omegas.len());
        let a = DMatrix::from_fn(n, m, |i, j| {
            let t = self.t[i];
            if j == 0 { (t / tau).tanh() } else { (-t / tau).exp() * (omegas[j - 1] * t).sin() }
        });
        let svd = a.clone().svd(true, true);
        let smax = svd.singular_values.max();
        let coef = svd.solve(&self.q, 1e-12 * smax.max(f64::MIN_POSITIVE)).map_err(|e| RelaxationError::Solve(e.to_string()))?;
        let ssr = (&a * &coef - &self.q).norm_squared();
        Ok((coef, ssr))
    }

    fn ssr(&self, tau: f64, omegas: &[f64]) -> f64 {
        match self.solve(tau, omegas) {
            Ok((_, s)) if s.is_finite() => s,
            _ => f64::INFINITY,
        }
    }

    fn fit_tanh(&self) -> Result<Outer, RelaxationError> {
        let (lo, hi) = ((self.span * 1e-3).ln(), (self.span * 10.0).ln());
        let n = 161;
        let grid: Vec<f64> = (0..n).map(|i| lo + (hi - lo) * i as f64 / (n - 1) as f64).collect();
        let f = |x: f64| self.ssr(x.exp(), &[]);
        let (best, _) = grid.iter().map(|&x| (x, f(x))).fold((grid[0], f64::INFINITY), |b, c| if c.1 < b.1 { c } else { b });
        let step = (hi - lo) / (n - 1) as f64;
        let x = golden(&f, best - step, best + step);
        let tau = x.exp();
        Ok(Outer { tau, omegas: vec![], ssr: self.ssr(tau, &[]) })
    }

    fn add_sine(&self, base: &Outer) -> Result<Outer, RelaxationError> {
        let mut omegas = base.omegas.clone();
        omegas.push(0.0);
        let k = omegas.len() - 1;
        let trial = |w: f64, tau: f64, ws: &mut Vec<f64>| {
            ws[k] = w;
            self.ssr(tau, ws)
        };
        // The scan holds the other frequencies but not tau: a sine that damps more slowly than
        // the tanh-only tau allows is missed at that tau (it is found with its own).
        let (lo, hi) = ((self.span * 1e-3).ln(), (self.span * 10.0).ln());
        let taus: Vec<f64> = (0..25).map(|i| (lo + (hi - lo) * f64::from(i) / 24.0).exp()).chain([base.tau]).collect();
        let mut ws = omegas.clone();
        let (mut best_w, mut best_tau, mut best_s) = (self.w_min, base.tau, f64::INFINITY);
        let mut w = self.w_min;
        while w <= self.w_max {
            if !self.separated(w, &omegas[..k]) {
                w += self.dw;
                continue;
            }
            for &tau in &taus {
                let s = trial(w, tau, &mut ws);
                if s < best_s {
                    (best_w, best_tau, best_s) = (w, tau, s);
                }
            }
            w += self.dw;
        }
        let w = golden(&|w| trial(w, best_tau, &mut ws.clone()), (best_w - self.dw).max(0.5 * self.w_min), best_w + self.dw);
        omegas[k] = w;
        let mut state = Outer { tau: best_tau, ssr: self.ssr(best_tau, &omegas), omegas };
        self.descend(&mut state);
        Ok(state)
    }

    /// Whether `w` is at least the window's frequency resolution `2 pi / T` from each of
    /// `others`: two sines closer than that are not resolved by the samples, and the least
    /// squares then pairs them with huge opposite amplitudes (a beat standing in for a different
    /// envelope), which is not eq. (1)'s meaning.
    fn separated(&self, w: f64, others: &[f64]) -> bool {
        others.iter().all(|o| (w - o).abs() >= 2.0 * std::f64::consts::PI / self.span)
    }

    /// Coordinate descent on ln tau and each w_i.
    fn descend(&self, s: &mut Outer) {
        for _ in 0..200 {
            let before = s.ssr;
            let omegas = s.omegas.clone();
            let x = local_min(&|x: f64| self.ssr(x.exp(), &omegas), s.tau.ln(), 0.1);
            s.tau = x.exp();
            for i in 0..s.omegas.len() {
                let (tau, base) = (s.tau, s.omegas.clone());
                let w = local_min(
                    &|w: f64| {
                        let others: Vec<f64> = base.iter().enumerate().filter(|(j, _)| *j != i).map(|(_, w)| *w).collect();
                        if !self.separated(w, &others) || w < 0.5 * self.w_min || w > self.w_max {
                            return f64::INFINITY;
                        }
                        let mut ws = base.clone();
                        ws[i] = w;
                        self.ssr(tau, &ws)
                    },
                    s.omegas[i],
                    0.5 * self.dw,
                );
                s.omegas[i] = w;
            }
            s.ssr = self.ssr(s.tau, &s.omegas);
            if (before - s.ssr).abs() <= 1e-13 * before.max(f64::MIN_POSITIVE) {
                break;
            }
        }
    }

    fn report(&self, s: &Outer) -> Result<Eq1Fit, RelaxationError> {
        let (coef, ssr) = self.solve(s.tau, &s.omegas)?;
        let q_max = coef[0];
        let amplitudes: Vec<f64> = (1..coef.len()).map(|j| coef[j] / q_max).collect();
        Ok(Eq1Fit {
            tau_s: s.tau,
            q_max,
            amplitudes,
            frequencies_hz: s.omegas.iter().map(|w| w / (2.0 * std::f64::consts::PI)).collect(),
            omegas_rad_s: s.omegas.clone(),
            rms_residual_rel: (ssr / self.t.len() as f64).sqrt() / q_max.abs(),
        })
    }
}

/// Golden-section minimum of `f` on `[a, b]`.
fn golden(f: &dyn Fn(f64) -> f64, mut a: f64, mut b: f64) -> f64 {
    let r = 0.5 * (5f64.sqrt() - 1.0);
    let mut c = b - r * (b - a);
    let mut d = a + r * (b - a);
    let (mut fc, mut fd) = (f(c), f(d));
    for _ in 0..GOLDEN_ITERATIONS {
        if fc < fd {
            b = d;
            (d, fd) = (c, fc);
            c = b - r * (b - a);
            fc = f(c);
        } else {
            a = c;
            (c, fc) = (d, fd);
            d = a + r * (b - a);
            fd = f(d);
        }
    }
    0.5 * (a + b)
}

/// Minimum of `f` near `x0`: golden section in `[x0 - h, x0 + h]`, the bracket moved (up to 40
/// times) while the minimum lands on its edge.
fn local_min(f: &dyn Fn(f64) -> f64, x0: f64, h: f64) -> f64 {
    let mut x = x0;
    for _ in 0..40 {
        let next = golden(f, x - h, x + h);
        let edge = (next - x).abs() > 0.98 * h;
        x = if f(next) <= f(x) { next } else { x };
        if !edge {
            break;
        }
    }
    x
}

/// Reads `(time_s, column)` from a series CSV (`series.csv` of `dpisim run`), keeps the rows with
/// `from_s <= time_s <= to_s` and returns their times from `from_s` (the step) and values.
pub fn read_series(path: &Path, column: &str, from_s: f64, to_s: f64) -> Result<(Vec<f64>, Vec<f64>), RelaxationError> {
    let read = |message: String| RelaxationError::Read { path: path.to_path_buf(), message };
    let mut reader = csv::ReaderBuilder::new().trim(csv::Trim::All).from_path(path).map_err(|e| read(e.to_string()))?;
    let header = reader.headers().map_err(|e| read(format!("line 1 (header): {e}")))?.clone();
    let find = |name: &str| {
        header.iter().position(|h| h == name).ok_or_else(|| {
            read(format!("line 1 (header): no column '{name}' (columns: {})", header.iter().collect::<Vec<_>>().join(", ")))
        })
    };
    let (ti, qi) = (find("time_s")?, find(column)?);
    let (mut t, mut q) = (vec![], vec![]);
    for record in reader.records() {
        let record = record.map_err(|e| read(e.to_string()))?;
        let line = record.position().map_or(0, |p| p.line());
        let value = |index: usize, name: &str| -> Result<f64, RelaxationError> {
            let err = |message: String| RelaxationError::Value { path: path.to_path_buf(), line, column: name.to_string(), message };
            let text = record.get(index).ok_or_else(|| err("missing field".into()))?;
            let v: f64 = text.parse().map_err(|_| err(format!("'{text}' is not a number")))?;
            if v.is_finite() { Ok(v) } else { Err(err(format!("'{text}' is not finite"))) }
        };
        let time = value(ti, "time_s")?;
        if time < from_s || time > to_s {
            continue;
        }
        t.push(time - from_s);
        q.push(value(qi, column)?);
    }
    if t.is_empty() {
        return Err(read(format!("no rows with {from_s} <= time_s <= {to_s}")));
    }
    Ok((t, q))
}

/// One run in the figure: its label, samples and fit.
pub struct PlotRun<'a> {
    pub label: String,
    pub t: &'a [f64],
    pub q: &'a [f64],
    pub fit: &'a RelaxationFit,
}

/// Writes a 1400 x 900 PNG of Q(t) (markers) for each run with its eq. (1) fit (solid) and the
/// tanh-only fit (dashed), time in ms; `unit` labels the value axis.
pub fn write_plot_png(runs: &[PlotRun<'_>], unit: &str, path: &Path) -> Result<(), RelaxationError> {
    use plotters::prelude::*;
    let plot_err = |e: &dyn std::fmt::Display| RelaxationError::Plot { path: path.to_path_buf(), message: e.to_string() };
    if runs.is_empty() {
        return Err(plot_err(&"no runs to plot"));
    }
    crate::io::plot::ensure_fonts();
    let t_end = runs.iter().map(|r| r.fit.t_last_s).fold(0.0, f64::max) * 1e3;
    let mut y_lo = 0.0f64;
    let mut y_hi = 0.0f64;
    for r in runs {
        for &v in r.q {
            (y_lo, y_hi) = (y_lo.min(v), y_hi.max(v));
        }
    }
    let pad = 0.06 * (y_hi - y_lo).max(1e-9);
    let root = BitMapBackend::new(path, (1400, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption("Flow rate after a sudden constant pressure drop, with eq. (1) fits", ("sans-serif", 26))
        .margin(20)
        .x_label_area_size(55)
        .y_label_area_size(80)
        .build_cartesian_2d(0.0..t_end, (y_lo - pad)..(y_hi + pad))
        .map_err(|e| plot_err(&e))?;
    chart
        .configure_mesh()
        .x_desc("time after the step (ms)")
        .y_desc(format!("flow rate ({unit})"))
        .label_style(("sans-serif", 18))
        .axis_desc_style(("sans-serif", 20))
        .draw()
        .map_err(|e| plot_err(&e))?;
    let colours = [RGBColor(200, 30, 30), RGBColor(20, 90, 200), RGBColor(0, 140, 0), RGBColor(150, 60, 170), RGBColor(200, 120, 0)];
    for (k, r) in runs.iter().enumerate() {
        let c = colours[k % colours.len()];
        chart
            .draw_series(r.t.iter().zip(r.q).map(|(&t, &v)| Circle::new((t * 1e3, v), 3, c.filled())))
            .map_err(|e| plot_err(&e))?
            .label(format!("{}: run", r.label))
            .legend(move |(x, y)| Circle::new((x + 12, y), 4, c.filled()));
        let n = 600;
        let curve = |f: &Eq1Fit| -> Vec<(f64, f64)> {
            (0..=n).map(|i| r.fit.t_last_s * i as f64 / n as f64).map(|t| (t * 1e3, f.eval(t))).collect()
        };
        let e = &r.fit.eq1;
        chart
            .draw_series(LineSeries::new(curve(e), c.stroke_width(2)))
            .map_err(|e| plot_err(&e))?
            .label(format!(
                "{}: eq. (1), tau* = {:.3} ms, Q_max = {:.2}, {} sine(s)",
                r.label,
                e.tau_s * 1e3,
                e.q_max,
                e.omegas_rad_s.len()
            ))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 25, y)], c.stroke_width(2)));
        let h = &r.fit.tanh_only;
        chart
            .draw_series(DashedLineSeries::new(curve(h), 8, 5, c.mix(0.7).stroke_width(2)))
            .map_err(|e| plot_err(&e))?
            .label(format!("{}: tanh only, tau* = {:.3} ms", r.label, h.tau_s * 1e3))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 25, y)], c.mix(0.7).stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .label_font(("sans-serif", 16))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| plot_err(&e))?;
    root.present().map_err(|e| plot_err(&e))?;
    Ok(())
}
