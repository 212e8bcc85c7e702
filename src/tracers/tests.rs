//! Laws of the tracers, each against a value computed independently of the code.
//!
//! - Terminal velocity and relaxation time of a 3 um lactose sphere (1525 kg/m^3) in still air
//!   (1.16 kg/m^3, 18.27 uPa s): Stokes `v_t = g rho_p d^2 / (18 mu)` = 0.40942 mm/s,
//!   `tau_St` = 41.735 us by hand. Within 1 %: Schiller-Naumann at Re = 8e-5 differs from Stokes
//!   by 0.15 Re^0.687 = 2e-4, so a wrong drag constant (a factor 18 vs 24, a radius for the
//!   diameter) fails by far more.
//! - Relaxation in a uniform flow: the slip decays as `exp(-t / tau_St)` at steps tau/10, tau and
//!   10 tau, and never changes sign (no overshoot). The flow speed 1 mm/s keeps Re at 2e-4, where
//!   the Schiller-Naumann correction changes the decay rate by 4e-4, so the slip stays within
//!   4e-4 / e of the exponential (in units of the initial slip); the tolerance 1e-3 is that bound
//!   with a margin. An explicit Euler update would overshoot at 10 tau and fail.
//! - Dispersion in frozen homogeneous isotropic turbulence (k = 1 m^2/s^2, omega = 1000 /s, no
//!   mean flow, walls or gravity): the fines are trapped in each eddy (`tau s0` ~ 80 um against
//!   `L_e` = 1.8 mm), so every interaction lasts `T_e = 1 / (beta* omega)` = 11.1 ms and the seen
//!   velocity is piecewise constant over eddies of fixed length: Lagrangian integral time
//!   `T_L = T_e / 2`, long-time mean-square displacement per component `2 (2k/3) T_L t`. With the
//!   eddies of all tracers starting together at release the displacement at `t = m T_e` is a sum
//!   of `m` independent terms, so `2 (2k/3) T_L t` is exact there (the particle lag adds a
//!   relative 1e-6). Statistical errors: the velocity variance from 120 000 samples (4000 tracers,
//!   3 components, 10 times two eddies apart) has 1-sigma 0.4 % (tolerance 3 %); the MSD from
//!   12 000 has 1.3 % (tolerance 5 %). A lifetime off by a factor (0.2 k/eps, or `L_e / |slip|`
//!   taken literally: ~0.08 T_e here) or a variance of 2k/9 (OpenFOAM's random direction) fails.
//! - Wall rebound: the normal speed after an impact is `e` times the one before and the tangential
//!   follows the Coulomb rule (exact to round-off); in a closed 1 mm box, with a flow driving the
//!   tracers into the walls and turbulence, no tracer centre is ever nearer a wall than its radius
//!   over >= 1e5 impacts; the kinetic energy never grows at an impact (1e5 random impacts).
//! - Reproducible: the same seed gives bitwise the same tracks and departures at 1 and 2 threads,
//!   and across a save (postcard) and restore of the set.

use super::*;
use crate::Vec3;
use crate::case::Dispersion;
use crate::dem::SplitMix64;
use crate::geometry::{Aabb, PatchId};

const G: f64 = 9.81;

fn lactose_3um(dt_s: f64, dispersion: Dispersion, gravity: bool) -> TracerParams {
    TracerParams {
        diameter_m: 3e-6,
        density_kg_m3: 1525.0,
        restitution: 0.5,
        sliding_friction: 0.5,
        dt_s,
        dispersion,
        air_density_kg_m3: 1.16,
        air_viscosity_pa_s: 18.27e-6,
        gravity_m_s2: if gravity { Vec3::new(0.0, 0.0, -G) } else { Vec3::zeros() },
    }
}

/// By hand: 1525 * (3e-6)^2 / (18 * 18.27e-6).
const TAU_3UM_S: f64 = 1525.0 * 9e-12 / (18.0 * 18.27e-6);

/// Uniform mean flow and turbulence.
struct Uniform {
    u: Vec3,
    k: f64,
    omega: f64,
}

