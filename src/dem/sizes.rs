//! Poly-disperse size sampling with a seeded generator.
//!
//! - Log-normal by number truncated to `[d_min, d_max]` (default): number density
//!   `∝ exp(-(ln d - ln d_g)² / (2 ln² σ_g)) / d` between the bounds, zero outside, with `d_g` the
//!   median and `σ_g` the geometric standard deviation of the untruncated parent. Sampled by
//!   rejection from a proposal uniform in `ln d` over the bounds, accepted with probability
//!   `exp(-((y - ln d_g)² - (y* - ln d_g)²) / (2 ln² σ_g))`, `y*` the point of the bounds nearest
//!   `ln d_g` (one or more pairs of uniforms per diameter; exact, no special functions).
//!   The paper's carriers (§2.2.2 and Appendix A: 10 mg are "~800 poly-disperse particles" in
//!   212–355 um with a mean diameter "around 240 um") take `d_g` = 165 um, `σ_g` = 1.3: number
//!   mean 244.3 um, `⟨d³⟩^{1/3}` = 247.7 um, so 10 mg at 1525 kg/m³ are 824 particles on average
//!   (moments by quadrature). The two numbers of the paper cannot both hold exactly for a
//!   unimodal dose in 212–355 um: a number mean of 240 um gives at least ~870 particles for any
//!   truncated log-normal (the most spread one, nearly a truncated power law), and 800 particles
//!   need a mean of ~246 um; these parameters split the difference (mean +1.8 %, count +3 %).
//!   Uniform by number on the same bounds has a mean of 283.5 um and gives ~530 particles.
//! - Uniform in diameter by number: `d = d_min + u (d_max - d_min)`.
//! - Uniform in diameter by mass (equal mass in equal diameter bins): the number density is then
//!   `∝ d^-3`, sampled by inverting its CDF, `d = (d_min^-2 - u (d_min^-2 - d_max^-2))^{-1/2}`.
//!
//! The generator is SplitMix64 (Steele, Lea & Flood 2014), written here rather than taken from
//! `rand`: a case file's seed must give the same dose (and so the same cached bed) across crate
//! versions, and `rand` does not promise a stable `StdRng` stream across releases.

use serde::{Deserialize, Serialize};

/// SplitMix64: tiny, fast, passes BigCrush; its stream is fixed by its definition.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1) with 53 random bits.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

/// How the diameters are spread between the bounds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum SizeWeighting {
    /// Log-normal by number, truncated to the bounds (module docs): `median_diameter_m` and
    /// `geometric_std` (σ_g > 1) of the untruncated parent.
    LogNormalByNumber {
        median_diameter_m: f64,
        geometric_std: f64,
    },
    /// Uniform in diameter by number of particles.
    ByNumber,
    /// Uniform in diameter by mass.
    ByMass,
}

impl SizeWeighting {
    /// The paper's carriers: `d_g` = 165 um, `σ_g` = 1.3 (module docs).
    pub const PAPER_LOG_NORMAL: Self = Self::LogNormalByNumber {
        median_diameter_m: 165e-6,
        geometric_std: 1.3,
    };
}

impl Default for SizeWeighting {
    fn default() -> Self {
        Self::PAPER_LOG_NORMAL
    }
}

/// Diameter distribution between bounds (m).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SizeDistribution {
    pub min_diameter_m: f64,
    pub max_diameter_m: f64,
    pub weighting: SizeWeighting,
}

impl Default for SizeDistribution {
    /// The paper's carriers: 212–355 um, log-normal by number with `d_g` = 165 um, `σ_g` = 1.3
    /// (module docs: number mean 244.3 um, 824 particles in 10 mg).
    fn default() -> Self {
        Self {
            min_diameter_m: 212e-6,
            max_diameter_m: 355e-6,
            weighting: SizeWeighting::default(),
        }
    }
}

impl SizeDistribution {
    /// Uniform by number between the bounds (m).
    pub fn uniform_by_number(min_diameter_m: f64, max_diameter_m: f64) -> Self {
        Self {
            min_diameter_m,
            max_diameter_m,
            weighting: SizeWeighting::ByNumber,
        }
    }

    /// One diameter (m).
    pub fn sample(&self, rng: &mut SplitMix64) -> f64 {
        let (a, b) = (self.min_diameter_m, self.max_diameter_m);
        match self.weighting {
            SizeWeighting::ByNumber => a + rng.next_f64() * (b - a),
            SizeWeighting::ByMass => {
                let (ia, ib) = (a.powi(-2), b.powi(-2));
                (ia - rng.next_f64() * (ia - ib)).powf(-0.5).clamp(a, b)
            }
            SizeWeighting::LogNormalByNumber {
                median_diameter_m,
                geometric_std,
            } => {
                if a >= b {
                    return a;
                }
                let (ya, yb, mu) = (a.ln(), b.ln(), median_diameter_m.ln());
                let two_var = 2.0 * geometric_std.ln().powi(2);
                let nearest = mu.clamp(ya, yb);
                if !(two_var > 0.0) {
                    // σ_g = 1: all at the median (within the bounds).
                    return nearest.exp().clamp(a, b);
                }
                loop {
                    let y = ya + rng.next_f64() * (yb - ya);
                    let accept = (((nearest - mu).powi(2) - (y - mu).powi(2)) / two_var).exp();
                    if rng.next_f64() < accept {
                        return y.exp().clamp(a, b);
                    }
                }
            }
        }
    }

    /// Diameters until their total mass at `density_kg_m3` first reaches `total_mass_kg`.
    pub fn sample_mass(
        &self,
        rng: &mut SplitMix64,
        density_kg_m3: f64,
        total_mass_kg: f64,
    ) -> Vec<f64> {
        let mut out = Vec::new();
        let mut mass = 0.0;
        while mass < total_mass_kg {
            let d = self.sample(rng);
            mass += density_kg_m3 * std::f64::consts::PI / 6.0 * d.powi(3);
            out.push(d);
        }
        out
    }
}
