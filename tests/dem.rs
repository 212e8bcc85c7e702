//! Verification of the DEM core (src/dem) against closed-form laws.
//!
//! Each group below opens with the law it checks, the tolerance and why, and how the test fails
//! when the code is wrong. Measured errors are printed (`cargo test --release --test integration
//! dem -- --nocapture`) so that the report and VALIDATION.md can quote them.
//!
//! Materials: the paper's (Table 3: particles E = 5 MPa, walls 10 MPa, ν = 0.45, ρ = 1525 kg/m³,
//! R = 150 um) unless a rigid-body law needs a stiff sphere, where the alumina sphere of Chung &
//! Ooi (2011) is used (E = 380 GPa, ν = 0.23, ρ = 4000 kg/m³, R = 2.5 mm, μ = 0.092): the
//! rigid-body solutions neglect the overlap, which for the soft paper material reaches ~7 % of R
//! at 1 m/s.

use dpisim::Vec3;
use dpisim::dem::*;

const PAPER_DENSITY: f64 = 1525.0;
const PAPER_RADIUS: f64 = 150e-6;
const G: f64 = 9.81;

fn props(restitution: f64, sliding_friction: f64, rolling_friction: f64) -> InteractionProperties {
    InteractionProperties {
        restitution,
        sliding_friction,
        rolling_friction,
        cohesion_energy_density_j_m3: 0.0,
    }
}

/// Material 0: particle, 1: wall; the same interaction properties for p-p and p-w.
fn table(particle: Material, wall: Material, p: InteractionProperties) -> MaterialTable {
    MaterialTable::new(vec![particle, wall], &[(0, 0, p), (0, 1, p), (1, 1, p)]).unwrap()
}

fn paper_table(p: InteractionProperties) -> MaterialTable {
    table(
        Material {
            young_modulus_pa: 5e6,
            poisson_ratio: 0.45,
        },
        Material {
            young_modulus_pa: 10e6,
            poisson_ratio: 0.45,
        },
        p,
    )
}

const ALUMINA: Material = Material {
    young_modulus_pa: 3.8e11,
    poisson_ratio: 0.23,
};
const ALUMINA_DENSITY: f64 = 4000.0;
const ALUMINA_RADIUS: f64 = 2.5e-3;

fn hertz_model(rolling: RollingModel, attraction: NormalAttraction) -> ContactModel {
    ContactModel {
        rolling,
        attraction,
        ..ContactModel::default()
    }
}

fn params(model: ContactModel, materials: MaterialTable, dt_s: f64, gravity: Vec3) -> DemParams {
    DemParams::new(dt_s, gravity, model, materials)
}

fn mass_of(radius: f64, density: f64) -> f64 {
    density * 4.0 / 3.0 * std::f64::consts::PI * radius.powi(3)
}

fn floor() -> WallSet {
    let mut w = WallSet::new();
    w.push(WallShape::plane(Vec3::zeros(), Vec3::z()), 1);
    w
}

/// What a single impact did: overlap history summarised, and the state after separation.
#[derive(Debug)]
struct Impact {
    max_overlap: f64,
    peak_force: f64,
    contact_time: f64,
    velocity_after: Vec3,
    omega_after: Vec3,
}

/// Linear interpolation of the time where `d` crosses zero between two samples.
fn crossing(t0: f64, d0: f64, t1: f64, d1: f64) -> f64 {
    t0 + (t1 - t0) * d0 / (d0 - d1)
}

/// Runs until the overlap given by `overlap(state)` has been positive and is non-positive again,
/// then returns the impact summary of particle 0. Gravity must be zero.
fn run_impact(
    mut state: DemState,
    walls: &WallSet,
    params: &DemParams,
    overlap: impl Fn(&DemState) -> f64,
) -> Impact {
    let mut pipeline = DemPipeline::new();
    let (mut t_prev, mut d_prev) = (state.time_s, overlap(&state));
    assert!(d_prev <= 0.0, "impact must start separated");
    let (mut t_start, mut t_end) = (None, None);
    let (mut max_overlap, mut peak_force) = (0.0f64, 0.0f64);
    for _ in 0..1_000_000 {
        pipeline.step(&mut state, walls, params).unwrap();
        let (t, d) = (state.time_s, overlap(&state));
        max_overlap = max_overlap.max(d);
        peak_force = peak_force.max(state.particles.force[0].norm());
        if t_start.is_none() && d > 0.0 {
            t_start = Some(crossing(t_prev, d_prev, t, d));
        }
        if t_start.is_some() && d <= 0.0 {
            t_end = Some(crossing(t_prev, d_prev, t, d));
            break;
        }
        t_prev = t;
        d_prev = d;
    }
    // One more step: the force of the separated state is zero, velocities are final.
    pipeline.step(&mut state, walls, params).unwrap();
    assert!(state.history.particle_pairs.is_empty() && state.history.particle_walls.is_empty());
    Impact {
        max_overlap,
        peak_force,
        contact_time: t_end.unwrap() - t_start.unwrap(),
        velocity_after: state.particles.velocity[0],
        omega_after: state.particles.angular_velocity[0],
    }
}

/// A sphere approaching the floor (z = 0) with velocity `v` (v.z < 0), touching after ~3 steps.
fn wall_impact(params: &DemParams, radius: f64, density: f64, v: Vec3, omega: Vec3) -> Impact {
    let mut particles = ParticleSet::new();
    let gap = 3.5 * (-v.z) * params.dt_s;
    let mut s = SphereSpec::at_rest(Vec3::new(0.0, 0.0, radius + gap), radius, density, 0);
    s.velocity = v;
    s.angular_velocity = omega;
    particles.add_sphere(s);
    run_impact(DemState::new(particles), &floor(), params, |st| {
        radius - st.particles.position[0].z
    })
}

/// Two equal spheres approaching head-on along x with relative speed `v`.
fn pair_impact(params: &DemParams, radius: f64, density: f64, v: f64) -> Impact {
    let mut particles = ParticleSet::new();
    let gap = 3.5 * v * params.dt_s;
    for sign in [-1.0, 1.0] {
        let mut s = SphereSpec::at_rest(
            Vec3::new(sign * (radius + 0.5 * gap), 0.0, 0.0),
            radius,
            density,
            0,
        );
        s.velocity = Vec3::new(-sign * 0.5 * v, 0.0, 0.0);
        particles.add_sphere(s);
    }
    run_impact(DemState::new(particles), &WallSet::new(), params, |st| {
        2.0 * radius - (st.particles.position[0] - st.particles.position[1]).norm()
    })
}

// ---------------------------------------------------------------------------------------------
// Hertz normal impact, elastic (e = 1).
// Law (Johnson 1985 §11.4): δ_max = (15 m* v² / (16 E* sqrt(R*)))^{2/5}, F_max = 4/3 E* sqrt(R*)
// δ_max^{3/2}, t_c = 2.94328 δ_max / v; rebound speed equals impact speed.
// Tolerance 1 % (the issue's) at dt = t_c / 100; the measured errors are ~1e-4 (the step
// resolves the peak to (π/100)²/8 and the crossings are interpolated). A wrong stiffness factor
// (e.g. 2 E* instead of 4/3 E*, or R instead of R*) moves δ_max by ≥ 10 % and t_c likewise.
// ---------------------------------------------------------------------------------------------

/// `rebound_speed_factor`: speed of particle 0 after the impact per unit relative impact speed
/// (1 on a wall, 1/2 for the symmetric pair).
fn check_hertz(
    label: &str,
    imp: &Impact,
    m_eff: f64,
    r_eff: f64,
    e_eff: f64,
    v: f64,
    rebound_speed_factor: f64,
) {
    // Independent of the library's helper: the closed form written out here.
    let delta_max = (15.0 * m_eff * v * v / (16.0 * e_eff * r_eff.sqrt())).powf(0.4);
    assert!((hertz_max_overlap_m(m_eff, r_eff, e_eff, v) / delta_max - 1.0).abs() < 1e-14);
    let f_max = 4.0 / 3.0 * e_eff * r_eff.sqrt() * delta_max.powf(1.5);
    let t_c = 2.94328 * delta_max / v;
    let err_d = imp.max_overlap / delta_max - 1.0;
    let err_f = imp.peak_force / f_max - 1.0;
    let err_t = imp.contact_time / t_c - 1.0;
    let err_v = imp.velocity_after.norm() / (rebound_speed_factor * v) - 1.0;
    eprintln!(
        "{label}: delta_max err {err_d:+.2e}, peak force err {err_f:+.2e}, contact time err {err_t:+.2e}, rebound speed err {err_v:+.2e}"
    );
    assert!(
        err_d.abs() < 0.01 && err_f.abs() < 0.01 && err_t.abs() < 0.01,
        "{label}"
    );
    assert!(err_v.abs() < 0.01, "{label}");
}

#[test]
fn hertz_elastic_impact_matches_analytic_sphere_wall() {
    let mats = paper_table(props(1.0, 0.0, 0.0));
    let e_eff = mats.pair(0, 1).effective_young_modulus_pa;
    let m = mass_of(PAPER_RADIUS, PAPER_DENSITY);
    let v = 1.0;
    let dt = hertz_contact_time_s(m, PAPER_RADIUS, e_eff, v) / 100.0;
    let p = params(
        hertz_model(RollingModel::None, NormalAttraction::ClippedAtZero),
        mats,
        dt,
        Vec3::zeros(),
    );
    let imp = wall_impact(
        &p,
        PAPER_RADIUS,
        PAPER_DENSITY,
        Vec3::new(0.0, 0.0, -v),
        Vec3::zeros(),
    );
    check_hertz("sphere-wall", &imp, m, PAPER_RADIUS, e_eff, v, 1.0);
}

#[test]
fn hertz_elastic_impact_matches_analytic_sphere_sphere() {
    let mats = paper_table(props(1.0, 0.0, 0.0));
    let e_eff = mats.pair(0, 0).effective_young_modulus_pa;
    let m = mass_of(PAPER_RADIUS, PAPER_DENSITY);
    let v = 2.0;
    let dt = hertz_contact_time_s(0.5 * m, 0.5 * PAPER_RADIUS, e_eff, v) / 100.0;
    let p = params(
        hertz_model(RollingModel::None, NormalAttraction::ClippedAtZero),
        mats,
        dt,
        Vec3::zeros(),
    );
    let imp = pair_impact(&p, PAPER_RADIUS, PAPER_DENSITY, v);
    check_hertz(
        "sphere-sphere",
        &imp,
        0.5 * m,
        0.5 * PAPER_RADIUS,
        e_eff,
        v,
        0.5,
    );
}

/// Unequal spheres of different materials: checks the R*, m* and E* combinations, which equal
/// spheres of one material cannot tell apart from wrong ones (e.g. R* = (R1+R2)/4).
#[test]
fn hertz_elastic_impact_matches_analytic_unequal_spheres_of_two_materials() {
    let p_props = props(1.0, 0.0, 0.0);
    let mats = MaterialTable::new(
        vec![
            Material {
                young_modulus_pa: 5e6,
                poisson_ratio: 0.45,
            },
            Material {
                young_modulus_pa: 10e6,
                poisson_ratio: 0.45,
            },
            Material {
                young_modulus_pa: 2e7,
                poisson_ratio: 0.3,
            },
        ],
        &[
            (0, 0, p_props),
            (0, 1, p_props),
            (1, 1, p_props),
            (0, 2, p_props),
            (1, 2, p_props),
            (2, 2, p_props),
        ],
    )
    .unwrap();
    let (r1, r2, rho1, rho2, v) = (106e-6, 177.5e-6, PAPER_DENSITY, 2500.0, 1.5);
    let e_eff = 1.0 / ((1.0 - 0.45f64.powi(2)) / 5e6 + (1.0 - 0.3f64.powi(2)) / 2e7);
    assert!((mats.pair(0, 2).effective_young_modulus_pa / e_eff - 1.0).abs() < 1e-14);
    let (m1, m2) = (mass_of(r1, rho1), mass_of(r2, rho2));
    let (m_eff, r_eff) = (m1 * m2 / (m1 + m2), r1 * r2 / (r1 + r2));
    let dt = hertz_contact_time_s(m_eff, r_eff, e_eff, v) / 100.0;
    let p = params(
        hertz_model(RollingModel::None, NormalAttraction::ClippedAtZero),
        mats,
        dt,
        Vec3::zeros(),
    );
    let mut particles = ParticleSet::new();
    let gap = 3.5 * v * dt;
    // Centre-of-mass frame: velocities -v m2/(m1+m2) and +v m1/(m1+m2) along x.
    let mut a = SphereSpec::at_rest(Vec3::new(-(r1 + 0.5 * gap), 0.0, 0.0), r1, rho1, 0);
    a.velocity = Vec3::new(v * m2 / (m1 + m2), 0.0, 0.0);
    let mut b = SphereSpec::at_rest(Vec3::new(r2 + 0.5 * gap, 0.0, 0.0), r2, rho2, 2);
    b.velocity = Vec3::new(-v * m1 / (m1 + m2), 0.0, 0.0);
    particles.add_sphere(a);
    particles.add_sphere(b);
    let imp = run_impact(DemState::new(particles), &WallSet::new(), &p, |st| {
        r1 + r2 - (st.particles.position[0] - st.particles.position[1]).norm()
    });
    check_hertz(
        "unequal spheres",
        &imp,
        m_eff,
        r_eff,
        e_eff,
        v,
        m2 / (m1 + m2),
    );
}