impl FlowField for Uniform {
    fn velocity(&self, _: &Vec3) -> Vec3 {
        self.u
    }
    fn k_omega(&self, _: &Vec3) -> (f64, f64) {
        (self.k, self.omega)
    }
}

/// A swirling flow that drives tracers into the walls of a box, with turbulence.
struct Swirl {
    speed: f64,
    length: f64,
    k: f64,
    omega: f64,
}

impl FlowField for Swirl {
    fn velocity(&self, x: &Vec3) -> Vec3 {
        let w = std::f64::consts::TAU / self.length;
        self.speed * Vec3::new((w * x.y).sin() + 0.3, (w * x.z).sin(), (w * x.x).sin())
    }
    fn k_omega(&self, _: &Vec3) -> (f64, f64) {
        (self.k, self.omega)
    }
}

/// No walls, no exits.
struct Unbounded;

impl TracerDomain for Unbounded {
    fn wall(&self, _: &Vec3) -> (f64, Vec3) {
        (f64::INFINITY, Vec3::zeros())
    }
    fn exit(&self, _: &Vec3) -> Exit {
        Exit::Inside { clearance_m: f64::INFINITY }
    }
}

/// The floor z = 0, unbounded above.
struct Floor;

impl TracerDomain for Floor {
    fn wall(&self, x: &Vec3) -> (f64, Vec3) {
        (x.z, Vec3::z())
    }
    fn exit(&self, _: &Vec3) -> Exit {
        Exit::Inside { clearance_m: f64::INFINITY }
    }
}

/// A box with walls on every face, except the +x face when `outlet` (patch 1) is set.
struct BoxDomain {
    b: Aabb,
    outlet: bool,
}

const OUTLET: PatchId = 1;

impl TracerDomain for BoxDomain {
    fn wall(&self, x: &Vec3) -> (f64, Vec3) {
        let mut best = (f64::INFINITY, Vec3::zeros());
        for a in 0..3 {
            let lo = x[a] - self.b.min[a];
            let hi = self.b.max[a] - x[a];
            let mut n = Vec3::zeros();
            if lo < best.0 {
                n[a] = 1.0;
                best = (lo, n);
            }
            if !(self.outlet && a == 0) && hi < best.0 {
                let mut n = Vec3::zeros();
                n[a] = -1.0;
                best = (hi, n);
            }
        }
        best
    }
    fn exit(&self, x: &Vec3) -> Exit {
        let out = self.b.max.x - x.x;
        if self.outlet && out < 0.0 {
            Exit::Outlet { patch: OUTLET }
        } else {
            Exit::Inside { clearance_m: if self.outlet { out } else { f64::INFINITY } }
        }
    }
}

fn mm_box() -> Aabb {
    Aabb::new(Vec3::zeros(), Vec3::new(1e-3, 1e-3, 1e-3))
}

#[test]
fn terminal_velocity_matches_stokes() {
    let p = lactose_3um(TAU_3UM_S / 2.0, Dispersion::None, true);
    let tau = p.stokes_relaxation_time_s();
    assert!((tau / 41.735e-6 - 1.0).abs() < 1e-4, "tau_St {tau}");
    assert!((tau / TAU_3UM_S - 1.0).abs() < 1e-12);
    let still = Uniform { u: Vec3::zeros(), k: 0.0, omega: 0.0 };
    let mut set = TracerSet::new(1);
    set.release(&[Vec3::zeros()], 0.0);
    let mut stepper = TracerStepper::new(p);
    // One step of exactly tau from rest: v = v_t (1 - 1/e).
    let p_one = TracerParams { dt_s: tau, ..p };
    TracerStepper::new(p_one).step(&mut set, &still, &Unbounded, 0.0, tau).unwrap();
    let v_stokes = G * TAU_3UM_S;
    let after_tau = -set.velocity[0].z / (v_stokes * (1.0 - (-1.0f64).exp()));
    // Then 100 tau more.
    stepper.step(&mut set, &still, &Unbounded, tau, 100.0 * tau).unwrap();
    let ratio = -set.velocity[0].z / v_stokes;
    eprintln!(
        "tau_St {tau:.6e} s, v_t {:.6e} m/s (Stokes {v_stokes:.6e}), v_t/Stokes {ratio:.6}, v(tau)/(v_t(1-1/e)) {after_tau:.6}",
        -set.velocity[0].z
    );
    assert!((ratio - 1.0).abs() < 0.01, "terminal velocity / Stokes = {ratio}");
    assert!((after_tau - 1.0).abs() < 0.01, "v(tau) / (v_t (1 - 1/e)) = {after_tau}");
    assert!(set.velocity[0].x == 0.0 && set.velocity[0].y == 0.0);
}

