//! The Tracers stage of a scene: the fines (`crate::tracers`) in the run's device, stepped after
//! each fluid step with the flow of that step frozen.
//!
//! ## Release
//! `fines.count` tracers at the instant the powder is exposed (the dose protector's opening, or
//! t = 0 without one: the event the carriers use), at rest. Where: **on the carriers' surfaces**,
//! each at a random carrier (uniform by number) and a uniform random direction, one fine
//! diameter outside its surface, since the fines of the paper are the drug particles stuck to
//! the carriers that the air strips off. A point in a wall (within a fine radius) is drawn again.
//! A scene without carriers releases them uniformly in the test rig's cup (`tracers::sample_uniform_in`);
//! an STL device without carriers has no cup to release in and is refused.
//!
//! ## Walls
//! The exact device SDF, the same body as the exit test (`Device::fluid`). Not the carriers'
//! sampled grid over the cup: its trilinear interpolation (25 um nodes) misplaces a wall by a few
//! um near the cup's edges, more than a fine's 1.5 um radius, so fines crossed the walls there
//! and were counted lost through a wall (207 of 1000 in the first 26 ms after release on the
//! 60/0.3 case, `dpisim run cases/nexthaler_60lpm_0.3s.toml`, 2026-12-25).

use std::sync::Arc;

use crate::Vec3;
use crate::case::Case;
use crate::dem::SplitMix64;
use crate::geometry::Device;
use crate::tracers::{self, DeviceDomain, GridFlow, TracerParams, TracerSet, TracerStepper};

use super::{DemScene, DeviceWalls, FluidScene, SimError};

/// Most draws per fine for a release point outside the walls.
const MAX_RELEASE_ATTEMPTS: usize = 1000;

/// The fines of a scene.
pub struct TracerScene {
    pub set: TracerSet,
    stepper: TracerStepper,
    walls: Option<Arc<DeviceWalls>>,
    count: usize,
    /// When the fines were released, s.
    pub released_at_s: Option<f64>,
    /// The k the fines feel over the run and over the output interval (for the series row).
    k_felt: ResidenceMean,
    interval_k_felt: ResidenceMean,
    pub impacts: u64,
    pub wall_time_s: f64,
}

/// A mean weighted by residence: the sum of (value) x (fines in the device) x dt over fluid
/// steps, and of (fines in the device) x dt (fine-seconds).
#[derive(Debug, Clone, Copy, Default)]
struct ResidenceMean {
    weighted_sum: f64,
    fine_seconds: f64,
}

impl ResidenceMean {
    fn add(&mut self, value: f64, fine_seconds: f64) {
        self.weighted_sum += value * fine_seconds;
        self.fine_seconds += fine_seconds;
    }

    /// None before any fine-second.
    fn mean(&self) -> Option<f64> {
        (self.fine_seconds > 0.0).then(|| self.weighted_sum / self.fine_seconds)
    }
}

impl TracerScene {
    pub fn new(case: &Case) -> Self {
        let params = TracerParams::from_case(&case.fines, &case.fluid, case.carriers.gravity());
        Self {
            set: TracerSet::new(case.case.seed),
            stepper: TracerStepper::new(params),
            walls: None,
            count: case.fines.count as usize,
            released_at_s: None,
            k_felt: ResidenceMean::default(),
            interval_k_felt: ResidenceMean::default(),
            impacts: 0,
            wall_time_s: 0.0,
        }
    }

    /// Releases the fines at `time_s` (module doc) if they are not out yet.
    pub fn release(&mut self, time_s: f64, device: &Arc<Device>, dem: Option<&DemScene>, seed: u64) -> Result<(), SimError> {
        if self.released_at_s.is_some() {
            return Ok(());
        }
        let r = 0.5 * self.stepper.params.diameter_m;
        let walls = Arc::new(DeviceWalls::exact(device.clone(), 4.0 * r));
        let points = match dem.filter(|d| !d.state.particles.is_empty()) {
            Some(d) => on_carriers(d, &walls, self.count, r, seed)?,
            None => {
                let rig = device.rig.as_ref().ok_or_else(|| {
                    SimError::Tracers("fines without carriers are released in the test rig's cup; this device has none".into())
                })?;
                let (rc, dc) = (rig.cup_radius_m, rig.cup_depth_m);
                let inside = |p: &Vec3| p.y < 0.0 && p.x * p.x + p.z * p.z < (rc - r).powi(2) && p.y > -dc + r;
                let bbox = crate::geometry::Aabb::new(Vec3::new(-rc, -dc, -rc), Vec3::new(rc, 0.0, rc));
                tracers::sample_uniform_in(inside, &bbox, self.count, seed).map_err(|e| SimError::Tracers(e.to_string()))?
            }
        };
        self.set.release(&points, time_s);
        self.walls = Some(walls);
        self.released_at_s = Some(time_s);
        Ok(())
    }