// ---------------------------------------------------------------------------------------------
// Restitution of the Hertz contact with damping γ_n = 2 sqrt(5/6) b sqrt(S_n m*).
// Law: in units δ_0 = (m* v²/k)^{2/5}, t_0 = δ_0 / v the motion is x'' = -x^{3/2} - c x^{1/4} x'
// with c = sqrt(5) b: the realised restitution depends on b only, not on the impact speed or
// the material. The reference is that dimensionless ODE integrated here by RK4 at h = 2e-5 (its
// own error ~2e-7), independently of the library.
// - LIGGGHTS' b = -β = -ln e / sqrt(ln² e + π²): with the attractive force allowed the realised
//   e equals the input (measured |e_real/e_in - 1| <= 1.8e-7, the RK4 error; asserted < 1e-5);
//   with the force clipped at zero (LIGGGHTS `limitForce on`, `DampingModel::LiggghtsBeta`) it
//   is higher, because the damper no longer pulls during the last part of the unloading:
//   measured 0.253, 0.397, 0.550, 0.718, 0.902 for e_in = 0.1 ... 0.9.
// - The default (`DampingModel::FromRestitution`, clipped): b solved from the clipped ODE
//   (`clipped_hertz_damping_factor`), so that the rebound ratio is the input. The library's ODE
//   solve is checked against the RK4 here (1e-5), and the pipeline's rebound ratio against the
//   input e directly, sphere-wall and sphere-sphere, e = 0.05, 0.10, ..., 0.95, at 1 and 10 m/s.
// Tolerances: pipeline vs reference 0.3 % at dt = t_c/100, t_c the elastic Hertz time at the
// impact speed (measured <= 0.15 % with LIGGGHTS' b, largest at e = 0.1, the time discretisation
// of the damper); speed independence (0.1, 1, 5 m/s) within the same 0.3 % (measured ~1e-13:
// the scaling is exact in the discrete scheme too). The clipped default against the input: 0.5 %
// at t_c/100 (measured -0.35 % at e = 0.05, -0.26 % at 0.1, -0.07 % at 0.5, -0.005 % at 0.95,
// always low, the same at 1 and 10 m/s and for wall and pair), and at t_c/200 less than half the
// t_c/100 error (measured 2.4-3.5x smaller: order ~1.5, the force's kink where it is clipped
// falls inside a step), so the deviation is the time step's and not the damping's. A damping coefficient with the wrong power of δ makes e speed-dependent (fails
// the spread check); a wrong factor fails the reference comparison; the uncorrected b under
// clipping fails the input comparison by +10 % at e = 0.5 and +150 % at e = 0.1.
// ---------------------------------------------------------------------------------------------

fn damping_beta(e: f64) -> f64 {
    let l = e.ln();
    l / (l * l + std::f64::consts::PI.powi(2)).sqrt()
}

/// Realised restitution of the dimensionless Hertz-damped impact with damping factor `b` (RK4).
fn reference_restitution_of_factor(b: f64, clipped: bool) -> f64 {
    let c = 5f64.sqrt() * b;
    let force = |x: f64, u: f64| {
        let x = x.max(0.0);
        let f = x.powf(1.5) + c * x.powf(0.25) * u;
        if clipped { f.max(0.0) } else { f }
    };
    let h = 2e-5;
    let (mut x, mut u) = (0.0f64, 1.0f64);
    loop {
        let (k1x, k1u) = (u, -force(x, u));
        let (k2x, k2u) = (
            u + 0.5 * h * k1u,
            -force(x + 0.5 * h * k1x, u + 0.5 * h * k1u),
        );
        let (k3x, k3u) = (
            u + 0.5 * h * k2u,
            -force(x + 0.5 * h * k2x, u + 0.5 * h * k2u),
        );
        let (k4x, k4u) = (u + h * k3u, -force(x + h * k3x, u + h * k3u));
        let xn = x + h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x);
        let un = u + h / 6.0 * (k1u + 2.0 * k2u + 2.0 * k3u + k4u);
        if xn <= 0.0 && un < 0.0 {
            // Free flight after the crossing: the velocity at the crossing is the rebound.
            return -(u + (un - u) * x / (x - xn));
        }
        x = xn;
        u = un;
    }
}

/// With LIGGGHTS' factor b = -β.
fn reference_restitution(e: f64, clipped: bool) -> f64 {
    reference_restitution_of_factor(-damping_beta(e), clipped)
}

fn restitution_sweep(model: ContactModel, clipped: bool) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    for e in [0.1, 0.3, 0.5, 0.7, 0.9] {
        let reference = reference_restitution(e, clipped);
        let mats = paper_table(props(e, 0.0, 0.0));
        let e_eff = mats.pair(0, 1).effective_young_modulus_pa;
        let m = mass_of(PAPER_RADIUS, PAPER_DENSITY);
        let mut measured = Vec::new();
        for v in [0.1, 1.0, 5.0] {
            let dt = hertz_contact_time_s(m, PAPER_RADIUS, e_eff, v) / 100.0;
            let p = params(model, mats.clone(), dt, Vec3::zeros());
            let imp = wall_impact(
                &p,
                PAPER_RADIUS,
                PAPER_DENSITY,
                Vec3::new(0.0, 0.0, -v),
                Vec3::zeros(),
            );
            measured.push(imp.velocity_after.z / v);
        }
        let max = measured.iter().copied().fold(f64::MIN, f64::max);
        let min = measured.iter().copied().fold(f64::MAX, f64::min);
        let worst = measured
            .iter()
            .map(|m| (m / reference - 1.0).abs())
            .fold(0.0, f64::max);
        eprintln!(
            "{:?}/{:?} e_in {e}: reference {reference:.5}, measured {measured:.5?} (v = 0.1, 1, 5 m/s), vs reference {worst:.2e}, spread {:.2e}, realised/input - 1 = {:+.3e}",
            model.damping,
            model.attraction,
            max / min - 1.0,
            reference / e - 1.0
        );
        assert!(
            worst < 3e-3,
            "e = {e}: pipeline differs from the reference ODE by {worst:.2e}"
        );
        assert!(
            max / min - 1.0 < 3e-3,
            "e = {e}: restitution depends on the speed"
        );
        out.push((e, reference));
    }
    out
}

#[test]
fn restitution_with_attraction_allowed_matches_input_and_is_speed_independent() {
    let sweep = restitution_sweep(
        hertz_model(RollingModel::None, NormalAttraction::Allowed),
        false,
    );
    for (e, realised) in sweep {
        // Documented bound of the LIGGGHTS/EDEM form for Hertz (measured, see the eprintln).
        assert!(
            (realised / e - 1.0).abs() < 1e-5,
            "e = {e}: realised {realised}"
        );
    }
}

#[test]
fn restitution_clipped_with_liggghts_damping_is_higher_than_input() {
    let model = ContactModel {
        damping: DampingModel::LiggghtsBeta,
        ..hertz_model(RollingModel::None, NormalAttraction::ClippedAtZero)
    };
    let clipped = restitution_sweep(model, true);
    for (e, realised) in clipped {
        let allowed = reference_restitution(e, false);
        assert!(
            realised > allowed,
            "e = {e}: clipping must raise the realised restitution"
        );
        eprintln!(
            "clipped e_in {e}: realised {realised:.4} (+{:.1} % over the allowed-attraction {allowed:.4})",
            100.0 * (realised / allowed - 1.0)
        );
    }
}

#[test]
fn clipped_hertz_damping_factor_realises_the_input_in_the_reference_ode() {
    for e in [0.05, 0.1, 0.3, 0.5, 0.7, 0.9, 0.95] {
        let b = clipped_hertz_damping_factor(e);
        let library = clipped_hertz_restitution(b);
        let reference = reference_restitution_of_factor(b, true);
        eprintln!(
            "e {e}: clipped factor b = {b:.6} (LIGGGHTS -β = {:.6}), library ODE {library:.8}, reference ODE {reference:.8}",
            -damping_beta(e)
        );
        assert!((library / e - 1.0).abs() < 1e-9, "e = {e}: solve {library}");
        assert!((reference / e - 1.0).abs() < 1e-5, "e = {e}: reference {reference}");
        assert!(b > -damping_beta(e), "clipping needs more damping");
    }
}

#[test]
fn restitution_clipped_at_zero_equals_input_wall_and_pair_at_1_and_10_m_s() {
    let model = hertz_model(RollingModel::None, NormalAttraction::ClippedAtZero);
    assert_eq!(model, ContactModel { rolling: RollingModel::None, ..ContactModel::default() });
    let m = mass_of(PAPER_RADIUS, PAPER_DENSITY);
    // Rebound ratios (wall, pair) at impact speed v with dt = t_c / steps_per_contact.
    let ratios = |mats: &MaterialTable, v: f64, steps_per_contact: f64| {
        let e_pw = mats.pair(0, 1).effective_young_modulus_pa;
        let dt = hertz_contact_time_s(m, PAPER_RADIUS, e_pw, v) / steps_per_contact;
        let p = params(model, mats.clone(), dt, Vec3::zeros());
        let wall = wall_impact(&p, PAPER_RADIUS, PAPER_DENSITY, Vec3::new(0.0, 0.0, -v), Vec3::zeros());
        let e_pp = mats.pair(0, 0).effective_young_modulus_pa;
        let dt = hertz_contact_time_s(0.5 * m, 0.5 * PAPER_RADIUS, e_pp, v) / steps_per_contact;
        let p = params(model, mats.clone(), dt, Vec3::zeros());
        let pair = pair_impact(&p, PAPER_RADIUS, PAPER_DENSITY, v);
        // Particle 0 leaves along -x with half the relative speed.
        (wall.velocity_after.z / v, -2.0 * pair.velocity_after.x / v)
    };
    let (mut worst, mut worst_fine) = (0.0f64, 0.0f64);
    for k in 1..=19 {
        let e = 0.05 * k as f64;
        let mats = paper_table(props(e, 0.0, 0.0));
        let (w1, p1) = ratios(&mats, 1.0, 100.0);
        let (w10, p10) = ratios(&mats, 10.0, 100.0);
        let (w_fine, p_fine) = ratios(&mats, 1.0, 200.0);
        let err = |r: f64| r / e - 1.0;
        eprintln!(
            "clipped default e_in {e:.2}: wall {w1:.5} (1 m/s) {w10:.5} (10 m/s), pair {p1:.5} (1 m/s) {p10:.5} (10 m/s); error {:+.2e} at t_c/100, {:+.2e} at t_c/200",
            err(w1),
            err(w_fine)
        );
        for r in [w1, w10, p1, p10] {
            worst = worst.max(err(r).abs());
            assert!(err(r).abs() < 5e-3, "e = {e}: rebound ratio {r} at t_c/100");
        }
        // The deviation is the time discretisation: it shrinks with the step.
        for (fine, coarse) in [(w_fine, w1), (p_fine, p1)] {
            worst_fine = worst_fine.max(err(fine).abs());
            assert!(
                err(fine).abs() < 0.5 * err(coarse).abs() + 1e-6,
                "e = {e}: rebound ratio {fine} at t_c/200 against {coarse} at t_c/100"
            );
        }
    }
    eprintln!(
        "clipped default: worst |realised/input - 1| = {worst:.2e} at t_c/100, {worst_fine:.2e} at t_c/200"
    );
}

// ---------------------------------------------------------------------------------------------
// Oblique impact in the gross-sliding regime (Chung & Ooi 2011, tests 4 and 6 style).
// Law (rigid body, Coulomb friction sliding through the whole contact): the tangential impulse is
// μ times the normal one, m (1+e) v_n, so Δv_t = μ (1+e) v_n and Δω = 5 μ (1+e) v_n / (2R)
// (I = 2/5 m R²). Gross sliding holds when v_t > 7/2 μ (1+e) v_n. e is the normal restitution
// the contact realises (measured in the same impact), so the test isolates the tangential law.
// Tolerances: Δv_t to 1e-9 relative — in gross sliding the tangential force is μ F_n at every
// step, so the tangential impulse is μ times the normal one to round-off (measured ~1e-14); Δω to
// 2e-3 — the lever arm is R - δ/2 with δ/R ~ 1e-3 for alumina at 1 m/s (measured -4.5e-4). A
// damper allowed past the Coulomb limit fails by +8 %, a damper folded into the shortened spring
// by -13 % (both tried, see contact.rs); a wrong torque sign or lever arm fails by far more.
// ---------------------------------------------------------------------------------------------

#[test]
fn oblique_impact_in_gross_sliding_matches_rigid_body_solution() {
    let mu = 0.092;
    let mats = table(ALUMINA, ALUMINA, props(0.5, mu, 0.0));
    let e_eff = mats.pair(0, 1).effective_young_modulus_pa;
    let m = mass_of(ALUMINA_RADIUS, ALUMINA_DENSITY);
    let v_n = 1.0;
    let dt = hertz_contact_time_s(m, ALUMINA_RADIUS, e_eff, v_n) / 200.0;
    let p = params(
        hertz_model(RollingModel::None, NormalAttraction::ClippedAtZero),
        mats,
        dt,
        Vec3::zeros(),
    );
    for angle_deg in [40.0f64, 50.0, 60.0, 70.0, 80.0] {
        let v_t = v_n * angle_deg.to_radians().tan();
        let imp = wall_impact(
            &p,
            ALUMINA_RADIUS,
            ALUMINA_DENSITY,
            Vec3::new(v_t, 0.0, -v_n),
            Vec3::zeros(),
        );
        let e = imp.velocity_after.z / v_n;
        assert!(
            v_t > 3.5 * mu * (1.0 + e) * v_n,
            "not gross sliding at {angle_deg} deg"
        );
        let dv_expected = mu * (1.0 + e) * v_n;
        let dw_expected = 2.5 * mu * (1.0 + e) * v_n / ALUMINA_RADIUS;
        let err_v = (v_t - imp.velocity_after.x) / dv_expected - 1.0;
        let err_w = imp.omega_after.y / dw_expected - 1.0;
        eprintln!(
            "oblique {angle_deg} deg: e {e:.4}, tangential change err {err_v:+.2e}, spin err {err_w:+.2e}"
        );
        assert!(err_v.abs() < 1e-9 && err_w.abs() < 2e-3, "{angle_deg} deg");
        assert!(imp.velocity_after.y.abs() < 1e-12 && imp.omega_after.x.abs() < 1e-9);
    }
}