#[test]
fn uniform_flow_relaxation_is_exponential_without_overshoot() {
    let u = 1e-3;
    let flow = Uniform { u: Vec3::new(u, 0.0, 0.0), k: 0.0, omega: 0.0 };
    let mut worst: f64 = 0.0;
    for (label, step_over_tau, sub_over_tau) in
        [("tau/10", 0.1, 0.1), ("tau", 1.0, 1.0), ("10 tau", 10.0, 10.0), ("10 tau in tau/10 sub-steps", 10.0, 0.1)]
    {
        let p = lactose_3um(sub_over_tau * TAU_3UM_S, Dispersion::None, false);
        let mut stepper = TracerStepper::new(p);
        let mut set = TracerSet::new(1);
        set.release(&[Vec3::zeros()], 0.0);
        let dt = step_over_tau * TAU_3UM_S;
        let mut t = 0.0;
        let mut prev = 0.0;
        let mut case_worst: f64 = 0.0;
        while t < 20.0 * TAU_3UM_S * (1.0 - 1e-9) {
            stepper.step(&mut set, &flow, &Unbounded, t, dt).unwrap();
            t += dt;
            let v = set.velocity[0].x;
            let slip = (u - v) / u;
            let err = (slip - (-t / TAU_3UM_S).exp()).abs();
            case_worst = case_worst.max(err);
            assert!(v <= u, "{label}: overshoot, v = {v} > u = {u} at t = {t}");
            assert!(v >= prev, "{label}: not monotone at t = {t}");
            prev = v;
        }
        eprintln!("{label}: max |slip/slip0 - exp(-t/tau)| = {case_worst:.3e}");
        worst = worst.max(case_worst);
    }
    assert!(worst < 1e-3, "max deviation from exp(-t/tau) {worst}");
}

#[test]
fn dispersion_variance_and_mean_square_displacement_follow_taylor() {
    let (k, omega) = (1.0, 1000.0);
    let t_e = 1.0 / (BETA_STAR * omega);
    let sigma2 = 2.0 * k / 3.0;
    let flow = Uniform { u: Vec3::zeros(), k, omega };
    let p = lactose_3um(1e-4, Dispersion::GosmanIoannides, false);
    let mut stepper = TracerStepper::new(p);
    let n = 4000;
    let mut set = TracerSet::new(7);
    set.release(&vec![Vec3::zeros(); n], 0.0);
    let dt = t_e / 10.0;
    let (mut sum_v2, mut sum_up2, mut samples) = (0.0, 0.0, 0usize);
    let msd_at = |set: &TracerSet| set.position.iter().map(|x| x.norm_squared()).sum::<f64>() / (3 * set.len()) as f64;
    let mut msd_10 = 0.0;
    for step in 1..=200 {
        stepper.step(&mut set, &flow, &Unbounded, (step - 1) as f64 * dt, dt).unwrap();
        if step % 20 == 5 {
            // Mid-eddy: t = (2m + 1/2) T_e.
            sum_v2 += set.velocity.iter().map(|v| v.norm_squared()).sum::<f64>();
            sum_up2 += set.fluctuation.iter().map(|v| v.norm_squared()).sum::<f64>();
            samples += 3 * n;
        }
        if step == 100 {
            msd_10 = msd_at(&set);
        }
    }
    let t = 200.0 * dt;
    let msd = msd_at(&set);
    let var_v = sum_v2 / samples as f64 / sigma2;
    let var_up = sum_up2 / samples as f64 / sigma2;
    let t_l = t_e / 2.0;
    let msd_ratio = msd / (2.0 * sigma2 * t_l * t);
    let slope_ratio = (msd - msd_10) / (0.5 * t) / (2.0 * sigma2 * t_l);
    eprintln!(
        "T_e {t_e:.5e} s: var(v)/(2k/3) {var_v:.4}, var(u')/(2k/3) {var_up:.4}, MSD(20 T_e)/(2 (2k/3) T_L t) {msd_ratio:.4}, slope 10-20 T_e / (2 (2k/3) T_L) {slope_ratio:.4}"
    );
    assert!((var_v - 1.0).abs() < 0.03, "velocity variance / (2k/3) = {var_v}");
    assert!((msd_ratio - 1.0).abs() < 0.05, "MSD / (2 (2k/3) T_L t) = {msd_ratio}");
}

