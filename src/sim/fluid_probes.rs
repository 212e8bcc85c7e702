//! Probe points of the fluid-only scene: the velocity at fixed points after every fluid step
//! (`probes.csv`) and its one-sided amplitude spectrum at the end of the run
//! (`probe_spectra.csv`, the dominant frequency of the speed in summary.json).
//!
//! ## The velocity at a probe
//! Trilinear per component from the MAC faces: `u_x` from the 8 x-faces around the point (x-faces
//! sit at `x = x0 + i h`, `y = y0 + (j + 1/2) h`, `z = z0 + (k + 1/2) h`), likewise `u_y`, `u_z`;
//! within half a cell of the box the value is held constant across that half cell. Why not the
//! containing cell's centre velocity: that is piecewise constant, so a probe would read the same
//! value anywhere in its cell and the series would jump if the point moved by a cell; the
//! trilinear value is second-order accurate at the point and continuous in it. At a cell centre
//! it is the cell-centre velocity of the sections and of `max_velocity_m_s` (the mean of the two
//! faces along each axis), exactly. Faces in a wall hold the wall's velocity (zero), so near a
//! wall the value falls towards the no-slip condition over the last cell.
//!
//! ## The spectrum
//! The fluid step is adaptive, so the samples are first resampled linearly onto a uniform grid
//! `t_0 + n dt`, `dt` the median step, `n = 0 .. N - 1` with `N = floor((t_last - t_0) / dt) + 1`;
//! then the least-squares line is removed (the mean and a linear drift, such as the start-up
//! of a run, which would otherwise fill the lowest bins), the periodic Hann window
//! `w_n = (1 - cos(2 pi n / N)) / 2` applied and the FFT taken (`rustfft`). Amplitude at
//! `f_k = k / (N dt)`, `k = 0 .. N/2`: `A_k = 2 |X_k| / sum(w)` (`|X_k| / sum(w)` at `k = 0`
//! and at `k = N/2`), i.e. the window's coherent gain `sum(w) / N = 1/2` is divided out, so a
//! sine `A sin(2 pi f t)` with `f` on a bin gives a peak of exactly `A`; between two bins the
//! Hann window reads up to 15 % low (scalloping, -1.42 dB) and the peak may fall on either
//! neighbour. Linear resampling attenuates a component by about `(2 pi f dt)^2 / 12` (0.2 % at
//! 40 samples a period).
//! The dominant frequency is the largest amplitude of the speed over `k >= 1`; its inverse is
//! the shortest characteristic time (the paper's 0.6 ms, 5-20 kHz band, needs `dt` well below
//! 25 us and a run much longer than 1 / f).

use rustfft::FftPlanner;
use rustfft::num_complex::Complex;

use crate::Vec3;
use crate::fluid::{FluidDomain, FluidState};
use crate::io::{OutputDir, OutputError, SeriesWriter};

/// The velocity at `p` (m), trilinear per component from the MAC faces (module doc).
pub fn velocity_at(domain: &FluidDomain, state: &FluidState, p: &Vec3) -> Vec3 {
    let h = domain.cell_size_m;
    let mut u = Vec3::zeros();
    for a in 0..3 {
        let dims = domain.face_dims(a);
        let values = state.velocity(a);
        let mut lo = [0usize; 3];
        let mut hi = [0usize; 3];
        let mut frac = [0.0f64; 3];
        for d in 0..3 {
            // Faces of component `a` lie on whole cells along `a`, at cell centres across it.
            let offset = if d == a { 0.0 } else { 0.5 };
            let s = (p[d] - domain.origin_m[d]) / h - offset;
            let last = dims[d] - 1;
            let base = s.floor().clamp(0.0, last.saturating_sub(1) as f64);
            lo[d] = base as usize;
            hi[d] = (lo[d] + 1).min(last);
            frac[d] = if last == 0 { 0.0 } else { (s - base).clamp(0.0, 1.0) };
        }
        let mut v = 0.0;
        for corner in 0..8 {
            let mut idx = [0usize; 3];
            let mut w = 1.0;
            for d in 0..3 {
                let up = (corner >> d) & 1 == 1;
                idx[d] = if up { hi[d] } else { lo[d] };
                w *= if up { frac[d] } else { 1.0 - frac[d] };
            }
            if w != 0.0 {
                v += w * values[idx[0] + dims[0] * (idx[1] + dims[1] * idx[2])];
            }
        }
        u[a] = v;
    }
    u
}

