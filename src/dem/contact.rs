//! Contact laws of soft spheres, composed per mechanism (LIGGGHTS `pair_style gran model hertz
//! tangential history rolling_friction cdt cohesion sjkr`).
//!
//! Notation for a contact between sphere i and sphere j (or a wall, taken as j with infinite mass
//! and radius): overlap `δ = r_i + r_j - |x_i - x_j|`, unit normal `n` from j towards i,
//! effective radius `R* = r_i r_j / (r_i + r_j)` (`R* = r_i` on a wall), effective mass
//! `m* = m_i m_j / (m_i + m_j)` (`m* = m_i` on a wall),
//! `1/E* = (1-ν_i²)/E_i + (1-ν_j²)/E_j`, `1/G* = 2(2-ν_i)(1+ν_i)/E_i + 2(2-ν_j)(1+ν_j)/E_j`.
//!
//! ## Normal force
//! - Hertz: `F_el = 4/3 E* sqrt(R*) δ^{3/2}` (Di Renzo & Di Maio 2004, eq. 3).
//! - Hooke (for tests): `F_el = k_n δ` with the LIGGGHTS choice
//!   `k_n = 16/15 sqrt(R*) E* (15 m* V² / (16 sqrt(R*) E*))^{1/5}`, `V` a characteristic speed,
//!   so that a linear contact at speed `V` has the Hertz maximum overlap.
//!
//! ## Damping from the restitution coefficient (Tsuji et al. 1992 scaling)
//! `S_n = 2 E* sqrt(R* δ)`, `S_t = 8 G* sqrt(R* δ)`, `γ_n = 2 sqrt(5/6) b sqrt(S_n m*)`,
//! `γ_t = 2 sqrt(5/6) b sqrt(S_t m*)`, `F_n = F_el - γ_n v_n` with `v_n = (v_i - v_j)·n`
//! (negative while approaching), `b ≥ 0` a dimensionless damping factor. In units
//! `δ_0 = (m* v²/k)^{2/5}`, `t_0 = δ_0/v`, `k = 4/3 E* sqrt(R*)` the impact is
//! `x'' = -x^{3/2} - sqrt(5) b x^{1/4} x'`, `x(0) = 0`, `x'(0) = 1`: this damping `∝ δ^{1/4}`
//! makes the realised restitution a function of `b` alone, independent of the impact speed, the
//! sizes and the materials. Which `b` gives the input `e` depends on what happens near
//! separation, where the damper outweighs the spring and `F_n` turns attractive:
//!
//! - [`NormalAttraction::Allowed`]: `F_n` may pull. Then `b = -β`, `β = ln e / sqrt(ln² e + π²)`
//!   (the LIGGGHTS/EDEM form) realises `e` to ~1e-6 (the ODE integrated in the tests).
//! - [`NormalAttraction::ClippedAtZero`] (default): `F_n = max(F_n, 0)`, as LIGGGHTS' `hertz`
//!   with `limitForce on`. With `b = -β` the realised restitution is higher than the input
//!   (less work is done by the damper once it stops pulling): 0.253 / 0.550 / 0.902 for
//!   e = 0.1 / 0.5 / 0.9 (Thornton, Cummins & Cleary, Powder Technol. 233 (2013) 30, discuss
//!   this for the Tsuji model; Schwager & Pöschel, Phys. Rev. E 78 (2008) 051304, show that the
//!   attraction is an artefact of the viscoelastic force). [`DampingModel::FromRestitution`]
//!   (default) therefore takes for a clipped contact the `b` whose *clipped* ODE realises `e`:
//!   [`clipped_hertz_damping_factor`] solves `e_clipped(b) = e` once per material pair when the
//!   [`MaterialTable`] is built, integrating the ODE by RK4 (a series start `x ≈ t -
//!   16/45 sqrt(5) b t^{9/4}` and steps `min(5e-4, t/10)` over the `x^{1/4}` singularity; error ~1e-8,
//!   ~0.1 ms per impact) inside a safeguarded regula falsi (Illinois) on `ln e`, a few ms per
//!   distinct `e`; no table, no interpolation error. `b` = 0.2553 at e = 0.5 (`-β` = 0.2155),
//!   1.243 at e = 0.1 (`-β` = 0.591), 1.945 at e = 0.05.
//!   The tangential damper `γ_t` takes the same `b` (LIGGGHTS ties it to the normal one the
//!   same way). [`DampingModel::LiggghtsBeta`] keeps `b = -β` whatever the clipping, which is
//!   what LIGGGHTS does with `limitForce on` (the peer scenes of `cases/peers/liggghts`).
//!
//! Why the clipped force with corrected damping is the default. The paper ran LIGGGHTS'
//! `gran model hertz` and names no `limitForce`, i.e. its default `off`: the damper pulls, and
//! the paper's `e` is realised exactly, but by a force no dry contact exerts. The paper models no attraction (no
//! cohesion, §2.2.2), so a contact here never pulls, and the damping is chosen so that the
//! rebound is still the `e` the user wrote. Both give the same rebound speed; they differ only in
//! the force history of the last part of the unloading (the clipped contact separates earlier,
//! at `F_n = 0` with `δ > 0`). Wherever spheres part slowly after a long contact (a bed
//! lifted by the flow, a carrier leaving a wall), the unclipped damper pulls with up to
//! `γ_n |v_n|`: an adhesion the model does not mean to have.
//!
//! For Hooke `γ_n = sqrt(4 m* k_n / (1 + (π / ln e)²))`, `γ_t = γ_n`, which is exact for a
//! linear oscillator with the attraction allowed; it is not corrected for clipping (Hooke is for
//! tests; with the force clipped its realised restitution is higher than the input).
//!
//! ## Tangential force: Mindlin spring with history and Coulomb limit
//! The tangential displacement `s` is accumulated over the contact, `s += v_t dt`, with `v_t` the
//! tangential relative velocity of the contact points, and rotated into the current tangent plane
//! each step (keeping its length). Spring force `-k_t s` with `k_t = S_t = 8 G* sqrt(R* δ)`. If it
//! exceeds `μ_s |F_n|` the contact slides: the force is `μ_s |F_n|` along the spring and the
//! spring is shortened to match, `s = -F_t / k_t`, no damping (LIGGGHTS `tangential history`).
//! Otherwise `F_t = -k_t s - γ_t v_t`, and if that total exceeds `μ_s |F_n|` it is scaled down to
//! it with the spring left as is. LIGGGHTS omits this last cap, which lets the damper exceed the
//! Coulomb limit at the start of a fast oblique impact (+8 % tangential impulse in the
//! gross-sliding test). Folding the damper into the shortened spring instead (`s = -(F_t + γ_t
//! v_t)/k_t`, LAMMPS `pair granular`) goes wrong with a stiffness that grows with δ: the stored
//! `γ_t v_t / k_t` part turns into a driving force on the next step (-13 % in the same test).
//! Mindlin & Deresiewicz 1953, in the no-slip simplification of Di Renzo & Di Maio 2004.
//!
//! ## Rolling resistance (Ai et al. 2011)
//! `ω_r` is the relative angular velocity `ω_i - ω_j` with its component along `n` (torsion)
//! removed.
//! `F_n` in the Coulomb limit and in the rolling laws is the (clipped or not) elastic + damping
//! normal force, without the cohesion (as LIGGGHTS); no law resists twisting (spin about `n`).
//! - CDT (model A, constant directional torque): `M_r = -μ_r R* F_n ω_r / |ω_r|`. It does not have
//!   a static state: a sphere at rest chatters with an angular velocity of order `M_r dt / I`.
//! - EPSD (model C, elastic-plastic spring-dashpot): spring torque `M_k += -k_r ω_r dt`,
//!   `k_r = 2.25 k_n μ_r² R*²` with `k_n = F_el / δ`, limited to `|M_k| ≤ μ_r R* F_n`; a viscous
//!   torque `M_d = -C_r ω_r`, `C_r = 2 η_r sqrt(I_r k_r)`, while the spring is below the limit,
//!   `1/I_r = 1/(I_i + m_i r_i²) + 1/(I_j + m_j r_j²)`.
//!
//! ## Cohesion: simplified JKR (LIGGGHTS `cohesion sjkr`)
//! An attractive normal force `k_c A` with `A` the area of the circle where the undeformed
//! surfaces intersect and `k_c` a cohesion energy density (J/m³). Added after the clipping.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::Vec3;