#[test]
fn rebound_normal_speed_is_e_times_and_tangential_follows_coulomb() {
    let n = Vec3::z();
    // Sliding: |v_t| = 3 > mu (1 + e) |v_n| = 0.5 * 1.5 * 2 = 1.5.
    let v = rebound(Vec3::new(3.0, 0.0, -2.0), &n, 0.5, 0.5);
    assert_eq!(v, Vec3::new(1.5, 0.0, 1.0));
    // Sticking: |v_t| = 1 <= 1.5.
    let v = rebound(Vec3::new(0.6, -0.8, -2.0), &n, 0.5, 0.5);
    assert_eq!(v, Vec3::new(0.0, 0.0, 1.0));
    // Leaving: unchanged.
    assert_eq!(rebound(Vec3::new(1.0, 0.0, 2.0), &n, 0.5, 0.5), Vec3::new(1.0, 0.0, 2.0));

    // Through the stage: a heavy tracer (tau ~ 1e4 s, ballistic) hitting the floor z = 0.
    let mut p = lactose_3um(1e-6, Dispersion::None, false);
    p.density_kg_m3 = 1e12;
    let mut set = TracerSet::new(1);
    set.release_with_velocity(&[Vec3::new(0.0, 0.0, 10e-6)], Vec3::new(3.0, 0.0, -2.0), 0.0);
    let flow = Uniform { u: Vec3::zeros(), k: 0.0, omega: 0.0 };
    let report = TracerStepper::new(p).step(&mut set, &flow, &Floor, 0.0, 10e-6).unwrap();
    let v = set.velocity[0];
    eprintln!("impact through the stage: v after {v:?}, impacts {}", report.impacts);
    assert_eq!(report.impacts, 1);
    assert!((v.z / (0.5 * 2.0) - 1.0).abs() < 1e-6, "normal {}", v.z);
    assert!((v.x / 1.5 - 1.0).abs() < 1e-6, "tangential {}", v.x);
    assert!(set.position[0].z >= 1.5e-6);

    // Energy never grows, normal ratio exactly e, over 1e5 random impacts.
    let mut rng = SplitMix64::new(3);
    let mut u = || 2.0 * rng.next_f64() - 1.0;
    let mut worst_gain: f64 = 0.0;
    for _ in 0..100_000 {
        let n = Vec3::new(u(), u(), u()).normalize();
        let mut v = Vec3::new(u(), u(), u()) * 10.0;
        if v.dot(&n) > 0.0 {
            v -= 2.0 * v.dot(&n) * n;
        }
        let (e, mu) = (0.5 * (u() + 1.0), 0.5 * (u() + 1.0));
        let w = rebound(v, &n, e, mu);
        worst_gain = worst_gain.max(w.norm_squared() / v.norm_squared() - 1.0);
        assert!((w.dot(&n) + e * v.dot(&n)).abs() <= 1e-12 * v.norm(), "normal: {} vs {}", w.dot(&n), -e * v.dot(&n));
    }
    eprintln!("largest relative kinetic-energy change at an impact over 1e5: {worst_gain:.3e}");
    assert!(worst_gain <= 1e-15);
}