/// A one-sided amplitude spectrum on `frequency_hz[k] = k / (N dt_s)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Spectrum {
    /// The uniform step the samples were resampled at (the median step), s.
    pub dt_s: f64,
    /// Number of uniform samples `N`.
    pub samples: usize,
    pub frequency_hz: Vec<f64>,
    /// Amplitude in the unit of the signal: a sine of amplitude A on a bin peaks at A.
    pub amplitude: Vec<f64>,
}

impl Spectrum {
    /// The largest amplitude over `k >= 1` as (frequency Hz, amplitude); `None` when there is no
    /// bin above 0 Hz or every amplitude is 0.
    pub fn dominant(&self) -> Option<(f64, f64)> {
        let (k, a) = self.amplitude.iter().enumerate().skip(1).fold((0, 0.0), |best, (k, &a)| if a > best.1 { (k, a) } else { best });
        (k > 0).then(|| (self.frequency_hz[k], a))
    }
}

/// The median of the steps between `times_s` (strictly increasing).
fn median_step(times_s: &[f64]) -> f64 {
    let mut steps: Vec<f64> = times_s.windows(2).map(|w| w[1] - w[0]).collect();
    steps.sort_by(f64::total_cmp);
    let m = steps.len() / 2;
    if steps.len() % 2 == 1 { steps[m] } else { 0.5 * (steps[m - 1] + steps[m]) }
}

/// The one-sided amplitude spectrum of `values` sampled at the strictly increasing `times_s`
/// (module doc: linear resampling at the median step, linear trend removed, Hann window,
/// coherent gain divided out). `None` with fewer than 4 samples or times that do not increase.
pub fn amplitude_spectrum(times_s: &[f64], values: &[f64]) -> Option<Spectrum> {
    let n_in = times_s.len().min(values.len());
    if n_in < 4 || times_s[..n_in].windows(2).any(|w| !(w[1] > w[0])) {
        return None;
    }
    let (times_s, values) = (&times_s[..n_in], &values[..n_in]);
    let dt = median_step(times_s);
    let t0 = times_s[0];
    let n = ((times_s[n_in - 1] - t0) / dt * (1.0 + 1e-12)).floor() as usize + 1;
    // Linear resampling: one pass, `seg` the sample interval holding t.
    let mut uniform = Vec::with_capacity(n);
    let mut seg = 0;
    for i in 0..n {
        let t = (t0 + i as f64 * dt).min(times_s[n_in - 1]);
        while seg + 2 < n_in && times_s[seg + 1] < t {
            seg += 1;
        }
        let f = ((t - times_s[seg]) / (times_s[seg + 1] - times_s[seg])).clamp(0.0, 1.0);
        uniform.push(values[seg] + f * (values[seg + 1] - values[seg]));
    }
    // The least-squares line a + b (i - centre) over the uniform samples.
    let centre = 0.5 * (n - 1) as f64;
    let mean = uniform.iter().sum::<f64>() / n as f64;
    let sxx: f64 = (0..n).map(|i| (i as f64 - centre).powi(2)).sum();
    let slope = if sxx > 0.0 { uniform.iter().enumerate().map(|(i, v)| (i as f64 - centre) * v).sum::<f64>() / sxx } else { 0.0 };
    let window: Vec<f64> = (0..n).map(|i| 0.5 * (1.0 - (2.0 * std::f64::consts::PI * i as f64 / n as f64).cos())).collect();
    let window_sum: f64 = window.iter().sum();
    let mut buffer: Vec<Complex<f64>> = uniform.iter().zip(&window).enumerate().map(|(i, (v, w))| Complex::new((v - mean - slope * (i as f64 - centre)) * w, 0.0)).collect();
    FftPlanner::<f64>::new().plan_fft_forward(n).process(&mut buffer);
    let bins = n / 2 + 1;
    let frequency_hz = (0..bins).map(|k| k as f64 / (n as f64 * dt)).collect();
    let amplitude = (0..bins)
        .map(|k| {
            let one_sided = if k == 0 || (n % 2 == 0 && k == n / 2) { 1.0 } else { 2.0 };
            one_sided * buffer[k].norm() / window_sum
        })
        .collect();
    Some(Spectrum { dt_s: dt, samples: n, frequency_hz, amplitude })
}