/// Smallest restitution coefficient accepted (the clipped Hertz damping diverges as e -> 0:
/// `b` = 15.7 at e = 1e-3).
pub const MIN_RESTITUTION: f64 = 1e-3;

/// Realised restitution of the dimensionless clipped Hertz impact
/// `x'' = -max(x^{3/2} + sqrt(5) b x^{1/4} x', 0)`, `x(0) = 0`, `x'(0) = 1` (module docs): the
/// rebound speed `-x'` when the force first vanishes during unloading (free flight after: with
/// `x' < 0` fixed and `x` falling, `x^{5/4} < -sqrt(5) b x'` stays true). RK4 from the series
/// start `x = t - 16/45 c t^{9/4}`, `x' = 1 - 4/5 c t^{5/4}` at `t = 1e-8` with steps
/// `min(5e-4, t/10)`, so that the `x^{1/4}` singularity costs no order; the F = 0 crossing
/// interpolated linearly. Relative error ~1e-8 (halving the step changes e by < 1e-9 for
/// b = 0 ... 20).
pub fn clipped_hertz_restitution(damping_factor: f64) -> f64 {
    let c = 5f64.sqrt() * damping_factor;
    // Unclipped force x^{1/4} (x^{5/4} + c x').
    let force = |x: f64, u: f64| {
        let q = x.max(0.0).sqrt().sqrt();
        q * (x.max(0.0) * q + c * u)
    };
    let clipped = |x: f64, u: f64| force(x, u).max(0.0);
    let mut t = 1e-8f64;
    let (mut x, mut u) = (
        t - 16.0 / 45.0 * c * t.powf(2.25),
        1.0 - 0.8 * c * t.powf(1.25),
    );
    let mut f_old = force(x, u);
    loop {
        let h = (5e-4f64).min(0.1 * t);
        let (k1x, k1u) = (u, -clipped(x, u));
        let (k2x, k2u) = (
            u + 0.5 * h * k1u,
            -clipped(x + 0.5 * h * k1x, u + 0.5 * h * k1u),
        );
        let (k3x, k3u) = (
            u + 0.5 * h * k2u,
            -clipped(x + 0.5 * h * k2x, u + 0.5 * h * k2u),
        );
        let (k4x, k4u) = (u + h * k3u, -clipped(x + h * k3x, u + h * k3u));
        let x_new = x + h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x);
        let u_new = u + h / 6.0 * (k1u + 2.0 * k2u + 2.0 * k3u + k4u);
        t += h;
        let f_new = force(x_new, u_new);
        if u_new < 0.0 && (f_new <= 0.0 || x_new <= 0.0) {
            // Where F (or, for b = 0, x) crosses zero within the step.
            let (a, z) = if f_new <= 0.0 {
                (f_old, f_new)
            } else {
                (x, x_new)
            };
            let s = if a > z { a / (a - z) } else { 1.0 };
            return -(u + (u_new - u) * s);
        }
        x = x_new;
        u = u_new;
        f_old = f_new;
    }
}