#[test]
fn no_tracer_ends_inside_a_wall_of_a_closed_box() {
    let b = mm_box();
    let domain = BoxDomain { b, outlet: false };
    let flow = Swirl { speed: 20.0, length: 1e-3, k: 5.0, omega: 2000.0 };
    let p = lactose_3um(5e-6, Dispersion::GosmanIoannides, true);
    let r = 0.5 * p.diameter_m;
    let mut stepper = TracerStepper::new(p);
    let mut set = TracerSet::new(11);
    let points = sample_uniform_in(|x| domain.wall(x).0 > r, &b, 1000, 5).unwrap();
    set.release(&points, 0.0);
    let (mut impacts, mut steps, mut nearest) = (0u64, 0usize, f64::INFINITY);
    let dt = 25e-6;
    while impacts < 100_000 && steps < 20_000 {
        let rep = stepper.step(&mut set, &flow, &domain, steps as f64 * dt, dt).unwrap();
        impacts += rep.impacts;
        steps += 1;
        for x in &set.position {
            let d = domain.wall(x).0;
            nearest = nearest.min(d);
            assert!(d >= r * (1.0 - 1e-9), "tracer at {x:?} is {d} from a wall (radius {r})");
        }
        assert_eq!(set.len(), 1000);
    }
    eprintln!("{impacts} impacts in {steps} steps of 25 us; nearest centre to a wall {:.6} r", nearest / r);
    assert!(impacts >= 100_000);
}

fn channel_run(seed: u64) -> TracerSet {
    channel_run_split(seed, None)
}

/// The channel run; with `split`, the set is encoded (postcard, as the checkpoints) after that
/// many steps and the run goes on from the decoded copy.
fn channel_run_split(seed: u64, split: Option<usize>) -> TracerSet {
    let b = Aabb::new(Vec3::zeros(), Vec3::new(4e-3, 1e-3, 1e-3));
    let domain = BoxDomain { b, outlet: true };
    let flow = Swirl { speed: 5.0, length: 1e-3, k: 2.0, omega: 3000.0 };
    let mut stepper = TracerStepper::new(lactose_3um(5e-6, Dispersion::GosmanIoannides, true));
    let mut set = TracerSet::new(seed);
    let cup = Aabb::new(Vec3::new(0.1e-3, 0.1e-3, 0.1e-3), Vec3::new(0.9e-3, 0.9e-3, 0.9e-3));
    set.release(&sample_uniform_in(|_| true, &cup, 500, seed).unwrap(), 0.0);
    let dt = 25e-6;
    for s in 0..400 {
        if split == Some(s) {
            set = postcard::from_bytes(&postcard::to_stdvec(&set).unwrap()).unwrap();
            stepper = TracerStepper::new(stepper.params);
        }
        stepper.step(&mut set, &flow, &domain, s as f64 * dt, dt).unwrap();
        let c = set.counts();
        assert_eq!(c.released, c.in_device + c.emitted + c.lost);
    }
    set
}

#[test]
fn results_do_not_depend_on_thread_count() {
    let run = |threads| rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(|| channel_run(42));
    let (a, b) = (run(1), run(2));
    let bits = |s: &TracerSet| -> Vec<u64> {
        s.position.iter().chain(&s.velocity).chain(&s.fluctuation).flat_map(|v| v.iter().map(|c| c.to_bits()).collect::<Vec<_>>()).collect()
    };
    let c = a.counts();
    eprintln!("channel: {c:?}");
    assert!(c.emitted > 0 && c.in_device > 0, "the test should see both emitted and remaining tracers: {c:?}");
    assert_eq!(a.id, b.id);
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(a.departed, b.departed);
    assert_eq!(a, b);
}

/// State apart from workspace: save -> restore -> step gives bitwise the run that did not stop.
#[test]
fn save_restore_step_gives_identical_tracks() {
    assert_eq!(channel_run_split(9, Some(150)), channel_run_split(9, None));
}