/// The dominant frequency of one probe's speed, for summary.json.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProbeDominant {
    pub frequency_hz: f64,
    pub amplitude_m_s: f64,
}

/// The samples of a probe set in a checkpoint (`sim::checkpoint`): the times, the velocities
/// (sample-major, as in [`ProbeSet`]) and how many of them probes.csv holds.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub(crate) struct ProbeSamples {
    probes: usize,
    times_s: Vec<f64>,
    velocities_m_s: Vec<[f64; 3]>,
    written: usize,
}

/// The probes of a fluid scene and their samples.
#[derive(Default)]
pub struct ProbeSet {
    positions_m: Vec<Vec3>,
    /// Time of each sample (one per fluid step), s.
    pub times_s: Vec<f64>,
    /// The velocities, sample-major: sample `s`, probe `p` at `s * n_probes + p`, m/s.
    pub velocities_m_s: Vec<Vec3>,
    /// `probes.csv`, opened at the first flush; the samples already written.
    writer: Option<SeriesWriter>,
    written: usize,
    /// A resumed run: the first flush keeps the file's first `written` rows and appends.
    resumed: bool,
    /// Set by [`ProbeSet::finish`]: the dominant frequency of each probe's speed.
    pub dominant: Vec<Option<ProbeDominant>>,
    /// The uniform step and sample count of the spectra (set by `finish`).
    pub spectrum_grid: Option<(f64, usize)>,
}

/// The four per-probe quantities of both files.
const QUANTITIES: [&str; 4] = ["u_x", "u_y", "u_z", "speed"];

impl ProbeSet {
    /// Probes at `positions_mm` (case file, mm).
    pub fn new(positions_mm: &[[f64; 3]]) -> ProbeSet {
        let positions_m = positions_mm.iter().map(|p| Vec3::new(p[0], p[1], p[2]) * 1e-3).collect();
        ProbeSet { positions_m, ..Default::default() }
    }

    pub fn is_empty(&self) -> bool {
        self.positions_m.is_empty()
    }

    /// Records one sample of every probe (after a fluid step).
    pub fn record(&mut self, domain: &FluidDomain, state: &FluidState) {
        if self.is_empty() {
            return;
        }
        self.times_s.push(state.time_s);
        for p in &self.positions_m {
            self.velocities_m_s.push(velocity_at(domain, state, p));
        }
    }

    /// The samples so far, for a checkpoint.
    pub(crate) fn samples(&self) -> ProbeSamples {
        ProbeSamples {
            probes: self.positions_m.len(),
            times_s: self.times_s.clone(),
            velocities_m_s: self.velocities_m_s.iter().map(|u| [u.x, u.y, u.z]).collect(),
            written: self.written,
        }
    }

    /// Takes up the samples of a checkpoint; probes.csv is then continued after its first
    /// `written` rows at the next flush.
    pub(crate) fn restore(&mut self, s: ProbeSamples) -> Result<(), String> {
        let n = self.positions_m.len();
        if s.probes != n || s.velocities_m_s.len() != s.times_s.len() * n || s.written > s.times_s.len() {
            return Err(format!(
                "it holds {} samples of {} probes ({} velocities), this case has {n} probes",
                s.times_s.len(),
                s.probes,
                s.velocities_m_s.len()
            ));
        }
        self.times_s = s.times_s;
        self.velocities_m_s = s.velocities_m_s.iter().map(|u| Vec3::new(u[0], u[1], u[2])).collect();
        self.written = s.written;
        self.writer = None;
        self.resumed = true;
        Ok(())
    }

    fn columns(&self, first: &str, suffix: &str) -> Vec<String> {
        let mut c = vec![first.to_string()];
        for i in 0..self.positions_m.len() {
            c.extend(QUANTITIES.iter().map(|q| format!("probe{i}_{q}{suffix}")));
        }
        c
    }