// ---------------------------------------------------------------------------------------------
// Sliding then rolling on a flat wall, and rolling resistance (Ai et al. 2011 CDT).
// Laws (rigid sphere, Coulomb friction μ_s, CDT torque μ_r R F_n, I = 2/5 m R²):
// - without rolling resistance the slip velocity v - ωR falls at 7/2 μ_s g, so slip lasts
//   t_1 = 2 v0 / (7 μ_s g) and the sphere then rolls at 5/7 v0;
// - with CDT the spin-up is slower, t_1 = v0 / (g (7/2 μ_s - 5/2 μ_r)), and rolling then
//   decelerates at 5/7 μ_r g until the sphere stops; stop time and distance follow;
// - on an incline with tan θ < min(μ_r, μ_s) a sphere stays at rest; with μ_r < tan θ < μ_s it
//   rolls down at a = 5/7 g (sin θ - μ_r cos θ).
// The sphere starts at its static Hertz overlap (δ/R ~ 1e-4, so R is the lever arm to 1e-4), on
// the paper's soft materials, at dt = 0.2 min(T_Rayleigh, t_Hertz(1 m/s)) ≈ 3 us, the step the
// pipeline recommends. Tolerances 1 % on times, distances and speeds: the tangential spring and
// its oscillation after sticking (period ~0.3 ms against phases of 6–40 ms) perturb the rigid
// solution by < 0.5 %. "At rest" means: over a 20 ms window the sphere moves less than 1e-3 of the
// distance a freely rolling sphere would cover (5/14 g sin θ T²). CDT has no static state (it
// chatters with ω ~ μ_r R F_n dt / I) and fails that bound at the recommended dt (1.27e-3); its
// test checks instead that the creep is O(dt) (see there). EPSD meets it.
// A wrong torque sign, I, or lever arm, or friction applied at the centre instead of the contact
// point, changes the times by tens of per cent.
// ---------------------------------------------------------------------------------------------

/// A sphere on the floor at its static overlap under gravity `g_normal` along -z.
fn resting_sphere(mats: &MaterialTable, g_normal: f64, velocity: Vec3) -> DemState {
    let m = mass_of(PAPER_RADIUS, PAPER_DENSITY);
    let k = 4.0 / 3.0 * mats.pair(0, 1).effective_young_modulus_pa * PAPER_RADIUS.sqrt();
    let delta = (m * g_normal / k).powf(2.0 / 3.0);
    let mut particles = ParticleSet::new();
    let mut s = SphereSpec::at_rest(
        Vec3::new(0.0, 0.0, PAPER_RADIUS - delta),
        PAPER_RADIUS,
        PAPER_DENSITY,
        0,
    );
    s.velocity = velocity;
    particles.add_sphere(s);
    DemState::new(particles)
}

fn recommended_dt(mats: &MaterialTable) -> f64 {
    estimate_time_step(mats, 0, 1, PAPER_RADIUS, PAPER_DENSITY, 1.0, 0.2).recommended_dt_s
}

/// Samples (t, x, v_x, slip velocity v_x - ω_y R) every step until `t_end`.
fn roll_history(mut state: DemState, p: &DemParams, t_end: f64) -> Vec<(f64, f64, f64, f64)> {
    let walls = floor();
    let mut pipeline = DemPipeline::new();
    let mut out = Vec::new();
    while state.time_s < t_end {
        pipeline.step(&mut state, &walls, p).unwrap();
        let q = &state.particles;
        out.push((
            state.time_s,
            q.position[0].x,
            q.velocity[0].x,
            q.velocity[0].x - q.angular_velocity[0].y * PAPER_RADIUS,
        ));
    }
    out
}

/// First time the selected quantity reaches zero from above (interpolated).
fn first_zero(
    h: &[(f64, f64, f64, f64)],
    f: impl Fn(&(f64, f64, f64, f64)) -> f64,
) -> Option<(f64, usize)> {
    h.windows(2)
        .position(|w| f(&w[0]) > 0.0 && f(&w[1]) <= 0.0)
        .map(|k| (crossing(h[k].0, f(&h[k]), h[k + 1].0, f(&h[k + 1])), k))
}

#[test]
fn sliding_then_rolling_slip_phase_matches_analytic() {
    let mu = 0.5;
    let v0 = 0.1;
    let mats = paper_table(props(0.5, mu, 0.0));
    let p = params(
        hertz_model(RollingModel::None, NormalAttraction::ClippedAtZero),
        mats.clone(),
        recommended_dt(&mats),
        Vec3::new(0.0, 0.0, -G),
    );
    let t_slip = 2.0 * v0 / (7.0 * mu * G);
    let h = roll_history(
        resting_sphere(&mats, G, Vec3::new(v0, 0.0, 0.0)),
        &p,
        2.0 * t_slip,
    );
    let (t1, _) = first_zero(&h, |s| s.3).expect("slip must end");
    let tail = &h[h.len() * 3 / 4..];
    let v_final = tail.iter().map(|s| s.2).sum::<f64>() / tail.len() as f64;
    let err_t = t1 / t_slip - 1.0;
    let err_v = v_final / (5.0 / 7.0 * v0) - 1.0;
    eprintln!(
        "slip phase: dt {:.3e} s, duration err {err_t:+.2e}, final speed err {err_v:+.2e}",
        p.dt_s
    );
    assert!(err_t.abs() < 0.01 && err_v.abs() < 0.01);
}

#[test]
fn cdt_rolling_resistance_stops_sphere_at_analytic_time_and_distance() {
    let (mu_s, mu_r, v0) = (0.5, 0.2, 0.1);
    let mats = paper_table(props(0.5, mu_s, mu_r));
    let p = params(
        hertz_model(RollingModel::Cdt, NormalAttraction::ClippedAtZero),
        mats.clone(),
        recommended_dt(&mats),
        Vec3::new(0.0, 0.0, -G),
    );
    let t1 = v0 / (G * (3.5 * mu_s - 2.5 * mu_r));
    let v1 = v0 - mu_s * G * t1;
    let a_roll = 5.0 / 7.0 * mu_r * G;
    let t_stop = t1 + v1 / a_roll;
    let x_stop = v0 * t1 - 0.5 * mu_s * G * t1 * t1 + v1 * v1 / (2.0 * a_roll);
    let h = roll_history(
        resting_sphere(&mats, G, Vec3::new(v0, 0.0, 0.0)),
        &p,
        1.2 * t_stop,
    );
    let (t1_sim, _) = first_zero(&h, |s| s.3).expect("slip must end");
    let (ts_sim, k) = first_zero(&h, |s| s.2).expect("sphere must stop");
    let xs_sim = h[k].1 + (h[k + 1].1 - h[k].1) * (ts_sim - h[k].0) / (h[k + 1].0 - h[k].0);
    let (e1, et, ex) = (
        t1_sim / t1 - 1.0,
        ts_sim / t_stop - 1.0,
        xs_sim / x_stop - 1.0,
    );
    // After stopping the sphere must stay (CDT chatter only): its final speed is tiny.
    let v_end = h.last().unwrap().2.abs();
    eprintln!(
        "CDT: slip end err {e1:+.2e}, stop time err {et:+.2e}, stop distance err {ex:+.2e}, speed after stop {v_end:.2e} m/s"
    );
    assert!(e1.abs() < 0.01 && et.abs() < 0.01 && ex.abs() < 0.01);
    assert!(v_end < 1e-3 * v0);
}

fn incline(
    theta: f64,
    mu_s: f64,
    mu_r: f64,
    rolling: RollingModel,
    t_end: f64,
    dt_factor: f64,
) -> Vec<(f64, f64, f64, f64)> {
    let mats = paper_table(props(0.5, mu_s, mu_r));
    let gravity = Vec3::new(G * theta.sin(), 0.0, -G * theta.cos());
    let p = params(
        hertz_model(rolling, NormalAttraction::ClippedAtZero),
        mats.clone(),
        dt_factor * recommended_dt(&mats),
        gravity,
    );
    roll_history(
        resting_sphere(&mats, G * theta.cos(), Vec3::zeros()),
        &p,
        t_end,
    )
}

#[test]
fn sphere_on_incline_below_rolling_friction_stays_at_rest_epsd() {
    let (mu_s, mu_r) = (0.8, 0.4);
    let theta = 0.2f64.atan(); // tan θ = μ_r / 2
    let (settle, window) = (0.02, 0.02);
    let free_rolling = 5.0 / 14.0 * G * theta.sin() * window * window;
    let h = incline(
        theta,
        mu_s,
        mu_r,
        RollingModel::Epsd {
            viscous_damping_ratio: 0.3,
        },
        settle + window,
        1.0,
    );
    let k0 = h.iter().position(|s| s.0 >= settle).unwrap();
    let moved = (h.last().unwrap().1 - h[k0].1).abs();
    let ratio = moved / free_rolling;
    eprintln!(
        "incline tan = 0.2 < mu_r = {mu_r} with EPSD: moved {moved:.2e} m in {window} s = {ratio:.2e} of free rolling"
    );
    assert!(ratio < 1e-3);
}

/// CDT (Ai et al. model A) has no static state: at rest the torque flips with the sign of ω
/// every step. Measured at the recommended dt the sphere creeps 1.27e-3 of the free-rolling
/// distance — it fails the 1e-3 "at rest" bound above. What holds is that the creep is a
/// discretisation artefact: it vanishes linearly with dt. Rough model: the tangential torque
/// m g sin θ R spins the sphere up by dt m g sin θ R / I each step before CDT reacts, a creep of
/// about 5/2 g sin θ dt. Asserted: creep(dt) / creep(dt/2) within 2 ± 0.3, and creep speed
/// within a factor 2 of that model. A CDT with the wrong sign or missing would let the sphere
/// roll freely (creep/model ~ t/dt ~ 1e4).
#[test]
fn sphere_on_incline_below_rolling_friction_with_cdt_creeps_only_at_order_dt() {
    let (mu_s, mu_r) = (0.8, 0.4);
    let theta = 0.2f64.atan();
    let (settle, window) = (0.02, 0.02);
    let mats = paper_table(props(0.5, mu_s, mu_r));
    let dt = recommended_dt(&mats);
    let creep = |dt_factor: f64| {
        let h = incline(
            theta,
            mu_s,
            mu_r,
            RollingModel::Cdt,
            settle + window,
            dt_factor,
        );
        let k0 = h.iter().position(|s| s.0 >= settle).unwrap();
        let (t0, x0) = (h[k0].0, h[k0].1);
        let last = h.last().unwrap();
        (last.1 - x0) / (last.0 - t0)
    };
    let (v1, v2) = (creep(1.0), creep(0.5));
    let model = 2.5 * G * theta.sin() * dt;
    let free = 5.0 / 14.0 * G * theta.sin() * window * window;
    eprintln!(
        "incline with CDT: creep speed {v1:.3e} m/s at dt, {v2:.3e} at dt/2 (ratio {:.3}); model 5/2 g sin θ dt = {model:.3e}; creep distance / free rolling = {:.2e}",
        v1 / v2,
        v1 * window / free
    );
    assert!((v1 / v2 - 2.0).abs() < 0.3);
    assert!(v1 > 0.5 * model && v1 < 2.0 * model);
}

#[test]
fn sphere_on_incline_above_rolling_friction_rolls_at_reduced_acceleration() {
    let (mu_s, mu_r) = (0.8, 0.1);
    let theta = 0.3f64.atan();
    let t = 0.02;
    let h = incline(theta, mu_s, mu_r, RollingModel::Cdt, t, 1.0);
    let a = 5.0 / 7.0 * G * (theta.sin() - mu_r * theta.cos());
    let (t_sim, x_sim) = (h.last().unwrap().0, h.last().unwrap().1);
    let err = x_sim / (0.5 * a * t_sim * t_sim) - 1.0;
    eprintln!("incline tan = 0.3 > mu_r = 0.1 (CDT): distance err {err:+.2e}");
    assert!(err.abs() < 0.01);
}

// ---------------------------------------------------------------------------------------------
// Conservation and dissipation.
// - Momentum: every pair force is applied as +f and -f, so with no walls or gravity the total
//   momentum is constant to round-off: |P(t) - P(0)| / Σ m|v| < 1e-12 at every step (a force
//   applied to one side only, or a pair counted twice with different values, fails at once).
// - Angular momentum: the tangential force acts at lever arms r_i - δ/2 and r_j - δ/2, which add
//   up to the centre distance, and the rolling torques are opposite, so the total moment about
//   any point vanishes at every force evaluation; velocity Verlet then changes
//   L = Σ m x × v + I ω by dt/2 (moment_n + moment_{n+1}) = 0, exactly. Asserted to 1e-12 of
//   Σ (m |x||v| + I|ω|). Lever arms that do not add up to the distance (e.g. r_i and r_j)
//   break it at the size of δ/r.
// - Dissipation: in a closed box without gravity, with e = 0.5, friction and CDT rolling
//   resistance, each completed contact dissipates, so the kinetic energy sampled at contact-free
//   steps never grows: KE_k <= KE_{k-1} (1 + 1e-12) (round-off only). Sampling during contacts
//   would compare against energy stored in the springs. A sign error in a damper, a friction
//   force along the slip, or a spring that creates energy breaks it.
// ---------------------------------------------------------------------------------------------