#[test]
fn emission_summary_from_the_emission_times() {
    let mut set = TracerSet::new(1);
    set.release(&vec![Vec3::zeros(); 10], 0.0);
    // Emitted at 1.2, 1.5, 1.7, 3.1, 3.3 ms; one lost; four remain.
    let times = [1.2e-3, 1.5e-3, 1.7e-3, 3.1e-3, 3.3e-3];
    let mut leaving: Vec<(usize, Departure)> = times
        .iter()
        .enumerate()
        .map(|(i, &t)| {
            (
                i,
                Departure {
                    id: i as TracerId,
                    fate: Fate::Emitted { time_s: t, patch: OUTLET },
                    position: Vec3::zeros(),
                    velocity: Vec3::zeros(),
                },
            )
        })
        .collect();
    leaving.push((
        5,
        Departure {
            id: 5,
            fate: Fate::Lost { time_s: 2e-3, patch: Some(0), reason: LossReason::Inlet },
            position: Vec3::zeros(),
            velocity: Vec3::zeros(),
        },
    ));
    set.depart(&leaving);
    let s = set.emission_summary(EMISSION_BIN_WIDTH_S);
    assert_eq!(s.counts, Counts { released: 10, in_device: 4, emitted: 5, lost: 1 });
    assert_eq!(s.peak_time_s, Some(1.5e-3));
    assert_eq!((s.t10_s, s.t50_s, s.t90_s), (Some(1.2e-3), Some(3.3e-3), None));
    assert_eq!(set.fate(2), Some(Fate::Emitted { time_s: 1.7e-3, patch: OUTLET }));
    assert_eq!(set.fate(7), Some(Fate::InDevice));
    assert_eq!(set.fate(10), None);
    assert_eq!(set.take_interval(2e-3).emitted, 5);
    assert_eq!(set.take_interval(3e-3).emitted, 0);
}

#[test]
fn grid_flow_reads_face_velocity_and_cell_turbulence() {
    use crate::fluid::{FluidDomain, FluidState, TurbulenceState};
    let domain = FluidDomain::new_box([4, 4, 4], 1e-3, Vec3::zeros());
    let mut state = FluidState::at_rest(&domain);
    state.u_face_x.iter_mut().for_each(|u| *u = 2.0);
    let mut turb = TurbulenceState::uniform(&domain, 3.0, 400.0);
    let i = domain.cell_index(1, 2, 3);
    turb.k_cell_m2_s2[i] = 7.0;
    let flow = GridFlow { domain: &domain, state: &state, turbulence: Some(&turb) };
    let x = Vec3::new(1.5e-3, 2.5e-3, 3.2e-3);
    assert_eq!(flow.velocity(&x), Vec3::new(2.0, 0.0, 0.0));
    assert_eq!(flow.k_omega(&x), (7.0, 400.0));
    assert_eq!(GridFlow { turbulence: None, ..flow }.k_omega(&x), (0.0, 0.0));
}

/// Eddy interaction time: `T_e = 1 / (beta* omega)` for a tracer trapped in its eddy; for a
/// heavy, fast particle the Gosman-Ioannides crossing time `-tau ln(1 - L_e / (tau s0))`,
/// tending to `L_e / s0` when `tau s0 >> L_e`. Values by hand for k = 1, omega = 1000:
/// `T_e` = 11.111 ms, `L_e` = 0.16432 / 90 = 1.8258 mm. Exact to round-off (closed forms).
#[test]
fn eddy_interaction_time_is_lifetime_or_gosman_ioannides_crossing() {
    let fine = lactose_3um(5e-6, Dispersion::GosmanIoannides, false);
    let t_e = 1.0 / 90.0;
    let l_e = 0.16432 / 90.0;
    assert!((fine.eddy_interaction_time_s(1.0, 1000.0, 2.0) / t_e - 1.0).abs() < 1e-12);
    // 100 um at 1525 kg/m^3: tau_St = 46.4 ms; at 20 m/s Re = 127, f = 1 + 0.15 Re^0.687.
    let heavy = TracerParams { diameter_m: 100e-6, ..fine };
    let s0 = 20.0;
    let re = 1.16 * 100e-6 * s0 / 18.27e-6;
    let tau = 1525.0 * 1e-8 / (18.0 * 18.27e-6) / (1.0 + 0.15 * f64::powf(re, 0.687));
    let expected = -tau * (1.0 - l_e / (tau * s0)).ln();
    let got = heavy.eddy_interaction_time_s(1.0, 1000.0, s0);
    eprintln!("heavy: t_int {got:.6e} s (hand {expected:.6e}, L_e/s0 {:.6e}, T_e {t_e:.6e})", l_e / s0);
    assert!((got / expected - 1.0).abs() < 1e-12);
    assert!(got < t_e && got > l_e / s0 && got < 1.1 * l_e / s0);
}