    /// The fines over the fluid step that ended at the fluid's time, `dt_s` long.
    pub fn step(&mut self, fluid: &FluidScene, device: &Device, dt_s: f64) -> Result<(), SimError> {
        let Some(walls) = self.walls.as_deref() else { return Ok(()) };
        if self.set.is_empty() {
            return Ok(());
        }
        let started = std::time::Instant::now();
        let flow = GridFlow { domain: fluid.solver.domain(), state: &fluid.state, turbulence: fluid.turbulence.as_ref().map(|t| &t.state) };
        let domain = DeviceDomain::new(device, walls);
        let t0 = fluid.state.time_s - dt_s;
        let weight = self.set.len() as f64 * dt_s;
        let report = self.stepper.step(&mut self.set, &flow, &domain, t0, dt_s).map_err(|e| SimError::Tracers(e.to_string()))?;
        self.impacts += report.impacts;
        if let Some(k) = report.mean_k_m2_s2 {
            self.k_felt.add(k, weight);
            self.interval_k_felt.add(k, weight);
        }
        self.wall_time_s += started.elapsed().as_secs_f64();
        Ok(())
    }

    /// The fines' diameter, m.
    pub fn diameter_m(&self) -> f64 {
        self.stepper.params.diameter_m
    }

    /// The series.csv columns of the fines.
    pub const SERIES_COLUMNS: [&'static str; 5] =
        ["fines_in_device", "fines_emitted", "fines_lost", "fines_emitted_in_interval", "fines_mean_k_m2_s2"];

    /// The row at the end of an output interval (the interval's emitted count and the mean k at
    /// the fines over its fluid steps, weighted by fines x dt; 0 without fines in the device).
    pub fn series_row(&mut self, time_s: f64) -> Vec<f64> {
        let c = self.set.counts();
        let i = self.set.take_interval(time_s);
        let k = std::mem::take(&mut self.interval_k_felt).mean().unwrap_or(0.0);
        vec![c.in_device as f64, c.emitted as f64, c.lost as f64, i.emitted as f64, k]
    }

    /// The summary.json keys of the fines.
    pub fn fill_summary(&self, s: &mut crate::io::Summary) {
        let e = self.set.emission_summary(tracers::EMISSION_BIN_WIDTH_S);
        let or_null = |t: Option<f64>| t.map_or(serde_json::Value::Null, Into::into);
        let since_release = |t: Option<f64>| or_null(t.zip(self.released_at_s).map(|(t, r)| t - r));
        s.set("fines_released", e.counts.released);
        s.set("fines_in_device", e.counts.in_device);
        s.set("fines_emitted", e.counts.emitted);
        s.set("fines_lost", e.counts.lost);
        let mut by_reason = serde_json::Map::new();
        for d in &self.set.departed {
            if let tracers::Fate::Lost { reason, .. } = d.fate {
                let n = by_reason.entry(format!("{reason:?}").to_lowercase()).or_insert(serde_json::Value::from(0u64));
                *n = (n.as_u64().unwrap_or(0) + 1).into();
            }
        }
        s.set("fines_lost_by_reason", serde_json::Value::Object(by_reason));
        s.set("fines_release_time_s", or_null(self.released_at_s));
        s.set("fines_emission_bin_width_s", e.bin_width_s);
        s.set("fines_peak_time_s", or_null(e.peak_time_s));
        s.set("fines_peak_time_after_release_s", since_release(e.peak_time_s));
        s.set("fines_time_to_10_percent_emitted_s", or_null(e.t10_s));
        s.set("fines_time_to_50_percent_emitted_s", or_null(e.t50_s));
        s.set("fines_time_to_90_percent_emitted_s", or_null(e.t90_s));
        // The mean k a fine feels over its residence (the paper's Fig. 9 averaged over the
        // fines' time in the device): each fine-second counts once, so the last few fines that
        // linger in a corner weigh as little as they are few.
        s.set("fines_mean_k_m2_s2", self.k_felt.mean().map_or(serde_json::Value::Null, Into::into));
        s.set("fines_wall_impacts", self.impacts);
        s.set("tracers_wall_time_s", self.wall_time_s);
    }
}

/// `n` points one fine diameter outside the surfaces of random carriers, in the fluid.
fn on_carriers(dem: &DemScene, walls: &DeviceWalls, n: usize, r: f64, seed: u64) -> Result<Vec<Vec3>, SimError> {
    use crate::dem::WallSdf;
    let p = &dem.state.particles;
    let mut rng = SplitMix64::new(seed ^ 0x6669_6e65_735f_7265); // "fines_re": a stream of its own
    let mut points = Vec::with_capacity(n);
    for k in 0..n {
        let found = (0..MAX_RELEASE_ATTEMPTS).find_map(|_| {
            let i = ((rng.next_f64() * p.len() as f64) as usize).min(p.len() - 1);
            // uniform direction: z uniform in [-1, 1], azimuth uniform
            let z = 2.0 * rng.next_f64() - 1.0;
            let phi = std::f64::consts::TAU * rng.next_f64();
            let s = (1.0 - z * z).sqrt();
            let x = p.position[i] + Vec3::new(s * phi.cos(), s * phi.sin(), z) * (p.radius[i] + 2.0 * r);
            (walls.distance_and_normal(&x).0 > 2.0 * r).then_some(x)
        });
        points.push(found.ok_or_else(|| SimError::Tracers(format!("no release point in the fluid for fine {k} after {MAX_RELEASE_ATTEMPTS} draws")))?);
    }
    Ok(points)
}