/// The damping factor `b` whose clipped Hertz impact realises restitution `e`
/// (`MIN_RESTITUTION ≤ e ≤ 1`), by a safeguarded regula falsi (Illinois) on
/// `ln clipped_hertz_restitution(b) - ln e`, from the bracket `[-β, ...]` (clipping only raises
/// e, so the LIGGGHTS factor is a lower bound), to `|Δb| < 1e-12 b`.
pub fn clipped_hertz_damping_factor(e: f64) -> f64 {
    if e >= 1.0 {
        return 0.0;
    }
    let e = e.max(MIN_RESTITUTION);
    let ln_e = e.ln();
    let g = |b: f64| clipped_hertz_restitution(b).ln() - ln_e;
    let mut lo = -ln_e / (ln_e * ln_e + std::f64::consts::PI.powi(2)).sqrt();
    let mut g_lo = g(lo);
    let mut hi = 2.0 * lo.max(0.05);
    let mut g_hi = g(hi);
    while g_hi > 0.0 {
        lo = hi;
        g_lo = g_hi;
        hi *= 2.0;
        g_hi = g(hi);
    }
    if g_lo <= 0.0 {
        return lo;
    }
    // g_lo > 0 > g_hi (the realised e falls with b).
    let mut side = 0i8;
    for _ in 0..200 {
        let b = (lo * g_hi - hi * g_lo) / (g_hi - g_lo);
        let b = if b > lo && b < hi { b } else { 0.5 * (lo + hi) };
        let g_b = g(b);
        if g_b.abs() < 1e-13 {
            return b;
        }
        if g_b > 0.0 {
            lo = b;
            g_lo = g_b;
            if side == 1 {
                g_hi *= 0.5;
            }
            side = 1;
        } else {
            hi = b;
            g_hi = g_b;
            if side == -1 {
                g_lo *= 0.5;
            }
            side = -1;
        }
        if (hi - lo) < 1e-12 * hi {
            break;
        }
    }
    0.5 * (lo + hi)
}

/// Elastic properties of one material.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Material {
    pub young_modulus_pa: f64,
    pub poisson_ratio: f64,
}

/// Interaction properties of a pair of materials (particle-particle or particle-wall).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct InteractionProperties {
    /// Normal coefficient of restitution, 0..=1.
    pub restitution: f64,
    /// Coulomb sliding friction coefficient μ_s.
    pub sliding_friction: f64,
    /// Rolling friction coefficient μ_r (dimensionless: torque = μ_r R* F_n).
    pub rolling_friction: f64,
    /// Cohesion energy density k_c of the simplified JKR model (J/m³); 0 for none.
    pub cohesion_energy_density_j_m3: f64,
}