/// Cost of the stage (not a law; run by hand with `--ignored`): 1000 tracers in the test rig's
/// cup, fluid steps of 25 us (5 sub-steps of 5 us) on a box grid of ~53k cells, uniform
/// +y flow of 5 m/s with k = 20 m^2/s^2, omega = 5000 /s, the rig's exact walls.
#[test]
#[ignore]
fn bench_tracer_step_in_the_rig() {
    use crate::dem::WallSdf;
    use crate::fluid::{FluidDomain, FluidState, TurbulenceState};
    use crate::geometry::GeometryConfig;
    use std::sync::Arc;
    let device = Arc::new(crate::geometry::build(&GeometryConfig::default(), std::path::Path::new(".")).unwrap());
    let p = TracerParams::from_case(&crate::case::FinesConfig::default(), &crate::case::FluidConfig::default(), Vec3::new(0.0, 0.0, -G));
    let walls = crate::sim::DeviceWalls::exact(device.clone(), 0.5 * p.diameter_m);
    let domain = DeviceDomain::new(&*device, &walls);
    let b = device.domain;
    let size = b.max - b.min;
    let h = (size.x * size.y * size.z / 53_000.0).cbrt();
    let n = [0, 1, 2].map(|a| (size[a] / h).ceil() as usize);
    let grid = FluidDomain::new_box(n, h, b.min);
    let mut state = FluidState::at_rest(&grid);
    state.v_face_y.iter_mut().for_each(|v| *v = 5.0);
    let turb = TurbulenceState::uniform(&grid, 20.0, 5000.0);
    let flow = GridFlow { domain: &grid, state: &state, turbulence: Some(&turb) };
    let rig = device.rig.clone().unwrap();
    let cup =
        Aabb::new(Vec3::new(-rig.cup_radius_m, -rig.cup_depth_m, -rig.cup_radius_m), Vec3::new(rig.cup_radius_m, 0.0, rig.cup_radius_m));
    let r = 0.5 * p.diameter_m;
    let points = sample_uniform_in(|x| device.fluid(x).distance_m < -r && walls.distance_and_normal(x).0 > r, &cup, 1000, 1).unwrap();
    let mut set = TracerSet::new(1);
    set.release(&points, 0.0);
    let mut stepper = TracerStepper::new(p);
    let dt = 25e-6;
    let steps = 2000;
    let start = std::time::Instant::now();
    let (mut checks, mut impacts) = (0, 0);
    for s in 0..steps {
        let rep = stepper.step(&mut set, &flow, &domain, s as f64 * dt, dt).unwrap();
        checks += rep.boundary_checks;
        impacts += rep.impacts;
    }
    let per_step_ms = start.elapsed().as_secs_f64() * 1e3 / steps as f64;
    let c = set.counts();
    let inlet = set.departed.iter().filter(|d| matches!(d.fate, Fate::Lost { reason: LossReason::Inlet, .. })).count();
    eprintln!("lost through an inlet: {inlet} of {}", c.lost);
    // The same tracers without walls: the cost of the flow look-ups and the integration alone.
    let mut free = TracerSet::new(1);
    free.release(&points, 0.0);
    let start = std::time::Instant::now();
    for s in 0..steps {
        stepper.step(&mut free, &flow, &Unbounded, s as f64 * dt, dt).unwrap();
    }
    eprintln!("without walls: {:.3} ms per step", start.elapsed().as_secs_f64() * 1e3 / steps as f64);
    eprintln!(
        "grid {n:?} ({} cells), {per_step_ms:.3} ms per 25 us fluid step with {} threads; checks per tracer sub-step {:.3}, impacts {impacts}, {c:?}",
        grid.n_cells_total(),
        rayon::current_num_threads(),
        checks as f64 / (steps as f64 * 5.0 * 1000.0)
    );
}