/// `side³` spheres (212–355 um) on a lattice at 1.1 × the largest diameter with random
/// velocities of `speed` and random spins.
fn cloud(side: usize, speed: f64, seed: u64) -> (ParticleSet, f64) {
    let sizes = SizeDistribution::uniform_by_number(212e-6, 355e-6);
    let mut rng = SplitMix64::new(seed);
    let spacing = 1.1 * sizes.max_diameter_m;
    let mut particles = ParticleSet::new();
    for z in 0..side {
        for y in 0..side {
            for x in 0..side {
                let pos = Vec3::new(x as f64 + 0.5, y as f64 + 0.5, z as f64 + 0.5) * spacing;
                let mut r3 = || {
                    Vec3::new(
                        rng.next_f64() - 0.5,
                        rng.next_f64() - 0.5,
                        rng.next_f64() - 0.5,
                    )
                };
                let mut s = SphereSpec::at_rest(pos, 0.0, PAPER_DENSITY, 0);
                s.velocity = r3().normalize() * speed;
                s.angular_velocity = r3() * 2000.0;
                s.radius_m = 0.5 * sizes.sample(&mut rng);
                particles.add_sphere(s);
            }
        }
    }
    (particles, side as f64 * spacing)
}

/// Total angular momentum about the origin, Σ m x × v + I ω.
fn angular_momentum(p: &ParticleSet) -> Vec3 {
    (0..p.len()).fold(Vec3::zeros(), |acc, i| {
        acc + p.position[i].cross(&p.velocity[i]) * p.mass[i]
            + p.angular_velocity[i] * p.moment_of_inertia[i]
    })
}

#[test]
fn particle_collisions_conserve_momentum_and_angular_momentum() {
    let mats = paper_table(props(0.5, 0.5, 0.2));
    let (particles, _) = cloud(4, 0.5, 7);
    let scale: f64 = (0..particles.len())
        .map(|i| particles.mass[i] * particles.velocity[i].norm())
        .sum();
    let scale_l: f64 = (0..particles.len())
        .map(|i| {
            particles.mass[i] * particles.position[i].norm() * particles.velocity[i].norm()
                + particles.moment_of_inertia[i] * particles.angular_velocity[i].norm()
        })
        .sum();
    let p0 = particles.linear_momentum();
    let l0 = angular_momentum(&particles);
    let p = params(
        hertz_model(RollingModel::Cdt, NormalAttraction::ClippedAtZero),
        mats.clone(),
        recommended_dt(&mats),
        Vec3::zeros(),
    );
    let mut state = DemState::new(particles);
    let mut pipeline = DemPipeline::new();
    let (mut worst, mut worst_l, mut started) = (0.0f64, 0.0f64, 0);
    for _ in 0..3000 {
        started += pipeline
            .step(&mut state, &WallSet::new(), &p)
            .unwrap()
            .particle_particle_started;
        worst = worst.max((state.particles.linear_momentum() - p0).norm() / scale);
        worst_l = worst_l.max((angular_momentum(&state.particles) - l0).norm() / scale_l);
    }
    eprintln!(
        "momentum: {started} collisions, worst relative drift {worst:.2e}; angular momentum {worst_l:.2e}"
    );
    assert!(started > 20, "the test needs collisions");
    assert!(worst < 1e-12);
    assert!(worst_l < 1e-12);
}

#[test]
fn kinetic_energy_never_grows_between_contacts_in_closed_box() {
    let mats = paper_table(props(0.5, 0.5, 0.2));
    let (particles, l) = cloud(3, 0.5, 11);
    let ke0 = particles.kinetic_energy();
    let walls = WallSet::closed_box(Vec3::zeros(), Vec3::repeat(l), 1);
    let p = params(
        hertz_model(RollingModel::Cdt, NormalAttraction::ClippedAtZero),
        mats.clone(),
        recommended_dt(&mats),
        Vec3::zeros(),
    );
    let mut state = DemState::new(particles);
    let mut pipeline = DemPipeline::new();
    let (mut last_free, mut samples, mut started, mut worst_growth) =
        (f64::INFINITY, 0, 0, f64::MIN);
    for _ in 0..6000 {
        let info = pipeline.step(&mut state, &walls, &p).unwrap();
        started += info.particle_particle_started + info.particle_wall_started;
        if info.particle_particle_contacts + info.particle_wall_contacts == 0 {
            let ke = state.particles.kinetic_energy();
            if last_free.is_finite() {
                worst_growth = worst_growth.max(ke / last_free - 1.0);
            }
            assert!(
                ke <= last_free * (1.0 + 1e-12),
                "kinetic energy grew from {last_free} to {ke} J"
            );
            last_free = ke;
            samples += 1;
        }
    }
    let ke_end = state.particles.kinetic_energy();
    eprintln!(
        "energy: {started} contacts, {samples} contact-free samples, KE end/start {:.3}, largest relative change between samples {worst_growth:+.2e}",
        ke_end / ke0
    );
    assert!(
        samples > 50 && started > 50,
        "the test needs contacts and contact-free samples"
    );
    assert!(ke_end < 0.9 * ke0, "collisions must have dissipated");
}

// ---------------------------------------------------------------------------------------------
// Determinism. Contacts are evaluated in fixed chunks and accumulated serially in sorted id
// order, so a run must be bitwise identical with 1 and 2 threads, and a checkpoint (the state
// alone, through JSON) must continue exactly as the uninterrupted run. Any reduction in thread
// order or state kept in the workspace breaks bitwise equality.
// ---------------------------------------------------------------------------------------------

fn bits(state: &DemState) -> Vec<u64> {
    let p = &state.particles;
    let mut out = Vec::new();
    for i in 0..p.len() {
        for v in [
            p.position[i],
            p.velocity[i],
            p.angular_velocity[i],
            p.force[i],
            p.torque[i],
        ] {
            out.extend(v.iter().map(|x| x.to_bits()));
        }
    }
    for (_, c) in &state.history.particle_pairs {
        out.extend(c.shear_displacement.iter().map(|x| x.to_bits()));
    }
    out
}

#[test]
fn results_do_not_depend_on_thread_count() {
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let (mut state, walls, params) = dpisim::dem::bench::gas_box_scene(3000, 5);
            let mut pipeline = DemPipeline::new();
            let mut contacts = 0;
            for _ in 0..300 {
                contacts += pipeline
                    .step(&mut state, &walls, &params)
                    .unwrap()
                    .particle_particle_contacts;
            }
            (state, contacts)
        })
    };
    let (one, contacts) = run(1);
    let (two, _) = run(2);
    eprintln!("thread count: {contacts} particle-particle contact-steps in 300 steps");
    assert!(contacts > 1000, "the scene must have contacts");
    assert!(bits(&one) == bits(&two));
    assert_eq!(one.history, two.history);
}

#[test]
fn checkpoint_restart_continues_identically() {
    // The checkpoint is the state alone (a clone; a fresh pipeline). JSON is not used here:
    // serde_json without its `float_roundtrip` feature may parse a float one ULP off, which breaks
    // bitwise restarts (measured: it does, on this scene).
    let (mut state, walls, params) = dpisim::dem::bench::gas_box_scene(500, 9);
    let mut pipeline = DemPipeline::new();
    for _ in 0..100 {
        pipeline.step(&mut state, &walls, &params).unwrap();
    }
    let mut restored = state.clone();
    let mut fresh = DemPipeline::new();
    for _ in 0..100 {
        pipeline.step(&mut state, &walls, &params).unwrap();
        fresh.step(&mut restored, &walls, &params).unwrap();
    }
    assert!(!state.history.particle_pairs.is_empty());
    assert!(bits(&state) == bits(&restored));
    // The state does serialise (serde); its JSON round trip is exact up to the float parsing.
    let json = serde_json::to_string(&state).unwrap();
    let back: DemState = serde_json::from_str(&json).unwrap();
    let exact = bits(&back) == bits(&state);
    eprintln!("checkpoint: JSON round trip bitwise exact: {exact}");
    assert_eq!(
        back.history.particle_pairs.len(),
        state.history.particle_pairs.len()
    );
    assert!(
        back.particles
            .position
            .iter()
            .zip(&state.particles.position)
            .all(|(a, b)| (a - b).norm() <= 1e-15 * b.norm())
    );
}

// ---------------------------------------------------------------------------------------------
// Collision statistics (paper Fig. 16): a sphere dropped from a gap h hits the floor once at
// sqrt(2 g h); two spheres meeting head-on start one particle-particle contact at their relative
// speed. Tolerance 0.5 %: the recorded speed is the predicted end-of-step approach speed of the
// first overlapping step, which differs from the impact speed by at most g dt + F dt/m over one
// step at a fraction of the contact (< 0.1 % here). A contact counted at every step, or counted
// again after its history, fails the count.
// ---------------------------------------------------------------------------------------------

#[test]
fn collision_statistics_count_contacts_and_impact_speed() {
    let mats = paper_table(props(0.5, 0.5, 0.0));
    let dt = recommended_dt(&mats);
    let gap = 1e-3;
    let mut particles = ParticleSet::new();
    particles.add_sphere(SphereSpec::at_rest(
        Vec3::new(0.0, 0.0, PAPER_RADIUS + gap),
        PAPER_RADIUS,
        PAPER_DENSITY,
        0,
    ));
    let p = params(
        hertz_model(RollingModel::None, NormalAttraction::ClippedAtZero),
        mats.clone(),
        dt,
        Vec3::new(0.0, 0.0, -G),
    );
    let mut state = DemState::new(particles);
    let mut pipeline = DemPipeline::new();
    // Until just after the first rebound leaves the floor.
    let mut touched = false;
    loop {
        let info = pipeline.step(&mut state, &floor(), &p).unwrap();
        touched |= info.particle_wall_contacts > 0;
        if touched && info.particle_wall_contacts == 0 {
            break;
        }
    }
    let stats = state.collisions.take_interval();
    let v = (2.0 * G * gap).sqrt();
    let err = stats.particle_wall.mean_normal_speed_m_s().unwrap() / v - 1.0;
    eprintln!(
        "stats: wall impacts {}, impact speed err {err:+.2e}",
        stats.particle_wall.started
    );
    assert_eq!(stats.particle_wall.started, 1);
    assert_eq!(stats.particle_particle.started, 0);
    assert!(err.abs() < 5e-3);
    assert_eq!(state.collisions, CollisionStatistics::default());

    let p = params(
        hertz_model(RollingModel::None, NormalAttraction::ClippedAtZero),
        mats,
        dt,
        Vec3::zeros(),
    );
    let mut particles = ParticleSet::new();
    for sign in [-1.0, 1.0] {
        let mut s = SphereSpec::at_rest(
            Vec3::new(sign * (PAPER_RADIUS + 1e-5), 0.0, 0.0),
            PAPER_RADIUS,
            PAPER_DENSITY,
            0,
        );
        s.velocity = Vec3::new(-sign * 0.5, 0.0, 0.0);
        particles.add_sphere(s);
    }
    let mut state = DemState::new(particles);
    for _ in 0..200 {
        pipeline.step(&mut state, &WallSet::new(), &p).unwrap();
    }
    let pp = state.collisions.particle_particle;
    let err = pp.mean_normal_speed_m_s().unwrap() / 1.0 - 1.0;
    eprintln!(
        "stats: pair impacts {}, impact speed err {err:+.2e}",
        pp.started
    );
    assert_eq!(pp.started, 1);
    assert!(err.abs() < 5e-3);
}

// ---------------------------------------------------------------------------------------------
// Time-step limits against the paper (§2.2.2): "Rayleigh time 0.4–1.3e-5 s, Hertz time
// 0.8–2.5e-5 s at v = 10 m/s" for Table 3 materials and 212–355 um. The Hertz times for the two
// size bounds (particle-particle) must fall in the paper's range, the Rayleigh time of the
// smallest particle too (the largest gives 1.74e-5 s, above the paper's upper bound: the paper
// does not say which radius or formula it used). The reported Hertz time must also be the contact
// time the pipeline produces (1 %): a mismatch means the report lies about the dynamics.
// ---------------------------------------------------------------------------------------------

#[test]
fn time_step_limits_match_paper_ranges_and_simulated_contact() {
    let mats = paper_table(props(0.5, 0.5, 0.5));
    let (r_min, r_max) = (106e-6, 177.5e-6);
    let t_r = rayleigh_time_s(r_min, PAPER_DENSITY, mats.material(0));
    let e_pp = mats.pair(0, 0).effective_young_modulus_pa;
    let t_h = |r: f64| hertz_contact_time_s(0.5 * mass_of(r, PAPER_DENSITY), 0.5 * r, e_pp, 10.0);
    eprintln!(
        "Rayleigh time at 106 um {t_r:.3e} s; Hertz time at 10 m/s: {:.3e} s (106 um), {:.3e} s (177.5 um)",
        t_h(r_min),
        t_h(r_max)
    );
    assert!((0.4e-5..=1.3e-5).contains(&t_r));
    assert!((0.8e-5..=2.5e-5).contains(&t_h(r_min)) && (0.8e-5..=2.5e-5).contains(&t_h(r_max)));
    let est = estimate_time_step(&mats, 0, 1, r_min, PAPER_DENSITY, 10.0, 0.2);
    assert!(
        est.recommended_dt_s <= 0.2 * est.rayleigh_time_s.min(est.hertz_time_s) * (1.0 + 1e-12)
    );
    let p = params(
        hertz_model(RollingModel::None, NormalAttraction::ClippedAtZero),
        paper_table(props(1.0, 0.0, 0.0)),
        t_h(r_min) / 100.0,
        Vec3::zeros(),
    );
    let imp = pair_impact(&p, r_min, PAPER_DENSITY, 10.0);
    let err = imp.contact_time / t_h(r_min) - 1.0;
    eprintln!("simulated contact at 10 m/s vs reported Hertz time: {err:+.2e}");
    assert!(err.abs() < 0.01);
}