    /// Appends the samples not yet written to `probes.csv` (created at the first call), each row
    /// flushed. Nothing without probes.
    pub fn flush(&mut self, out: &OutputDir) -> Result<(), OutputError> {
        if self.is_empty() {
            return Ok(());
        }
        if self.writer.is_none() {
            let columns = self.columns("time_s", "_m_s");
            let names: Vec<&str> = columns.iter().map(String::as_str).collect();
            let path = out.file("probes.csv");
            self.writer = Some(if self.resumed {
                SeriesWriter::resume(&path, &names, self.written)?
            } else {
                SeriesWriter::create(&path, &names)?
            });
        }
        let n = self.positions_m.len();
        let writer = self.writer.as_mut().expect("opened above");
        for s in self.written..self.times_s.len() {
            let mut row = vec![self.times_s[s]];
            for u in &self.velocities_m_s[s * n..(s + 1) * n] {
                row.extend([u.x, u.y, u.z, u.norm()]);
            }
            writer.write_row(&row)?;
        }
        self.written = self.times_s.len();
        Ok(())
    }

    /// The end of a run (also a stopped or failed one): the remaining rows of `probes.csv`, then
    /// `probe_spectra.csv` of what was recorded (the header alone with fewer than 4 samples),
    /// and the dominant frequency of each probe's speed.
    pub fn finish(&mut self, out: &OutputDir) -> Result<(), OutputError> {
        if self.is_empty() {
            return Ok(());
        }
        self.flush(out)?;
        let n = self.positions_m.len();
        let columns = self.columns("frequency_hz", "_amplitude_m_s");
        let names: Vec<&str> = columns.iter().map(String::as_str).collect();
        let mut writer = SeriesWriter::create(&out.file("probe_spectra.csv"), &names)?;
        let mut spectra = Vec::with_capacity(4 * n);
        for p in 0..n {
            let series = |f: fn(&Vec3) -> f64| -> Vec<f64> { self.velocities_m_s.iter().skip(p).step_by(n).map(f).collect() };
            let parts: [fn(&Vec3) -> f64; 4] = [|u| u.x, |u| u.y, |u| u.z, |u| u.norm()];
            for f in parts {
                spectra.push(amplitude_spectrum(&self.times_s, &series(f)));
            }
        }
        self.dominant = (0..n)
            .map(|p| {
                let speed = spectra[4 * p + 3].as_ref()?;
                speed.dominant().map(|(frequency_hz, amplitude_m_s)| ProbeDominant { frequency_hz, amplitude_m_s })
            })
            .collect();
        if let Some(Some(first)) = spectra.first() {
            self.spectrum_grid = Some((first.dt_s, first.samples));
            for k in 0..first.frequency_hz.len() {
                let mut row = vec![first.frequency_hz[k]];
                row.extend(spectra.iter().map(|s| s.as_ref().map_or(0.0, |s| s.amplitude[k])));
                writer.write_row(&row)?;
            }
        }
        Ok(())
    }

    /// The summary.json keys: `probes` (position, dominant frequency and amplitude of the speed,
    /// its inverse as the shortest characteristic time) and the spectrum grid.
    pub fn fill_summary(&self, s: &mut crate::io::Summary) {
        if self.is_empty() {
            return;
        }
        let probes: Vec<_> = self
            .positions_m
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let d = self.dominant.get(i).copied().flatten();
                serde_json::json!({
                    "name": format!("probe{i}"),
                    "position_mm": [p.x * 1e3, p.y * 1e3, p.z * 1e3],
                    "dominant_frequency_hz": d.map(|d| d.frequency_hz),
                    "dominant_speed_amplitude_m_s": d.map(|d| d.amplitude_m_s),
                    "shortest_characteristic_time_s": d.map(|d| 1.0 / d.frequency_hz),
                })
            })
            .collect();
        s.set("probes", probes);
        s.set("probe_samples", self.times_s.len() as u64);
        if let Some((dt, n)) = self.spectrum_grid {
            s.set("probe_spectrum_dt_s", dt);
            s.set("probe_spectrum_resolution_hz", 1.0 / (n as f64 * dt));
        }
    }
}