/// Coefficients of one material pair, precomputed.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairCoefficients {
    pub effective_young_modulus_pa: f64,
    pub effective_shear_modulus_pa: f64,
    /// `β = ln e / sqrt(ln² e + π²)` (≤ 0).
    pub damping_beta: f64,
    /// The Hertz damping factor `b` (module docs) by [`HertzDamping`]: `[-β, the b whose
    /// clipped contact realises e]`.
    pub hertz_damping_factor: [f64; 2],
    /// `(π / ln e)²` for the Hooke damping (∞ for e = 1, 0 for e = 0).
    pub hooke_pi_over_ln_e_sq: f64,
    /// `sqrt(S_t / S_n) = sqrt(4 G* / E*)`, so that `γ_t = γ_n sqrt(S_t / S_n)` costs no sqrt.
    pub sqrt_tangential_over_normal_stiffness: f64,
    pub properties: InteractionProperties,
}

#[derive(Debug, Error, PartialEq)]
pub enum MaterialError {
    #[error("material {index}: Young modulus must be positive and finite, found {value} Pa")]
    YoungModulus { index: usize, value: f64 },
    #[error("material {index}: Poisson ratio must lie in (-1, 0.5], found {value}")]
    PoissonRatio { index: usize, value: f64 },
    #[error("materials ({a}, {b}): restitution must lie in [{min}, 1], found {value}", min = MIN_RESTITUTION)]
    Restitution { a: usize, b: usize, value: f64 },
    #[error("materials ({a}, {b}): {what} must be finite and non-negative, found {value}")]
    Negative {
        a: usize,
        b: usize,
        what: &'static str,
        value: f64,
    },
    #[error("materials ({a}, {b}): no interaction properties given for this pair")]
    MissingPair { a: usize, b: usize },
}

/// All materials (particles and walls alike) and the interaction properties of every pair.
/// Particles and walls carry a material index; particle-particle and particle-wall parameters
/// are simply different pairs of this table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MaterialTable {
    materials: Vec<Material>,
    /// Row-major `n × n`, symmetric.
    pairs: Vec<PairCoefficients>,
}

impl MaterialTable {
    /// `interactions` lists `(a, b, properties)`; every unordered pair must be present once (the
    /// order of `a`, `b` does not matter).
    pub fn new(
        materials: Vec<Material>,
        interactions: &[(usize, usize, InteractionProperties)],
    ) -> Result<Self, MaterialError> {
        for (index, m) in materials.iter().enumerate() {
            if !(m.young_modulus_pa.is_finite() && m.young_modulus_pa > 0.0) {
                return Err(MaterialError::YoungModulus {
                    index,
                    value: m.young_modulus_pa,
                });
            }
            if !(m.poisson_ratio > -1.0 && m.poisson_ratio <= 0.5) {
                return Err(MaterialError::PoissonRatio {
                    index,
                    value: m.poisson_ratio,
                });
            }
        }
        let n = materials.len();
        let mut pairs: Vec<Option<PairCoefficients>> = vec![None; n * n];
        // One ODE solve per distinct restitution (pairs often share it).
        let mut solved: Vec<(f64, f64)> = Vec::new();
        let mut clipped_factor = |e: f64| {
            if let Some(&(_, b)) = solved.iter().find(|(x, _)| *x == e) {
                return b;
            }
            let b = clipped_hertz_damping_factor(e);
            solved.push((e, b));
            b
        };
        for &(a, b, p) in interactions {
            if a >= n || b >= n {
                return Err(MaterialError::MissingPair { a, b });
            }
            if !(MIN_RESTITUTION..=1.0).contains(&p.restitution) {
                return Err(MaterialError::Restitution {
                    a,
                    b,
                    value: p.restitution,
                });
            }
            for (what, value) in [
                ("sliding_friction", p.sliding_friction),
                ("rolling_friction", p.rolling_friction),
                (
                    "cohesion_energy_density_j_m3",
                    p.cohesion_energy_density_j_m3,
                ),
            ] {
                if !(value.is_finite() && value >= 0.0) {
                    return Err(MaterialError::Negative { a, b, what, value });
                }
            }
            let (ma, mb) = (materials[a], materials[b]);
            let inv_e = (1.0 - ma.poisson_ratio.powi(2)) / ma.young_modulus_pa
                + (1.0 - mb.poisson_ratio.powi(2)) / mb.young_modulus_pa;
            let inv_g = 2.0 * (2.0 - ma.poisson_ratio) * (1.0 + ma.poisson_ratio)
                / ma.young_modulus_pa
                + 2.0 * (2.0 - mb.poisson_ratio) * (1.0 + mb.poisson_ratio) / mb.young_modulus_pa;
            let ln_e = p.restitution.ln();
            let (beta, pi_ln_sq) = if p.restitution >= 1.0 {
                (0.0, f64::INFINITY)
            } else {
                let pi = std::f64::consts::PI;
                (ln_e / (ln_e * ln_e + pi * pi).sqrt(), (pi / ln_e).powi(2))
            };
            let c = PairCoefficients {
                effective_young_modulus_pa: 1.0 / inv_e,
                effective_shear_modulus_pa: 1.0 / inv_g,
                damping_beta: beta,
                hertz_damping_factor: [-beta, clipped_factor(p.restitution)],
                hooke_pi_over_ln_e_sq: pi_ln_sq,
                sqrt_tangential_over_normal_stiffness: (4.0 * inv_e / inv_g).sqrt(),
                properties: p,
            };
            pairs[a * n + b] = Some(c);
            pairs[b * n + a] = Some(c);
        }
        let mut full = Vec::with_capacity(n * n);
        for a in 0..n {
            for b in 0..n {
                full.push(pairs[a * n + b].ok_or(MaterialError::MissingPair { a, b })?);
            }
        }
        Ok(Self {
            materials,
            pairs: full,
        })
    }