// ---------------------------------------------------------------------------------------------
// Simplified JKR cohesion: a sphere touching a wall without gravity is pulled in until the Hertz
// repulsion balances k_c A, 4/3 E* sqrt(R) δ^{3/2} = k_c π (2Rδ - δ²) (A: the intersection circle
// of the undeformed surfaces). δ_eq from bisection here; the damped motion settles to it within
// 0.5 % (measured much closer: the residual oscillation after 100 contact times is ~e^-100).
// ---------------------------------------------------------------------------------------------

#[test]
fn sjkr_cohesion_settles_at_force_balance_overlap() {
    let k_c = 1e5;
    let mut pr = props(0.5, 0.5, 0.0);
    pr.cohesion_energy_density_j_m3 = k_c;
    let mats = paper_table(pr);
    let e_eff = mats.pair(0, 1).effective_young_modulus_pa;
    let r = PAPER_RADIUS;
    let balance = |d: f64| {
        4.0 / 3.0 * e_eff * r.sqrt() * d.powf(1.5)
            - k_c * std::f64::consts::PI * (2.0 * r * d - d * d)
    };
    let (mut lo, mut hi) = (1e-12 * r, 0.5 * r);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if balance(mid) < 0.0 {
            lo = mid
        } else {
            hi = mid
        }
    }
    let d_eq = 0.5 * (lo + hi);
    let model = ContactModel {
        cohesion: CohesionModel::SimplifiedJkr,
        ..hertz_model(RollingModel::None, NormalAttraction::ClippedAtZero)
    };
    let p = params(model, mats.clone(), recommended_dt(&mats), Vec3::zeros());
    let mut particles = ParticleSet::new();
    particles.add_sphere(SphereSpec::at_rest(
        Vec3::new(0.0, 0.0, r - 0.1 * d_eq),
        r,
        PAPER_DENSITY,
        0,
    ));
    let mut state = DemState::new(particles);
    let mut pipeline = DemPipeline::new();
    for _ in 0..3000 {
        pipeline.step(&mut state, &floor(), &p).unwrap();
    }
    let d = r - state.particles.position[0].z;
    let err = d / d_eq - 1.0;
    eprintln!(
        "sjkr: equilibrium overlap {d_eq:.3e} m ({:.2} % of R), settled err {err:+.2e}",
        100.0 * d_eq / r
    );
    assert!(err.abs() < 5e-3);
}

// ---------------------------------------------------------------------------------------------
// Stability errors name the particle: an absurd speed and a non-finite force stop the step with
// the particle's id, position and time.
// ---------------------------------------------------------------------------------------------

#[test]
fn absurd_speed_and_non_finite_force_name_the_particle() {
    let mats = paper_table(props(0.5, 0.5, 0.0));
    let p = params(
        hertz_model(RollingModel::None, NormalAttraction::ClippedAtZero),
        mats,
        1e-6,
        Vec3::zeros(),
    );
    let mut particles = ParticleSet::new();
    particles.add_sphere(SphereSpec::at_rest(
        Vec3::new(0.0, 0.0, 1.0),
        PAPER_RADIUS,
        PAPER_DENSITY,
        0,
    ));
    let mut fast = SphereSpec::at_rest(Vec3::new(0.0, 0.0, 2.0), PAPER_RADIUS, PAPER_DENSITY, 0);
    fast.velocity = Vec3::new(0.0, 0.0, 500.0);
    let id = particles.add_sphere(fast);
    let mut state = DemState::new(particles);
    let err = DemPipeline::new()
        .step(&mut state, &floor(), &p)
        .unwrap_err();
    let msg = err.to_string();
    match err {
        DemError::AbsurdSpeed {
            id: got, speed_m_s, ..
        } => {
            assert_eq!(got, id);
            assert!((speed_m_s - 500.0).abs() < 1e-6);
            // The message names the particle, where it is and when: after one step of 1 us at
            // 500 m/s it is at z = 2 m + 0.5 mm.
            assert!(
                msg.contains(&format!("particle {id} at (0.000000e0, 0.000000e0, 2.000500e0) m"))
                    && msg.contains("t = 1.000000000e-6 s"),
                "{msg}"
            );
        }
        other => panic!("expected AbsurdSpeed, got {other:?}"),
    }
    let mut particles = ParticleSet::new();
    particles.add_sphere(SphereSpec::at_rest(
        Vec3::new(0.0, 0.0, 1.0),
        PAPER_RADIUS,
        PAPER_DENSITY,
        0,
    ));
    let mut bad = SphereSpec::at_rest(
        Vec3::new(0.0, 0.0, 0.5 * PAPER_RADIUS),
        PAPER_RADIUS,
        PAPER_DENSITY,
        0,
    );
    bad.velocity = Vec3::new(f64::NAN, 0.0, 0.0);
    let id = particles.add_sphere(bad);
    let mut state = DemState::new(particles);
    let err = DemPipeline::new()
        .step(&mut state, &floor(), &p)
        .unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, DemError::NonFiniteForce { id: got, .. } if got == id));
    // At set-up (forces before the first half kick), t = 0: the particle where it was placed.
    assert!(
        msg.contains(&format!("particle {id} at (0.000000e0, 0.000000e0, {:.6e}) m", 0.5 * PAPER_RADIUS))
            && msg.contains("t = 0.000000000e0 s"),
        "{msg}"
    );
}

// ---------------------------------------------------------------------------------------------
// Size sampling. SplitMix64 must reproduce its published stream (seed 1234567: 6457827717110365317,
// 3203168211198807973, ... — the reference sequence of Vigna's splitmix64.c as listed on Rosetta
// Code), so that a case seed gives the same dose forever. Uniform by number: the mean diameter of
// 20 000 samples within 4 standard errors of (a+b)/2. Uniform by mass: half the mass lies below
// the mid diameter (tolerance 0.02, ~5 standard errors of the mass-weighted estimate).
// ---------------------------------------------------------------------------------------------

#[test]
fn size_sampling_follows_the_requested_distribution() {
    let mut rng = SplitMix64::new(1234567);
    assert_eq!(rng.next_u64(), 6457827717110365317);
    assert_eq!(rng.next_u64(), 3203168211198807973);
    let n = 20_000;
    let by_number = SizeDistribution::uniform_by_number(212e-6, 355e-6);
    let (a, b) = (by_number.min_diameter_m, by_number.max_diameter_m);
    let mut rng = SplitMix64::new(42);
    let d: Vec<f64> = (0..n).map(|_| by_number.sample(&mut rng)).collect();
    assert!(d.iter().all(|&x| (a..=b).contains(&x)));
    let mean = d.iter().sum::<f64>() / n as f64;
    let se = (b - a) / (12.0 * n as f64).sqrt();
    eprintln!(
        "sizes by number: mean {:.3} um, expected {:.3} um (se {:.3} um)",
        mean * 1e6,
        0.5 * (a + b) * 1e6,
        se * 1e6
    );
    assert!((mean - 0.5 * (a + b)).abs() < 4.0 * se);
    let by_mass = SizeDistribution {
        weighting: SizeWeighting::ByMass,
        ..by_number
    };
    let d: Vec<f64> = (0..n).map(|_| by_mass.sample(&mut rng)).collect();
    assert!(d.iter().all(|&x| (a..=b).contains(&x)));
    let total: f64 = d.iter().map(|x| x.powi(3)).sum();
    let below: f64 = d
        .iter()
        .filter(|&&x| x < 0.5 * (a + b))
        .map(|x| x.powi(3))
        .sum();
    eprintln!(
        "sizes by mass: mass fraction below the mid diameter {:.4}",
        below / total
    );
    assert!((below / total - 0.5).abs() < 0.02);
    // A 10 mg dose: its count must match the mean particle mass of the distribution,
    // N = M / (ρ π/6 E[d³]), with E[d³] = (b⁴ - a⁴) / (4 (b - a)) by number and
    // (b - a) / ((a⁻² - b⁻²) / 2) by mass. Tolerance 5 % (~2.5 standard errors for N ~ 500).
    for (dist, mean_d3) in [
        (by_number, (b.powi(4) - a.powi(4)) / (4.0 * (b - a))),
        (by_mass, (b - a) / (0.5 * (a.powi(-2) - b.powi(-2)))),
    ] {
        let dose = dist.sample_mass(&mut SplitMix64::new(1), PAPER_DENSITY, 10e-6);
        let expected = 10e-6 / (PAPER_DENSITY * std::f64::consts::PI / 6.0 * mean_d3);
        eprintln!(
            "10 mg dose {:?}: {} particles, expected {expected:.0}",
            dist.weighting,
            dose.len()
        );
        assert!((dose.len() as f64 / expected - 1.0).abs() < 0.05);
    }
}

// ---------------------------------------------------------------------------------------------
// The default size distribution is the paper's dose (§2.2.2: 10 mg is "~800 poly-disperse
// particles" in 212–355 um; Appendix A: a mean diameter "around 240 um"): a log-normal by number
// with median 165 um and σ_g = 1.3, truncated to the bounds. Its moments by Simpson quadrature
// here (2000 intervals, exact to ~1e-12): number mean 244.3 um, ⟨d³⟩^{1/3} 247.7 um, so
// 10 mg at 1525 kg/m³ is 824 particles on average. Asserted: the mean within 5 um of 240 and the
// count within 5 % of 800, both for the distribution (quadrature) and for the dose of the case's
// default seed 1 (828 particles, 244.3 um); seeds 1..=5 within 4 standard errors of the expected
// count (their scatter, ±12 particles, puts some above 840); the sampler follows the density (mean and ⟨d³⟩ of 20 000 samples
// within 4 standard errors of the quadrature; a rejection step accepting on the wrong density
// moves the mean by several um, i.e. > 10 standard errors). The two paper numbers cannot both
// hold exactly (mean 240 um needs >= ~870 particles for any truncated log-normal), so the
// parameters split the difference: +1.8 % on the mean, +3 % on the count. The case default
// (`[carriers]` without `size_distribution`) maps to this distribution.
// ---------------------------------------------------------------------------------------------

