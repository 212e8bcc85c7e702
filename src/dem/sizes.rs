//! Poly-disperse size sampling with a seeded generator.
//!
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
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub enum SizeWeighting {
    /// Uniform in diameter by number of particles.
    #[default]
    ByNumber,
    /// Uniform in diameter by mass.
    ByMass,
}

/// Diameter distribution between bounds (m).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SizeDistribution {
    pub min_diameter_m: f64,
    pub max_diameter_m: f64,
    pub weighting: SizeWeighting,
}

impl Default for SizeDistribution {
    /// The paper's carriers: 212–355 um, uniform by number.
    fn default() -> Self {
        Self {
            min_diameter_m: 212e-6,
            max_diameter_m: 355e-6,
            weighting: SizeWeighting::ByNumber,
        }
    }
}

impl SizeDistribution {
    /// One diameter (m).
    pub fn sample(&self, rng: &mut SplitMix64) -> f64 {
        let (a, b) = (self.min_diameter_m, self.max_diameter_m);
        let u = rng.next_f64();
        match self.weighting {
            SizeWeighting::ByNumber => a + u * (b - a),
            SizeWeighting::ByMass => {
                let (ia, ib) = (a.powi(-2), b.powi(-2));
                (ia - u * (ia - ib)).powf(-0.5).clamp(a, b)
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