    pub fn len(&self) -> usize {
        self.materials.len()
    }

    pub fn is_empty(&self) -> bool {
        self.materials.is_empty()
    }

    pub fn material(&self, index: usize) -> &Material {
        &self.materials[index]
    }

    #[inline]
    pub fn pair(&self, a: usize, b: usize) -> &PairCoefficients {
        &self.pairs[a * self.materials.len() + b]
    }
}

/// Normal elastic law.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum NormalModel {
    Hertz,
    /// Linear spring; stiffness from a characteristic impact speed (LIGGGHTS `hooke`).
    Hooke {
        characteristic_speed_m_s: f64,
    },
}

/// Normal and tangential damping from the restitution coefficient (module docs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub enum DampingModel {
    /// The damping whose realised restitution equals the input under the chosen
    /// [`NormalAttraction`] (Hertz: `b = -β` if the force may pull, the clipped ODE's `b` if
    /// not; Hooke: the linear-oscillator `γ_n` either way).
    #[default]
    FromRestitution,
    /// LIGGGHTS' `b = -β` whatever the clipping (`limitForce on` realises a higher e: 0.55 for
    /// 0.5). For comparisons with LIGGGHTS runs.
    LiggghtsBeta,
}

/// Which of [`PairCoefficients::hertz_damping_factor`] a Hertz kernel reads (the index).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum HertzDamping {
    /// `b = -β`.
    Liggghts = 0,
    /// `b` from the clipped ODE.
    ClippedExact = 1,
}

impl HertzDamping {
    pub(crate) fn of(model: &ContactModel) -> Self {
        match (model.damping, model.attraction) {
            (DampingModel::FromRestitution, NormalAttraction::ClippedAtZero) => Self::ClippedExact,
            (DampingModel::FromRestitution, NormalAttraction::Allowed)
            | (DampingModel::LiggghtsBeta, _) => Self::Liggghts,
        }
    }
}

/// Tangential law. One law for now.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub enum TangentialModel {
    /// Mindlin spring with history, tangential damping and Coulomb limit.
    #[default]
    MindlinHistory,
}

/// Rolling resistance.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub enum RollingModel {
    #[default]
    None,
    /// Constant directional torque (Ai et al. 2011, model A).
    Cdt,
    /// Elastic-plastic spring-dashpot (Ai et al. 2011, model C) with damping ratio η_r.
    Epsd { viscous_damping_ratio: f64 },
}

/// Cohesion.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub enum CohesionModel {
    #[default]
    None,
    /// Simplified JKR: attraction `k_c A`, `k_c` from the pair's `cohesion_energy_density_j_m3`.
    SimplifiedJkr,
}

/// Whether the (elastic + damping) normal force may become attractive near separation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub enum NormalAttraction {
    /// `F_n = max(F_n, 0)` (default; a dry contact never pulls).
    #[default]
    ClippedAtZero,
    /// The damper may pull during unloading (LIGGGHTS' default, `limitForce off`).
    Allowed,
}

/// The contact model: one closed choice per mechanism.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ContactModel {
    pub normal: NormalModel,
    pub damping: DampingModel,
    pub tangential: TangentialModel,
    pub rolling: RollingModel,
    pub cohesion: CohesionModel,
    pub attraction: NormalAttraction,
}