#[test]
fn default_size_distribution_gives_the_papers_dose_of_800_carriers_of_240_um() {
    let dist = SizeDistribution::default();
    let (a, b) = (dist.min_diameter_m, dist.max_diameter_m);
    assert_eq!((a, b), (212e-6, 355e-6));
    let SizeWeighting::LogNormalByNumber {
        median_diameter_m,
        geometric_std,
    } = dist.weighting
    else {
        panic!("the default is the log-normal: {:?}", dist.weighting);
    };
    let case = dpisim::case::CarriersConfig::default().size_distribution();
    assert_eq!(case, dist, "the case default maps to the library default");
    // Moments of the truncated density ∝ exp(-(ln d - ln d_g)² / (2 ln² σ_g)) / d.
    let pdf = |d: f64| {
        (-(d / median_diameter_m).ln().powi(2) / (2.0 * geometric_std.ln().powi(2))).exp() / d
    };
    let intervals = 2000;
    let h = (b - a) / intervals as f64;
    let mut moment = [0.0f64; 7];
    for i in 0..=intervals {
        let d = a + i as f64 * h;
        let w = if i == 0 || i == intervals { 1.0 } else if i % 2 == 1 { 4.0 } else { 2.0 };
        for (k, m) in moment.iter_mut().enumerate() {
            *m += w * pdf(d) * d.powi(k as i32);
        }
    }
    let mean = moment[1] / moment[0];
    let mean_d3 = moment[3] / moment[0];
    let sd = (moment[2] / moment[0] - mean * mean).sqrt();
    let particle_mass = |d3: f64| PAPER_DENSITY * std::f64::consts::PI / 6.0 * d3;
    let expected_count = 10e-6 / particle_mass(mean_d3);
    // Count of a dose of fixed mass: standard deviation ≈ sqrt(N) cv(d³).
    let count_se = expected_count.sqrt() * (moment[6] / moment[0] / (mean_d3 * mean_d3) - 1.0).sqrt();
    eprintln!(
        "default sizes: number mean {:.2} um (sd {:.2} um), <d3>^(1/3) {:.2} um, 10 mg = {expected_count:.1} particles",
        mean * 1e6,
        sd * 1e6,
        mean_d3.cbrt() * 1e6
    );
    assert!((mean - 240e-6).abs() < 5e-6, "mean {mean}");
    assert!((expected_count / 800.0 - 1.0).abs() < 0.05, "count {expected_count}");

    // The sampler follows the density.
    let n = 20_000;
    let mut rng = SplitMix64::new(42);
    let d: Vec<f64> = (0..n).map(|_| dist.sample(&mut rng)).collect();
    assert!(d.iter().all(|&x| (a..=b).contains(&x)));
    let sample_mean = d.iter().sum::<f64>() / n as f64;
    let sample_d3 = d.iter().map(|x| x.powi(3)).sum::<f64>() / n as f64;
    let sd_d3 = (d.iter().map(|x| (x.powi(3) - sample_d3).powi(2)).sum::<f64>() / n as f64).sqrt();
    let (se, se_d3) = (sd / (n as f64).sqrt(), sd_d3 / (n as f64).sqrt());
    eprintln!(
        "default sizes sampled: mean {:.2} um ({:+.1} se), <d3> {:+.1} se",
        sample_mean * 1e6,
        (sample_mean - mean) / se,
        (sample_d3 - mean_d3) / se_d3
    );
    assert!((sample_mean - mean).abs() < 4.0 * se);
    assert!((sample_d3 - mean_d3).abs() < 4.0 * se_d3);

    // Seeded 10 mg doses: the case's default seed (1) gives the paper's dose; seeds 1..=5 scatter
    // by ~sqrt(N) cv(d³) = 12 particles about the expected count.
    for seed in 1..=5 {
        let dose = dist.sample_mass(&mut SplitMix64::new(seed), PAPER_DENSITY, 10e-6);
        let dose_mean = dose.iter().sum::<f64>() / dose.len() as f64;
        let count = dose.len() as f64;
        eprintln!(
            "10 mg dose, seed {seed}: {count} particles ({:+.1} se), mean diameter {:.2} um",
            (count - expected_count) / count_se,
            dose_mean * 1e6
        );
        assert!((count - expected_count).abs() < 4.0 * count_se, "seed {seed}: {count} particles");
        if seed == 1 {
            assert!((count / 800.0 - 1.0).abs() < 0.05, "seed {seed}: {count} particles");
            assert!((dose_mean - 240e-6).abs() < 5e-6, "seed {seed}: mean {dose_mean}");
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Throughput (not a check; ignored by default). Run:
//   cargo test --release --test integration dem::bench_dense_box -- --ignored --nocapture
// ---------------------------------------------------------------------------------------------

#[test]
#[ignore]
fn bench_dense_box_particle_steps_per_second() {
    let n: usize = env_or("DEM_BENCH_N", 10_000);
    let steps: usize = env_or("DEM_BENCH_STEPS", 1000);
    let t0 = std::time::Instant::now();
    let (state, walls, params) = dpisim::dem::bench::settled_bed_scene(n, 3).unwrap();
    let vmax = state
        .particles
        .velocity
        .iter()
        .map(|v| v.norm())
        .fold(0.0, f64::max);
    let top = state
        .particles
        .position
        .iter()
        .zip(&state.particles.radius)
        .map(|(x, r)| x.z + r)
        .fold(0.0, f64::max);
    eprintln!(
        "settling {n} particles (9000 steps) took {:.1} s; max speed after {vmax:.3e} m/s, bed top {:.3} mm",
        t0.elapsed().as_secs_f64(),
        top * 1e3
    );
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let mut s = state.clone();
        let r = pool
            .install(|| dpisim::dem::bench::run_steps(&mut s, &walls, &params, steps))
            .unwrap();
        eprintln!(
            "settled bed N = {n}, {threads} thread(s): {:.3e} particle-steps/s ({steps} steps in {:.2} s, dt {:.2e} s, {:.2} contacts/particle, {} neighbour-list rebuilds)",
            r.particle_steps_per_second,
            r.wall_time_s,
            r.dt_s,
            r.mean_contacts_per_particle,
            r.neighbour_list_rebuilds
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Walls from a signed-distance function (a closure, and a sampled grid as STL walls will use).
// (1) A plane given as a closure SDF behaves bitwise like
// the built-in plane (same arithmetic; a sign or normal convention error would differ at once).
// (2) Law: a sphere of radius r rolling without slipping at the bottom of a spherical bowl of
// radius R_b oscillates with period T = 2π sqrt(7 (R_b - r) / (5 g)) at small amplitude
// (rigid body; the 7/5 is 1 + I/(m r²)). Amplitude 0.04 rad (period correction ~θ²/16 = 1e-4),
// μ_s = 0.8 (no slip), no rolling resistance. Tolerance 1 %; the overlap (δ/r ~ 1e-4) and the
// tangential spring compliance perturb the period by far less. A wrong normal orientation ejects
// the sphere; sliding instead of rolling gives the 2π sqrt((R_b - r)/g) pendulum, 18 % shorter.
// ---------------------------------------------------------------------------------------------

#[test]
fn sdf_plane_wall_matches_builtin_plane_bitwise() {
    let mats = paper_table(props(0.5, 0.5, 0.2));
    let n = Vec3::new(0.3, 0.0, 1.0).normalize();
    let mut builtin = WallSet::new();
    // The variant directly: `WallShape::plane` would normalise n again (last-bit changes).
    builtin.push(
        WallShape::Plane {
            point: Vec3::zeros(),
            normal: n,
        },
        1,
    );
    let mut sdf = WallSet::new();
    sdf.push(
        WallShape::Sdf(std::sync::Arc::new(move |p: &Vec3| (p.dot(&n), n))),
        1,
    );
    let p = params(
        hertz_model(RollingModel::Cdt, NormalAttraction::ClippedAtZero),
        mats.clone(),
        recommended_dt(&mats),
        Vec3::new(0.0, 0.0, -G),
    );
    let run = |walls: &WallSet| {
        let mut particles = ParticleSet::new();
        let mut s = SphereSpec::at_rest(
            Vec3::new(0.0, 0.0, 2.0 * PAPER_RADIUS),
            PAPER_RADIUS,
            PAPER_DENSITY,
            0,
        );
        s.velocity = Vec3::new(0.2, 0.1, -0.05);
        particles.add_sphere(s);
        let mut state = DemState::new(particles);
        let mut pipeline = DemPipeline::new();
        let mut wall_contacts = 0;
        for _ in 0..10000 {
            wall_contacts += pipeline
                .step(&mut state, walls, &p)
                .unwrap()
                .particle_wall_contacts;
        }
        (state, wall_contacts)
    };
    let (a, contacts) = run(&builtin);
    let (b, _) = run(&sdf);
    eprintln!("sdf plane: {contacts} wall contact-steps");
    assert!(contacts > 1000);
    assert!(bits(&a) == bits(&b));
}

/// The bowl as a closure SDF (exact) or sampled on a grid of spacing 5 um around the sphere's
/// path (trilinear; distance error ~h²/(8 (R_b - r)) ≈ 6e-10 m against a static overlap of
/// ~2e-8 m). Returns (measured, analytic) period.
fn bowl_period(sampled: bool) -> (f64, f64) {
    let mats = paper_table(props(0.5, 0.8, 0.0));
    let (bowl, r) = (5e-3, PAPER_RADIUS);
    let centre = Vec3::new(0.0, 0.0, bowl);
    let exact = move |p: &Vec3| {
        let d = centre - p;
        let len = d.norm();
        (bowl - len, d / len)
    };
    let mut walls = WallSet::new();
    if sampled {
        let grid = SampledSdf::from_fn(
            Vec3::new(-0.25e-3, -0.05e-3, 0.1e-3),
            Vec3::new(0.25e-3, 0.05e-3, 0.2e-3),
            5e-6,
            |p| exact(p).0,
        );
        walls.push(WallShape::Sdf(std::sync::Arc::new(grid)), 1);
    } else {
        walls.push(WallShape::Sdf(std::sync::Arc::new(exact)), 1);
    }
    let p = params(
        hertz_model(RollingModel::None, NormalAttraction::ClippedAtZero),
        mats.clone(),
        recommended_dt(&mats),
        Vec3::new(0.0, 0.0, -G),
    );
    let m = mass_of(r, PAPER_DENSITY);
    let k = 4.0 / 3.0 * mats.pair(0, 1).effective_young_modulus_pa * r.sqrt();
    let delta = (m * G / k).powf(2.0 / 3.0);
    let theta0: f64 = 0.04;
    let arm = bowl - r + delta;
    let mut particles = ParticleSet::new();
    particles.add_sphere(SphereSpec::at_rest(
        centre + Vec3::new(arm * theta0.sin(), 0.0, -arm * theta0.cos()),
        r,
        PAPER_DENSITY,
        0,
    ));
    let mut state = DemState::new(particles);
    let mut pipeline = DemPipeline::new();
    let period = 2.0 * std::f64::consts::PI * (7.0 * (bowl - r) / (5.0 * G)).sqrt();
    let mut crossings = Vec::new();
    let (mut t_prev, mut x_prev) = (0.0, state.particles.position[0].x);
    while state.time_s < 2.3 * period {
        pipeline.step(&mut state, &walls, &p).unwrap();
        let x = state.particles.position[0].x;
        if (x_prev > 0.0) != (x > 0.0) {
            crossings.push(crossing(t_prev, x_prev, state.time_s, x));
        }
        t_prev = state.time_s;
        x_prev = x;
    }
    assert!(crossings.len() >= 4, "the sphere must oscillate");
    (crossings[3] - crossings[1], period)
}

#[test]
fn sphere_rolling_in_spherical_bowl_has_rolling_pendulum_period() {
    for sampled in [false, true] {
        let (measured, period) = bowl_period(sampled);
        let err = measured / period - 1.0;
        let kind = if sampled { "sampled SDF" } else { "exact SDF" };
        eprintln!(
            "bowl ({kind}): rolling pendulum period {measured:.5} s, analytic {period:.5} s, err {err:+.2e}"
        );
        assert!(err.abs() < 0.01, "{kind}");
    }
}

// ---------------------------------------------------------------------------------------------
// Linear (Hooke) contact, LIGGGHTS form: k_n = 16/15 sqrt(R*) E* (15 m* V² / (16 sqrt(R*) E*))^{1/5},
// γ_n = sqrt(4 m* k_n / (1 + (π / ln e)²)). Law: a damped linear oscillator; with the attraction
// allowed the restitution is exactly e and the contact lasts π / sqrt(k_n/m* - (γ_n / 2m*)²).
// Tolerance 0.3 % on e and 1 % on the contact time at dt = t_c/100 (second-order scheme;
// measured ~1e-4). A wrong γ formula (e.g. the Hertz one) moves e by > 10 %.
// ---------------------------------------------------------------------------------------------

#[test]
fn hooke_contact_restitution_and_duration_match_linear_oscillator() {
    let v_char = 1.0;
    for e in [0.2, 0.5, 0.8] {
        let mats = paper_table(props(e, 0.0, 0.0));
        let e_eff = mats.pair(0, 1).effective_young_modulus_pa;
        let m = mass_of(PAPER_RADIUS, PAPER_DENSITY);
        let sr = PAPER_RADIUS.sqrt();
        let k =
            16.0 / 15.0 * sr * e_eff * (15.0 * m * v_char * v_char / (16.0 * sr * e_eff)).powf(0.2);
        let ln_e = e.ln();
        let gamma = (4.0 * m * k / (1.0 + (std::f64::consts::PI / ln_e).powi(2))).sqrt();
        let t_c = std::f64::consts::PI / (k / m - (gamma / (2.0 * m)).powi(2)).sqrt();
        let model = ContactModel {
            normal: NormalModel::Hooke {
                characteristic_speed_m_s: v_char,
            },
            ..hertz_model(RollingModel::None, NormalAttraction::Allowed)
        };
        let p = params(model, mats, t_c / 100.0, Vec3::zeros());
        let imp = wall_impact(
            &p,
            PAPER_RADIUS,
            PAPER_DENSITY,
            Vec3::new(0.0, 0.0, -0.7),
            Vec3::zeros(),
        );
        let err_e = imp.velocity_after.z / 0.7 / e - 1.0;
        let err_t = imp.contact_time / t_c - 1.0;
        eprintln!("hooke e {e}: restitution err {err_e:+.2e}, contact time err {err_t:+.2e}");
        assert!(err_e.abs() < 3e-3 && err_t.abs() < 0.01);
    }
}

// ---------------------------------------------------------------------------------------------
// Time-step check of a scene: the paper's dt_DEM = 0.2 us passes for Table 3 carriers at
// 10 m/s; 10 us (near the Rayleigh time) is refused with the Rayleigh time in the message.
// ---------------------------------------------------------------------------------------------

#[test]
fn time_step_check_refuses_too_large_step_with_rayleigh_time() {
    let mats = paper_table(props(0.5, 0.8, 0.8));
    let mut particles = ParticleSet::new();
    for (k, d) in [212e-6, 355e-6].into_iter().enumerate() {
        particles.add_sphere(SphereSpec::at_rest(
            Vec3::new(k as f64 * 1e-3, 0.0, 1e-3),
            0.5 * d,
            PAPER_DENSITY,
            0,
        ));
    }
    let mut p = params(
        ContactModel::default(),
        mats,
        0.2e-6,
        Vec3::new(0.0, 0.0, -G),
    );
    let est = check_time_step(&particles, &floor(), &p, 10.0, 0.2).unwrap();
    eprintln!(
        "paper scene: Rayleigh {:.3e} s, Hertz {:.3e} s at 10 m/s, recommended {:.3e} s",
        est.rayleigh_time_s, est.hertz_time_s, est.recommended_dt_s
    );
    assert!(
        (est.rayleigh_time_s / rayleigh_time_s(106e-6, PAPER_DENSITY, p.materials.material(0))
            - 1.0)
            .abs()
            < 1e-12
    );
    p.dt_s = 10e-6;
    let err = check_time_step(&particles, &floor(), &p, 10.0, 0.2).unwrap_err();
    let msg = err.to_string();
    eprintln!("{msg}");
    assert!(matches!(err, DemError::TimeStepTooLarge { .. }));
    assert!(msg.contains(&format!("{:.3e}", est.rayleigh_time_s)));
}

// ---------------------------------------------------------------------------------------------
// Removing particles (e.g. those leaving through the outlet) keeps the ids and the contact
// history of the others: after removing a particle that touched nobody, the others continue
// bitwise as in a run that kept it (their storage indices shift by one). Fails if the history
// were keyed by storage index or the neighbour list were not rebuilt.
// ---------------------------------------------------------------------------------------------

#[test]
fn removing_particles_keeps_history_of_the_others() {
    let mats = paper_table(props(0.5, 0.5, 0.0));
    let p = params(
        hertz_model(RollingModel::None, NormalAttraction::ClippedAtZero),
        mats.clone(),
        recommended_dt(&mats),
        Vec3::new(0.3, 0.0, -G),
    );
    // A lone sphere far away (id 0), then a column of two spheres on the floor (ids 1, 2) pressed
    // by gravity, which has a small x component so that the pair carries a tangential spring.
    let scene = || {
        let mut particles = ParticleSet::new();
        particles.add_sphere(SphereSpec::at_rest(
            Vec3::new(-3e-3, 0.0, PAPER_RADIUS),
            PAPER_RADIUS,
            PAPER_DENSITY,
            0,
        ));
        for z in [PAPER_RADIUS, 3.0 * PAPER_RADIUS] {
            particles.add_sphere(SphereSpec::at_rest(
                Vec3::new(0.0, 0.0, z),
                PAPER_RADIUS,
                PAPER_DENSITY,
                0,
            ));
        }
        DemState::new(particles)
    };
    let (mut a, mut b) = (scene(), scene());
    let (mut pa, mut pb) = (DemPipeline::new(), DemPipeline::new());
    for _ in 0..2000 {
        pa.step(&mut a, &floor(), &p).unwrap();
        pb.step(&mut b, &floor(), &p).unwrap();
    }
    assert!(
        a.history
            .particle_pair(1, 2)
            .expect("1 and 2 touch")
            .shear_displacement
            .norm()
            > 0.0
    );
    a.particles.retain(|i| i != 0);
    assert_eq!(a.particles.id, vec![1, 2]);
    assert_eq!(a.particles.index_of(2), Some(1));
    for _ in 0..500 {
        pa.step(&mut a, &floor(), &p).unwrap();
        pb.step(&mut b, &floor(), &p).unwrap();
    }
    assert_eq!(a.history.particle_pair(1, 2), b.history.particle_pair(1, 2));
    for id in [1, 2] {
        let (ia, ib) = (
            a.particles.index_of(id).unwrap(),
            b.particles.index_of(id).unwrap(),
        );
        assert_eq!(a.particles.position[ia], b.particles.position[ib]);
        assert_eq!(
            a.particles.angular_velocity[ia],
            b.particles.angular_velocity[ib]
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Filling (a stand-in cup until the geometry module's cup exists): a 10 mg dose of 212–355 um
// carriers (the default log-normal by number, ~824 particles; the paper's materials and e = 0.5,
// μ_s = μ_r = 0.8, CDT) inserted
// without overlaps in an upright cylinder of radius 1.5 mm, settled under gravity on its floor
// until the translational kinetic energy is below 1e-4 Σ m g d (rotation excluded: no contact
// law resists twisting, see `SettleCriterion`). Asserted: the whole dose is inserted (mass
// ≥ 10 mg and less than one largest particle above it), the bed settles within the step
// budget, all particles stay inside the cup, the largest overlap is below 1 % of the diameter (the issue's bound; the static Hertz overlap under a
// ~2 mm bed is ~0.05 %), and the core solid fraction lies in (0.45, 0.66): above the
// random-close-packing limit (~0.64) means overlaps or escapes, far below random loose packing
// (~0.55, lower with high friction and rolling resistance) means an unsettled or exploded bed. The
// bed is only ~6 diameters deep and walled, so the number is compared with LIGGGHTS on the same
// cup later, not with bulk values.
// ---------------------------------------------------------------------------------------------

#[test]
fn dose_of_10_mg_settles_in_cylindrical_cup() {
    let mats = paper_table(props(0.5, 0.8, 0.8));
    let cup_radius = 1.5e-3;
    let mut walls = floor();
    walls.push(
        WallShape::Sdf(std::sync::Arc::new(move |p: &Vec3| {
            let rho = (p.x * p.x + p.y * p.y).sqrt().max(1e-300);
            (cup_radius - rho, Vec3::new(-p.x / rho, -p.y / rho, 0.0))
        })),
        1,
    );
    let insertion = Insertion {
        region: InsertionRegion::Cylinder {
            base_centre: Vec3::zeros(),
            radius_m: cup_radius,
            height_m: 6e-3,
        },
        sizes: SizeDistribution::default(),
        amount: DoseAmount::Mass { kilograms: 10e-6 },
        density_kg_m3: PAPER_DENSITY,
        material: 0,
        seed: 2021,
        max_attempts_per_particle: 10_000,
    };
    let mut particles = ParticleSet::new();
    let inserted = insert_without_overlap(&mut particles, &insertion).unwrap();
    let est = estimate_time_step(&mats, 0, 1, 106e-6, PAPER_DENSITY, 1.0, 0.2);
    let p = params(
        ContactModel::default(),
        mats,
        est.recommended_dt_s,
        Vec3::new(0.0, 0.0, -G),
    );
    let mut state = DemState::new(particles);
    let mut pipeline = DemPipeline::new();
    let t0 = std::time::Instant::now();
    let settled = settle(
        &mut pipeline,
        &mut state,
        &walls,
        &p,
        &SettleCriterion {
            max_steps: 200_000,
            ..SettleCriterion::default()
        },
    )
    .unwrap();
    let bed = bed_report(
        &state,
        0.0,
        std::f64::consts::PI * cup_radius * cup_radius,
        &settled.last_step,
    );
    eprintln!(
        "fill: {inserted} particles ({:.3} mg), settled in {} steps ({:.1} ms simulated, {:.1} s wall), fill height {:.3} mm, solid fraction {:.3} (below fill height), {:?} (core), max overlap {:.2e} d, coordination {:.2}",
        bed.mass_kg * 1e6,
        settled.steps,
        state.time_s * 1e3,
        t0.elapsed().as_secs_f64(),
        bed.fill_height_m * 1e3,
        bed.solid_fraction_below_fill_height,
        bed.solid_fraction_core,
        bed.max_overlap_over_diameter,
        bed.coordination_number
    );
    assert!(
        bed.mass_kg >= 10e-6
            && bed.mass_kg < 10e-6 + PAPER_DENSITY * std::f64::consts::PI / 6.0 * 355e-6f64.powi(3)
    );
    assert!(
        state
            .particles
            .position
            .iter()
            .all(|x| x.z > 0.0 && (x.x * x.x + x.y * x.y).sqrt() < cup_radius)
    );
    assert!(bed.max_overlap_over_diameter < 0.01);
    let core = bed
        .solid_fraction_core
        .expect("bed deep enough for a core slab");
    assert!(core > 0.45 && core < 0.66, "core solid fraction {core}");
}

// ---------------------------------------------------------------------------------------------
// External force (the coupling's drag, held over the DEM sub-steps) and gravity: velocity Verlet
// integrates a constant force exactly, x = x0 + v0 t + (F/m + g) t²/2, to round-off (1e-12
// relative to the distance travelled). A force applied at the wrong half step or twice fails by
// O(dt/t) or 100 %.
// ---------------------------------------------------------------------------------------------

#[test]
fn constant_external_force_and_gravity_integrate_exactly() {
    let mats = paper_table(props(0.5, 0.5, 0.0));
    let dt = 1e-6;
    let gravity = Vec3::new(0.0, 0.0, -G);
    let p = params(ContactModel::default(), mats, dt, gravity);
    let mut particles = ParticleSet::new();
    let mut s = SphereSpec::at_rest(Vec3::zeros(), PAPER_RADIUS, PAPER_DENSITY, 0);
    s.velocity = Vec3::new(0.1, -0.2, 0.3);
    particles.add_sphere(s);
    let m = particles.mass[0];
    let f = Vec3::new(3.0, 1.0, -2.0) * m;
    particles.external_force[0] = f;
    let mut state = DemState::new(particles);
    let mut pipeline = DemPipeline::new();
    for _ in 0..1000 {
        pipeline.step(&mut state, &WallSet::new(), &p).unwrap();
    }
    let t = state.time_s;
    let expected = s.velocity * t + (f / m + gravity) * (0.5 * t * t);
    let err = (state.particles.position[0] - expected).norm() / expected.norm();
    let err_v = (state.particles.velocity[0] - (s.velocity + (f / m + gravity) * t)).norm()
        / s.velocity.norm();
    eprintln!("constant force: position err {err:.2e}, velocity err {err_v:.2e}");
    assert!(err < 1e-12 && err_v < 1e-12);
}

// ---------------------------------------------------------------------------------------------
// Moving wall. Law: a sphere set at rest on a belt moving at V is dragged by friction until it
// rolls without slipping; the friction impulse J satisfies J/m + J R²/I = V, so the sphere ends
// at v = 2/7 V and ω R = -5/7 V. Tolerance 1 % (the tangential spring's oscillation after
// sticking, as in the slip test). A wall velocity ignored in the contact kinematics leaves the
// sphere at rest; one added with the wrong sign sends it backwards.
// ---------------------------------------------------------------------------------------------

#[test]
fn sphere_on_moving_belt_ends_rolling_at_two_sevenths_of_belt_speed() {
    let mats = paper_table(props(0.5, 0.5, 0.0));
    let belt = 0.1;
    let mut walls = WallSet::new();
    walls.push_moving(
        WallShape::plane(Vec3::zeros(), Vec3::z()),
        1,
        Vec3::new(belt, 0.0, 0.0),
    );
    let p = params(
        hertz_model(RollingModel::None, NormalAttraction::ClippedAtZero),
        mats.clone(),
        recommended_dt(&mats),
        Vec3::new(0.0, 0.0, -G),
    );
    let mut state = resting_sphere(&mats, G, Vec3::zeros());
    let mut pipeline = DemPipeline::new();
    // Slip ends after 2 V / (7 μ g) ≈ 5.8 ms; run 3× that and average the last quarter.
    let t_end = 3.0 * 2.0 * belt / (7.0 * 0.5 * G);
    let mut tail = Vec::new();
    while state.time_s < t_end {
        walls.advance(p.dt_s);
        pipeline.step(&mut state, &walls, &p).unwrap();
        if state.time_s > 0.75 * t_end {
            tail.push((
                state.particles.velocity[0].x,
                state.particles.angular_velocity[0].y * PAPER_RADIUS,
            ));
        }
    }
    let v = tail.iter().map(|s| s.0).sum::<f64>() / tail.len() as f64;
    let wr = tail.iter().map(|s| s.1).sum::<f64>() / tail.len() as f64;
    let (err_v, err_w) = (v / (2.0 / 7.0 * belt) - 1.0, wr / (-5.0 / 7.0 * belt) - 1.0);
    eprintln!("belt: final speed err {err_v:+.2e}, spin err {err_w:+.2e}");
    assert!(err_v.abs() < 0.01 && err_w.abs() < 0.01);
}

/// Writes the settled-bed benchmark scene as a LIGGGHTS data file (path in `DEM_LIGGGHTS_DATA`,
/// N in `DEM_BENCH_N`) and times dpisim on it with 1 and 2 threads, so that LIGGGHTS
/// (`cases/peers/liggghts/kernel_checks/in.bench`) can run the same scene right after. Ignored: a benchmark.
#[test]
#[ignore]
fn bench_export_settled_bed_for_liggghts() {
    use std::io::Write;
    let n: usize = env_or("DEM_BENCH_N", 10_000);
    let steps: usize = env_or("DEM_BENCH_STEPS", 1000);
    let path = std::env::var("DEM_LIGGGHTS_DATA").unwrap_or_else(|_| "/tmp/dem_bed.data".into());
    let (mut state, walls, params) = dpisim::dem::bench::bed_box_scene(n, 3);
    // The settled bed can be cached as JSON (`DEM_BENCH_CACHE`), so that a profile sees the
    // timed steps only.
    let cache = std::env::var("DEM_BENCH_CACHE").ok();
    match cache.as_ref().and_then(|c| std::fs::read_to_string(c).ok()) {
        Some(json) => state = serde_json::from_str(&json).unwrap(),
        None => {
            dpisim::dem::bench::settle_bed(&mut state, &walls, &params).unwrap();
            if let Some(c) = &cache {
                std::fs::write(c, serde_json::to_string(&state).unwrap()).unwrap();
            }
        }
    }
    let p = &state.particles;
    let mut hi = Vec3::zeros();
    for w in &walls.walls {
        if let WallShape::Plane { point, .. } = &w.shape {
            hi = hi.sup(point);
        }
    }
    let mut f = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
    writeln!(
        f,
        "dpisim settled bed, {n} particles, box [0, {hi:?}] m, dt {} s\n",
        params.dt_s
    )
    .unwrap();
    writeln!(f, "{n} atoms\n2 atom types\n").unwrap();
    let pad = 1e-4;
    writeln!(
        f,
        "{} {} xlo xhi\n{} {} ylo yhi\n{} {} zlo zhi\n",
        -pad,
        hi.x + pad,
        -pad,
        hi.y + pad,
        -pad,
        hi.z + pad
    )
    .unwrap();
    writeln!(f, "Atoms\n").unwrap();
    for i in 0..n {
        let density = p.mass[i] / (4.0 / 3.0 * std::f64::consts::PI * p.radius[i].powi(3));
        let x = p.position[i];
        writeln!(
            f,
            "{} 1 {:.17e} {:.17e} {:.17e} {:.17e} {:.17e}",
            i + 1,
            2.0 * p.radius[i],
            density,
            x.x,
            x.y,
            x.z
        )
        .unwrap();
    }
    writeln!(f, "\nVelocities\n").unwrap();
    for i in 0..n {
        let (v, w) = (p.velocity[i], p.angular_velocity[i]);
        writeln!(
            f,
            "{} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e}",
            i + 1,
            v.x,
            v.y,
            v.z,
            w.x,
            w.y,
            w.z
        )
        .unwrap();
    }
    drop(f);
    eprintln!(
        "wrote {path}: box hi {:?} m, dt {:e} s, skin {:e} m",
        hi,
        params.dt_s,
        params.neighbour_skin_fraction * 2.0 * p.max_radius()
    );
    let thread_counts: Vec<usize> = std::env::var("DEM_BENCH_THREADS")
        .map(|s| s.split(',').filter_map(|t| t.trim().parse().ok()).collect())
        .unwrap_or_else(|_| vec![1, 2]);
    for threads in thread_counts {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        // A fresh history, as LIGGGHTS starts with one.
        let mut s = DemState::new(state.particles.clone());
        let r = pool
            .install(|| dpisim::dem::bench::run_steps(&mut s, &walls, &params, steps))
            .unwrap();
        eprintln!(
            "dpisim on the exported bed, {threads} thread(s): {:.3e} particle-steps/s ({steps} steps in {:.2} s, {:.2} contacts/particle, {} rebuilds)",
            r.particle_steps_per_second,
            r.wall_time_s,
            r.mean_contacts_per_particle,
            r.neighbour_list_rebuilds
        );
    }
}

// ---------------------------------------------------------------------------------------------
// A wall moving towards a particle (a piston, a dose protector). Law: an elastic (e = 1) impact of
// a wall of infinite mass moving at V on a sphere at rest sends the sphere off at 2 V. The
// piston starts 20 skins away, so the contact is found only if the neighbour list notices the
// wall's motion. Tolerance 1e-3 (the elastic rebound is exact to ~1e-7, see the Hertz tests). A
// stale wall list leaves the sphere at rest; a wall velocity missing from the contact gives a
// different rebound.
// ---------------------------------------------------------------------------------------------

#[test]
fn approaching_piston_launches_sphere_at_twice_its_speed() {
    let mats = paper_table(props(1.0, 0.0, 0.0));
    let v_piston = 0.5;
    let mut walls = WallSet::new();
    let gap = 20.0 * 0.1 * 2.0 * PAPER_RADIUS;
    walls.push_moving(
        WallShape::plane(Vec3::new(-PAPER_RADIUS - gap, 0.0, 0.0), Vec3::x()),
        1,
        Vec3::new(v_piston, 0.0, 0.0),
    );
    let m = mass_of(PAPER_RADIUS, PAPER_DENSITY);
    let e_eff = mats.pair(0, 1).effective_young_modulus_pa;
    let dt = hertz_contact_time_s(m, PAPER_RADIUS, e_eff, v_piston) / 100.0;
    let p = params(
        hertz_model(RollingModel::None, NormalAttraction::ClippedAtZero),
        mats,
        dt,
        Vec3::zeros(),
    );
    let mut particles = ParticleSet::new();
    particles.add_sphere(SphereSpec::at_rest(
        Vec3::zeros(),
        PAPER_RADIUS,
        PAPER_DENSITY,
        0,
    ));
    let mut state = DemState::new(particles);
    let mut pipeline = DemPipeline::new();
    let t_end = 2.0 * gap / v_piston;
    let mut rebuilds = 0;
    while state.time_s < t_end {
        walls.advance(dt);
        rebuilds += usize::from(
            pipeline
                .step(&mut state, &walls, &p)
                .unwrap()
                .neighbour_list_rebuilt,
        );
    }
    let v = state.particles.velocity[0].x;
    let err = v / (2.0 * v_piston) - 1.0;
    eprintln!("piston: sphere speed err {err:+.2e}, {rebuilds} neighbour-list rebuilds");
    assert!(err.abs() < 1e-3);
}

// ---------------------------------------------------------------------------------------------
// The LIGGGHTS peer scenes (cases/peers/liggghts/README.md, "What dpisim must match"), run from
// LIGGGHTS' own configurations: scene A (the 517-particle dose `A_dose.dump` falling into the
// 2 mm cup: floor plane + infinite cylinder r = 2 mm) and scene B (the settled 10,000-particle
// bed `B_settled.data` in the closed 6 × 6 × 12 mm box). Same materials (Table 3), Hertz +
// restitution damping + Mindlin history + CDT, clipped normal force, dt = 2e-7 s, skin 35.5 um.
// The damping is LIGGGHTS' own (`DampingModel::LiggghtsBeta`), not dpisim's corrected default.
// Ignored: benchmarks, driven by `cases/peers/liggghts/compare.sh`. Environment:
//   DEM_SCENE=A|B, DEM_THREADS (rayon threads, default 1), DEM_STEPS (A 300000, B 10000),
//   DEM_A_DUMP (default cases/peers/liggghts/A_dose.dump), DEM_B_DATA (the settled bed),
//   DEM_SETTLE=1 (A: then 5,000-step chunks until KE < 1e-4 Σ m g d, as in.fill),
//   DEM_OUT (write the final state as a LIGGGHTS-style dump for bed.py).
// Prints one `DPISIM ...` line: loop wall time and loop CPU time (user + sys of the process,
// from /proc/self/stat, all threads) and particle-steps per second of both.
// ---------------------------------------------------------------------------------------------

/// Atoms of a LIGGGHTS custom dump (`ITEM: ATOMS` columns by name; needs radius, x, y, z and
/// mass or density), sorted by id: (radius, density, position, velocity).
fn read_liggghts_dump(path: &str) -> Vec<(f64, f64, Vec3, Vec3)> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let mut lines = text.lines();
    let header = lines
        .by_ref()
        .find(|l| l.starts_with("ITEM: ATOMS"))
        .expect("an ITEM: ATOMS section");
    let cols: Vec<&str> = header.split_whitespace().skip(2).collect();
    let col = |name: &str| cols.iter().position(|c| *c == name);
    let (id, r, x, y, z) = (
        col("id").unwrap(),
        col("radius").unwrap(),
        col("x").unwrap(),
        col("y").unwrap(),
        col("z").unwrap(),
    );
    let (mass, density) = (col("mass"), col("density"));
    let vel = [col("vx"), col("vy"), col("vz")];
    let mut atoms: Vec<(u64, (f64, f64, Vec3, Vec3))> = lines
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|s| s.parse().unwrap()).collect();
            let radius = v[r];
            let rho = match (density, mass) {
                (Some(d), _) => v[d],
                (None, Some(m)) => v[m] / (4.0 / 3.0 * std::f64::consts::PI * radius.powi(3)),
                _ => panic!("{path}: neither mass nor density"),
            };
            let velocity = match vel {
                [Some(a), Some(b), Some(c)] => Vec3::new(v[a], v[b], v[c]),
                _ => Vec3::zeros(),
            };
            (
                v[id] as u64,
                (radius, rho, Vec3::new(v[x], v[y], v[z]), velocity),
            )
        })
        .collect();
    atoms.sort_by_key(|a| a.0);
    atoms.into_iter().map(|a| a.1).collect()
}

/// Atoms of a LAMMPS/LIGGGHTS data file (`atom_style granular`: `Atoms` id type diameter density
/// x y z, `Velocities` id vx vy vz ωx ωy ωz), sorted by id:
/// (radius, density, position, velocity, angular velocity).
fn read_liggghts_data(path: &str) -> Vec<(f64, f64, Vec3, Vec3, Vec3)> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let mut atoms = std::collections::BTreeMap::new();
    let mut velocities = std::collections::BTreeMap::new();
    let mut section = "";
    for line in text.lines().skip(1) {
        let line = line.split('#').next().unwrap().trim();
        if line.is_empty() {
            continue;
        }
        if line.chars().next().unwrap().is_ascii_alphabetic() {
            section = if line.starts_with("Atoms") {
                "atoms"
            } else if line.starts_with("Velocities") {
                "velocities"
            } else {
                ""
            };
            continue;
        }
        if section.is_empty() {
            continue;
        }
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|s| s.parse().unwrap())
            .collect();
        match section {
            "atoms" => {
                atoms.insert(v[0] as u64, (0.5 * v[2], v[3], Vec3::new(v[4], v[5], v[6])));
            }
            "velocities" => {
                velocities.insert(
                    v[0] as u64,
                    (Vec3::new(v[1], v[2], v[3]), Vec3::new(v[4], v[5], v[6])),
                );
            }
            _ => {}
        }
    }
    atoms
        .into_iter()
        .map(|(id, (r, rho, x))| {
            let (v, w) = velocities
                .get(&id)
                .copied()
                .unwrap_or((Vec3::zeros(), Vec3::zeros()));
            (r, rho, x, v, w)
        })
        .collect()
}

/// Writes the particles as a LIGGGHTS-style dump (id type radius mass x y z vx vy vz), the input
/// of `cases/peers/liggghts/bed.py`.
fn write_liggghts_dump(path: &str, state: &DemState) {
    use std::io::Write;
    let p = &state.particles;
    let mut f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    writeln!(
        f,
        "ITEM: TIMESTEP\n{}\nITEM: NUMBER OF ATOMS\n{}\nITEM: BOX BOUNDS ff ff ff\n0 0\n0 0\n0 0\nITEM: ATOMS id type radius mass x y z vx vy vz",
        state.steps,
        p.len()
    )
    .unwrap();
    for i in 0..p.len() {
        let (x, v) = (p.position[i], p.velocity[i]);
        writeln!(
            f,
            "{} 1 {:.16e} {:.16e} {:.16e} {:.16e} {:.16e} {:.16e} {:.16e} {:.16e}",
            p.id[i] + 1,
            p.radius[i],
            p.mass[i],
            x.x,
            x.y,
            x.z,
            v.x,
            v.y,
            v.z
        )
        .unwrap();
    }
}

/// User + system CPU seconds of this process (all threads), from /proc/self/stat.
fn process_cpu_s() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    // Fields 14 and 15 of stat(5) (utime, stime) are 12 and 13 after the ")".
    let ticks = |k: usize| f.get(k).and_then(|s| s.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / 100.0
}

/// Scene A or B of the LIGGGHTS peer (see above): state, walls, parameters.
fn liggghts_peer_scene(scene: &str) -> (DemState, WallSet, DemParams) {
    let mut particles = ParticleSet::new();
    let mut walls = WallSet::new();
    match scene {
        "A" => {
            let path = std::env::var("DEM_A_DUMP")
                .unwrap_or_else(|_| "cases/peers/liggghts/A_dose.dump".into());
            for (r, rho, x, v) in read_liggghts_dump(&path) {
                let mut s = SphereSpec::at_rest(x, r, rho, 0);
                s.velocity = v;
                particles.add_sphere(s);
            }
            walls.push(WallShape::plane(Vec3::zeros(), Vec3::z()), 1);
            let cup_radius = 2e-3;
            walls.push(
                WallShape::Sdf(std::sync::Arc::new(move |p: &Vec3| {
                    let rho = (p.x * p.x + p.y * p.y).sqrt();
                    let normal = if rho > 0.0 {
                        Vec3::new(-p.x / rho, -p.y / rho, 0.0)
                    } else {
                        Vec3::x()
                    };
                    (cup_radius - rho, normal)
                })),
                1,
            );
        }
        "B" => {
            let path = std::env::var("DEM_B_DATA")
                .unwrap_or_else(|_| "cases/peers/liggghts/out/B_settled.data".into());
            for (r, rho, x, v, w) in read_liggghts_data(&path) {
                let mut s = SphereSpec::at_rest(x, r, rho, 0);
                s.velocity = v;
                s.angular_velocity = w;
                particles.add_sphere(s);
            }
            walls = WallSet::closed_box(Vec3::zeros(), Vec3::new(6e-3, 6e-3, 12e-3), 1);
        }
        other => panic!("DEM_SCENE must be A or B, found {other}"),
    }
    // LIGGGHTS' damping with `limitForce on` (realised e 0.55 for 0.5), as the peer runs.
    let mut params = DemParams::new(
        2e-7,
        Vec3::new(0.0, 0.0, -G),
        ContactModel {
            damping: DampingModel::LiggghtsBeta,
            ..ContactModel::default()
        },
        dpisim::dem::bench::paper_materials(),
    );
    // LIGGGHTS: skin 35.5 um = 0.1 × 355 um.
    params.neighbour_skin_fraction = 35.5e-6 / (2.0 * particles.max_radius());
    (DemState::new(particles), walls, params)
}

#[test]
#[ignore]
fn bench_liggghts_peer_scene() {
    let env = |k: &str| std::env::var(k).ok();
    let scene = env("DEM_SCENE").unwrap_or_else(|| "B".into());
    let threads: usize = env("DEM_THREADS").and_then(|s| s.parse().ok()).unwrap_or(1);
    let default_steps = if scene == "A" { 300_000 } else { 10_000 };
    let steps: usize = env("DEM_STEPS")
        .and_then(|s| s.parse().ok())
        .unwrap_or(default_steps);
    let settle = env("DEM_SETTLE").is_some_and(|s| s == "1");
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let (mut state, walls, params) = liggghts_peer_scene(&scene);
        let n = state.particles.len();
        let mut pipeline = DemPipeline::new();
        let (cpu0, t0) = (process_cpu_s(), std::time::Instant::now());
        let (mut contacts, mut rebuilds) = (0usize, 0usize);
        for _ in 0..steps {
            let info = pipeline.step(&mut state, &walls, &params).unwrap();
            contacts += info.particle_particle_contacts;
            rebuilds += usize::from(info.neighbour_list_rebuilt);
        }
        let (wall, cpu) = (t0.elapsed().as_secs_f64(), process_cpu_s() - cpu0);
        let ps = (n * steps) as f64;
        println!(
            "DPISIM scene={scene} threads={threads} particles={n} steps={steps} particle_steps={ps:.6e} loop_s={wall:.3} rate={:.4e} loop_cpu_s={cpu:.2} rate_cpu={:.4e} contacts_per_particle={:.3} rebuilds={rebuilds}",
            ps / wall,
            ps / cpu,
            2.0 * contacts as f64 / (steps * n) as f64
        );
        if settle {
            let p = &state.particles;
            let threshold = 1e-4
                * (0..n)
                    .map(|i| p.mass[i] * G * 2.0 * p.radius[i])
                    .sum::<f64>();
            let mut settled = false;
            for _ in 0..100 {
                for _ in 0..5000 {
                    pipeline.step(&mut state, &walls, &params).unwrap();
                }
                if state.particles.kinetic_energy() < threshold {
                    settled = true;
                    break;
                }
            }
            println!(
                "DPISIM scene={scene} threads={threads} {} step {} (t = {:.4e} s) KE {:.4e} threshold {threshold:.4e}",
                if settled { "SETTLED" } else { "NOT SETTLED" },
                state.steps + 1,
                state.time_s,
                state.particles.kinetic_energy()
            );
        }
        if let Some(out) = env("DEM_OUT") {
            write_liggghts_dump(&out, &state);
        }
    });
}

/// A benchmark knob from the environment (`DEM_BENCH_N=...`), or its default.
fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name).ok().and_then(|s| s.parse().ok()).unwrap_or(default)
}