impl Default for ContactModel {
    /// The paper's model: Hertz-Mindlin with history, restitution damping, CDT rolling, no cohesion.
    fn default() -> Self {
        Self {
            normal: NormalModel::Hertz,
            damping: DampingModel::FromRestitution,
            tangential: TangentialModel::MindlinHistory,
            rolling: RollingModel::Cdt,
            cohesion: CohesionModel::None,
            attraction: NormalAttraction::ClippedAtZero,
        }
    }
}

/// History of one contact (serialisable; part of the contact history state).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ContactState {
    /// Accumulated tangential displacement `s` (m).
    pub shear_displacement: Vec3,
    /// EPSD spring torque on i (N m); zero for other rolling models.
    pub rolling_spring_torque: Vec3,
}

/// Geometry and inertia of one contact, as seen from particle i.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ContactGeometry {
    /// Unit normal from j (or the wall) towards i.
    pub normal: Vec3,
    pub overlap: f64,
    /// Area of the intersection circle of the undeformed surfaces (m²), for cohesion.
    pub contact_area: f64,
    pub r_eff: f64,
    pub m_eff: f64,
    /// Distance from the centres to the contact point (m); `lever_j = 0` for a wall.
    pub lever_i: f64,
    pub lever_j: f64,
    /// EPSD rolling inertia `I_r`.
    pub rolling_inertia: f64,
}

/// Velocities of the two bodies (wall: zero), at two instants (see `pipeline`): the half-step
/// velocities of velocity Verlet, which are exactly the mean velocities over the step and so give
/// the increments of the springs, and the velocities predicted at the end of the step
/// `v + F_old/m dt/2`, used wherever a force depends on a rate (damping, CDT direction). Using the
/// half-step velocity for damping would be a first-order error in dt (2.5 % on e = 0.1 at
/// dt = t_c/100); the prediction makes it second order.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ContactKinematics {
    /// `v_i - v_j` at the centres, half step.
    pub velocity_rel: Vec3,
    pub omega_i: Vec3,
    pub omega_j: Vec3,
    /// The same, predicted at the end of the step.
    pub velocity_rel_pred: Vec3,
    pub omega_i_pred: Vec3,
    pub omega_j_pred: Vec3,
}

/// Result of one contact evaluation.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct ContactForces {
    /// Force on i (j gets the opposite).
    pub force_i: Vec3,
    pub torque_i: Vec3,
    pub torque_j: Vec3,
    /// Normal approach speed `-(v_i - v_j)·n` (m/s, positive when approaching).
    pub approach_speed: f64,
}

/// Elastic force and damping/tangential coefficients of a normal law at overlap δ.
#[derive(Clone, Copy, Debug)]
pub(crate) struct NormalResponse {
    pub elastic_force: f64,
    /// Secant stiffness `F_el / δ`.
    pub secant_stiffness: f64,
    pub damping_normal: f64,
    pub stiffness_tangential: f64,
    pub damping_tangential: f64,
}

pub(crate) trait NormalLaw: Copy + Send + Sync {
    fn response(&self, c: &PairCoefficients, g: &ContactGeometry) -> NormalResponse;
}

pub(crate) trait RollingLaw: Copy + Send + Sync {
    /// Rolling torque on i (j gets the opposite).
    /// `omega_roll`: rolling part of `ω_i - ω_j` at the half step (spring increments);
    /// `omega_roll_pred`: the same predicted at the end of the step (rates).
    #[allow(clippy::too_many_arguments)]
    fn torque(
        &self,
        c: &PairCoefficients,
        g: &ContactGeometry,
        omega_roll: &Vec3,
        omega_roll_pred: &Vec3,
        normal_force: f64,
        secant_stiffness: f64,
        state: &mut ContactState,
        dt_s: f64,
    ) -> Vec3;
}

pub(crate) trait CohesionLaw: Copy + Send + Sync {
    /// Attractive force magnitude (N, ≥ 0).
    fn attraction(&self, c: &PairCoefficients, g: &ContactGeometry) -> f64;
}

pub(crate) trait AttractionLaw: Copy + Send + Sync {
    fn limit(&self, f_n: f64) -> f64;
}

const TWO_SQRT_5_6: f64 = 1.825_741_858_350_553_7; // 2 sqrt(5/6)

#[derive(Clone, Copy)]
pub(crate) struct HertzLaw {
    pub damping: HertzDamping,
}

impl NormalLaw for HertzLaw {
    #[inline(always)]
    fn response(&self, c: &PairCoefficients, g: &ContactGeometry) -> NormalResponse {
        let sqrt_rd = (g.r_eff * g.overlap).sqrt();
        let s_n = 2.0 * c.effective_young_modulus_pa * sqrt_rd;
        let s_t = 8.0 * c.effective_shear_modulus_pa * sqrt_rd;
        let secant = 2.0 / 3.0 * s_n;
        // An indexed load rather than a branch per contact.
        let b = c.hertz_damping_factor[self.damping as usize];
        let damping_normal = TWO_SQRT_5_6 * b * (s_n * g.m_eff).sqrt();
        NormalResponse {
            elastic_force: secant * g.overlap,
            secant_stiffness: secant,
            damping_normal,
            stiffness_tangential: s_t,
            damping_tangential: damping_normal * c.sqrt_tangential_over_normal_stiffness,
        }
    }
}

#[derive(Clone, Copy)]
pub(crate) struct HookeLaw {
    pub characteristic_speed_m_s: f64,
}

impl NormalLaw for HookeLaw {
    #[inline(always)]
    fn response(&self, c: &PairCoefficients, g: &ContactGeometry) -> NormalResponse {
        let e_star = c.effective_young_modulus_pa;
        let sqrt_r = g.r_eff.sqrt();
        let v = self.characteristic_speed_m_s;
        let k_n = 16.0 / 15.0
            * sqrt_r
            * e_star
            * (15.0 * g.m_eff * v * v / (16.0 * sqrt_r * e_star)).powf(0.2);
        let gamma = (4.0 * g.m_eff * k_n / (1.0 + c.hooke_pi_over_ln_e_sq)).sqrt();
        NormalResponse {
            elastic_force: k_n * g.overlap,
            secant_stiffness: k_n,
            damping_normal: gamma,
            stiffness_tangential: k_n,
            damping_tangential: gamma,
        }
    }
}

#[derive(Clone, Copy)]
pub(crate) struct NoRolling;

impl RollingLaw for NoRolling {
    #[inline(always)]
    fn torque(
        &self,
        _: &PairCoefficients,
        _: &ContactGeometry,
        _: &Vec3,
        _: &Vec3,
        _: f64,
        _: f64,
        _: &mut ContactState,
        _: f64,
    ) -> Vec3 {
        Vec3::zeros()
    }
}

#[derive(Clone, Copy)]
pub(crate) struct CdtRolling;

impl RollingLaw for CdtRolling {
    #[inline(always)]
    fn torque(
        &self,
        c: &PairCoefficients,
        g: &ContactGeometry,
        _: &Vec3,
        omega_roll: &Vec3,
        normal_force: f64,
        _: f64,
        _: &mut ContactState,
        _: f64,
    ) -> Vec3 {
        let w = omega_roll.norm();
        if w > 0.0 {
            omega_roll * (-c.properties.rolling_friction * g.r_eff * normal_force.abs() / w)
        } else {
            Vec3::zeros()
        }
    }
}

#[derive(Clone, Copy)]
pub(crate) struct EpsdRolling {
    pub viscous_damping_ratio: f64,
}

impl RollingLaw for EpsdRolling {
    #[inline(always)]
    fn torque(
        &self,
        c: &PairCoefficients,
        g: &ContactGeometry,
        omega_roll: &Vec3,
        omega_roll_pred: &Vec3,
        normal_force: f64,
        secant_stiffness: f64,
        state: &mut ContactState,
        dt_s: f64,
    ) -> Vec3 {
        let mu_r = c.properties.rolling_friction;
        let k_r = 2.25 * secant_stiffness * mu_r * mu_r * g.r_eff * g.r_eff;
        // Keep the spring torque in the tangent plane (the contact frame turns with the pair).
        let n = g.normal;
        let old = state.rolling_spring_torque;
        let old_len = old.norm();
        let mut spring = old - n * old.dot(&n);
        let len = spring.norm();
        if len > 0.0 {
            spring *= old_len / len;
        }
        spring -= omega_roll * (k_r * dt_s);
        let limit = mu_r * g.r_eff * normal_force.abs();
        let spring_len = spring.norm();
        if spring_len > limit {
            spring *= if spring_len > 0.0 {
                limit / spring_len
            } else {
                0.0
            };
            state.rolling_spring_torque = spring;
            spring
        } else {
            state.rolling_spring_torque = spring;
            let c_r = 2.0 * self.viscous_damping_ratio * (g.rolling_inertia * k_r).sqrt();
            spring - omega_roll_pred * c_r
        }
    }
}

#[derive(Clone, Copy)]
pub(crate) struct NoCohesion;

impl CohesionLaw for NoCohesion {
    #[inline(always)]
    fn attraction(&self, _: &PairCoefficients, _: &ContactGeometry) -> f64 {
        0.0
    }
}

#[derive(Clone, Copy)]
pub(crate) struct SjkrCohesion;

impl CohesionLaw for SjkrCohesion {
    #[inline(always)]
    fn attraction(&self, c: &PairCoefficients, g: &ContactGeometry) -> f64 {
        c.properties.cohesion_energy_density_j_m3 * g.contact_area
    }
}

#[derive(Clone, Copy)]
pub(crate) struct Clipped;

impl AttractionLaw for Clipped {
    #[inline(always)]
    fn limit(&self, f_n: f64) -> f64 {
        f_n.max(0.0)
    }
}

#[derive(Clone, Copy)]
pub(crate) struct Unclipped;

impl AttractionLaw for Unclipped {
    #[inline(always)]
    fn limit(&self, f_n: f64) -> f64 {
        f_n
    }
}

/// A concrete contact kernel: the model's choices as types, so that the hot loop is monomorphised.
#[derive(Clone, Copy)]
pub(crate) struct Kernel<N, R, C, A> {
    pub normal: N,
    pub rolling: R,
    pub cohesion: C,
    pub attraction: A,
}

impl<N: NormalLaw, R: RollingLaw, C: CohesionLaw, A: AttractionLaw> Kernel<N, R, C, A> {
    /// Evaluates one contact with `g.overlap > 0`; updates its history with increment `dt_s`
    /// (0 at set-up, so that a force evaluation there does not advance the springs).
    #[inline(always)]
    pub fn evaluate(
        &self,
        c: &PairCoefficients,
        g: &ContactGeometry,
        k: &ContactKinematics,
        state: &mut ContactState,
        dt_s: f64,
    ) -> ContactForces {
        let n = g.normal;
        let resp = self.normal.response(c, g);
        let v_n = k.velocity_rel_pred.dot(&n);
        let f_n = self
            .attraction
            .limit(resp.elastic_force - resp.damping_normal * v_n);

        // Relative velocity of the contact points: i's point at -lever_i n, j's at +lever_j n.
        let contact_velocity = |v: &Vec3, wi: &Vec3, wj: &Vec3| {
            let v_c = v - (wi * g.lever_i + wj * g.lever_j).cross(&n);
            v_c - n * v_c.dot(&n)
        };
        let v_t = contact_velocity(&k.velocity_rel, &k.omega_i, &k.omega_j);
        let v_t_pred = contact_velocity(&k.velocity_rel_pred, &k.omega_i_pred, &k.omega_j_pred);

        // Shear displacement: rotate into the tangent plane keeping its length, then increment.
        // (One square root for the rescaling, none for a new contact; the Coulomb tests compare
        // squared lengths and take a root only when the force is scaled down.)
        let old = state.shear_displacement;
        let old_len2 = old.norm_squared();
        let mut s = old;
        if old_len2 > 0.0 {
            s = old - n * old.dot(&n);
            let len2 = s.norm_squared();
            if len2 > 0.0 {
                s *= (old_len2 / len2).sqrt();
            }
        }
        s += v_t * dt_s;
        let k_t = resp.stiffness_tangential;
        let friction_limit = c.properties.sliding_friction * f_n.abs();
        let limit2 = friction_limit * friction_limit;
        let mut f_t = s * (-k_t);
        let spring_len2 = f_t.norm_squared();
        if spring_len2 > limit2 {
            // Gross sliding: the spring is shortened to the Coulomb force, no damping.
            f_t *= friction_limit / spring_len2.sqrt();
            s = f_t * (-1.0 / k_t);
        } else {
            f_t -= v_t_pred * resp.damping_tangential;
            // The damper must not push the total past the Coulomb limit either (the spring keeps
            // its length).
            let total2 = f_t.norm_squared();
            if total2 > limit2 {
                f_t *= friction_limit / total2.sqrt();
            }
        }
        state.shear_displacement = s;

        let f_coh = self.cohesion.attraction(c, g);
        let force_i = n * (f_n - f_coh) + f_t;

        // Torques of the tangential force about the centres.
        let n_cross_ft = n.cross(&f_t);
        let mut torque_i = n_cross_ft * (-g.lever_i);
        let mut torque_j = n_cross_ft * (-g.lever_j);

        let roll = |wi: &Vec3, wj: &Vec3| {
            let w = wi - wj;
            w - n * w.dot(&n)
        };
        let omega_roll = roll(&k.omega_i, &k.omega_j);
        let omega_roll_pred = roll(&k.omega_i_pred, &k.omega_j_pred);
        let m_r = self.rolling.torque(
            c,
            g,
            &omega_roll,
            &omega_roll_pred,
            f_n,
            resp.secant_stiffness,
            state,
            dt_s,
        );
        torque_i += m_r;
        torque_j -= m_r;

        ContactForces {
            force_i,
            torque_i,
            torque_j,
            approach_speed: -v_n,
        }
    }
}
