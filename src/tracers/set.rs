//! The tracers' state: active tracers as a struct of arrays with stable ids, and the departures.

use serde::{Deserialize, Serialize};

use crate::Vec3;
use crate::dem::SplitMix64;
use crate::geometry::{Aabb, PatchId};

/// Stable id of a tracer: its release order, from 0.
pub type TracerId = u32;

/// Bin width of the outlet emission histogram of [`TracerSet::emission_summary`], s (1 ms: the
/// paper's Figure 11 resolves peaks at 35 and 65 ms with emissions over ~100 ms).
pub const EMISSION_BIN_WIDTH_S: f64 = 1e-3;

/// Why a tracer left the domain other than through an outlet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LossReason {
    /// Through an inlet patch.
    Inlet,
    /// Through a wall (or a domain-box face labelled wall).
    Wall,
    /// Its position or velocity became non-finite.
    NonFinite,
    /// Through a patch the device does not list.
    Unknown,
}

/// Where a tracer is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Fate {
    InDevice,
    /// Left through an outlet patch at the end of the sub-step `time_s`.
    Emitted {
        time_s: f64,
        patch: PatchId,
    },
    /// Left any other way (`patch` where the domain names one).
    Lost {
        time_s: f64,
        patch: Option<PatchId>,
        reason: LossReason,
    },
}

impl Fate {
    /// When it left the device (`None` while in it), s.
    pub fn time_s(&self) -> Option<f64> {
        match *self {
            Fate::InDevice => None,
            Fate::Emitted { time_s, .. } | Fate::Lost { time_s, .. } => Some(time_s),
        }
    }
}

/// A tracer that left the domain, as last seen (outside).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Departure {
    pub id: TracerId,
    pub fate: Fate,
    pub position: Vec3,
    pub velocity: Vec3,
}

/// Counts of the tracers; `released = in_device + emitted + lost` always.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct Counts {
    pub released: u64,
    pub in_device: u64,
    pub emitted: u64,
    pub lost: u64,
}

/// What one output interval emitted.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct TracerInterval {
    pub emitted: u64,
    /// Length of the interval, s.
    pub length_s: f64,
}

/// Emission statistics from the emission times (absolute simulation times, s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EmissionSummary {
    pub counts: Counts,
    /// Bin width of the histogram, s.
    pub bin_width_s: f64,
    /// Centre of the fullest bin of the emission histogram (bins `[j w, (j + 1) w)`; the
    /// earliest on a tie); `None` before the first emission.
    pub peak_time_s: Option<f64>,
    /// Time at which 10, 50, 90 % of the *released* tracers had been emitted (`None` until then).
    pub t10_s: Option<f64>,
    pub t50_s: Option<f64>,
    pub t90_s: Option<f64>,
}

/// The tracers' state (module doc of [`crate::tracers`]). Active tracers are stored in release
/// order; a departed one is removed from the arrays (order kept) and kept in `departed`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TracerSet {
    /// The case seed; tracer `id` draws from the stream seeded by `stream_seed(seed, id)`.
    pub seed: u64,
    pub id: Vec<TracerId>,
    pub position: Vec<Vec3>,
    pub velocity: Vec<Vec3>,
    /// Current eddy fluctuation u', m/s.
    pub fluctuation: Vec<Vec3>,
    /// Time left in the current eddy, s (<= 0: draw a new one).
    pub eddy_time_left_s: Vec<f64>,
    pub rng: Vec<SplitMix64>,
    pub release_time_s: Vec<f64>,
    /// Boundary-check caches (module doc): the point of the last wall check and `d - r` there;
    /// the point of the last exit check and the distance to the domain boundary there. Caches
    /// only: resetting a clearance to `-inf` changes no result.
    pub wall_checked_at: Vec<Vec3>,
    pub wall_clearance_m: Vec<f64>,
    pub exit_checked_at: Vec<Vec3>,
    pub exit_clearance_m: Vec<f64>,
    /// Every departure, in order.
    pub departed: Vec<Departure>,
    pub emitted: u64,
    pub lost: u64,
    next_id: TracerId,
    interval_start_s: f64,
    interval_start_emitted: u64,
}

/// Why [`sample_uniform_in`] gave up.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReleaseError {
    #[error("only {found} of {wanted} points found inside the region in {attempts} attempts")]
    RegionTooSmall { wanted: usize, found: usize, attempts: u64 },
}

/// The seed of tracer `id`'s stream: two SplitMix64 outputs apart, so that nearby ids and seeds
/// give unrelated streams.
fn stream_seed(seed: u64, id: TracerId) -> u64 {
    let mut a = SplitMix64::new(seed);
    let s = a.next_u64() ^ (id as u64).wrapping_mul(0xD1B5_4A32_D192_ED03);
    SplitMix64::new(s).next_u64()
}

impl TracerSet {
    pub fn new(seed: u64) -> Self {
        Self {
            seed,
            id: Vec::new(),
            position: Vec::new(),
            velocity: Vec::new(),
            fluctuation: Vec::new(),
            eddy_time_left_s: Vec::new(),
            rng: Vec::new(),
            release_time_s: Vec::new(),
            wall_checked_at: Vec::new(),
            wall_clearance_m: Vec::new(),
            exit_checked_at: Vec::new(),
            exit_clearance_m: Vec::new(),
            departed: Vec::new(),
            emitted: 0,
            lost: 0,
            next_id: 0,
            interval_start_s: 0.0,
            interval_start_emitted: 0,
        }
    }

    /// Number of active tracers (in the device).
    pub fn len(&self) -> usize {
        self.id.len()
    }

    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }

    /// Releases one tracer at rest at each point at `time_s`; returns their ids.
    pub fn release(&mut self, points: &[Vec3], time_s: f64) -> std::ops::Range<TracerId> {
        self.release_with_velocity(points, Vec3::zeros(), time_s)
    }

    /// As [`TracerSet::release`] with an initial velocity.
    pub fn release_with_velocity(&mut self, points: &[Vec3], velocity: Vec3, time_s: f64) -> std::ops::Range<TracerId> {
        let first = self.next_id;
        for p in points {
            let id = self.next_id;
            self.next_id += 1;
            self.id.push(id);
            self.position.push(*p);
            self.velocity.push(velocity);
            self.fluctuation.push(Vec3::zeros());
            self.eddy_time_left_s.push(0.0);
            self.rng.push(SplitMix64::new(stream_seed(self.seed, id)));
            self.release_time_s.push(time_s);
            self.wall_checked_at.push(*p);
            self.wall_clearance_m.push(f64::NEG_INFINITY);
            self.exit_checked_at.push(*p);
            self.exit_clearance_m.push(f64::NEG_INFINITY);
        }
        first..self.next_id
    }

    pub fn counts(&self) -> Counts {
        Counts { released: self.next_id as u64, in_device: self.len() as u64, emitted: self.emitted, lost: self.lost }
    }

    /// The fate of tracer `id` (`None` if never released).
    pub fn fate(&self, id: TracerId) -> Option<Fate> {
        if id >= self.next_id {
            return None;
        }
        if self.id.binary_search(&id).is_ok() {
            return Some(Fate::InDevice);
        }
        self.departed.iter().find(|d| d.id == id).map(|d| d.fate)
    }

    /// Removes the active tracers at the given storage indices (increasing) and records them.
    pub(crate) fn depart(&mut self, leaving: &[(usize, Departure)]) {
        if leaving.is_empty() {
            return;
        }
        let mut keep = vec![true; self.len()];
        for (i, d) in leaving {
            keep[*i] = false;
            match d.fate {
                Fate::Emitted { .. } => self.emitted += 1,
                Fate::Lost { .. } => self.lost += 1,
                Fate::InDevice => unreachable!("a departure is emitted or lost"),
            }
            self.departed.push(*d);
        }
        fn retain<T>(v: &mut Vec<T>, keep: &[bool]) {
            let mut i = 0;
            v.retain(|_| {
                i += 1;
                keep[i - 1]
            });
        }
        retain(&mut self.id, &keep);
        retain(&mut self.position, &keep);
        retain(&mut self.velocity, &keep);
        retain(&mut self.fluctuation, &keep);
        retain(&mut self.eddy_time_left_s, &keep);
        retain(&mut self.rng, &keep);
        retain(&mut self.release_time_s, &keep);
        retain(&mut self.wall_checked_at, &keep);
        retain(&mut self.wall_clearance_m, &keep);
        retain(&mut self.exit_checked_at, &keep);
        retain(&mut self.exit_clearance_m, &keep);
    }

    /// Ends the output interval at `time_s` (and starts the next): the tracers emitted in it.
    pub fn take_interval(&mut self, time_s: f64) -> TracerInterval {
        let out = TracerInterval { emitted: self.emitted - self.interval_start_emitted, length_s: time_s - self.interval_start_s };
        self.interval_start_s = time_s;
        self.interval_start_emitted = self.emitted;
        out
    }

    /// Emission times in increasing order, s.
    pub fn emission_times_s(&self) -> Vec<f64> {
        let mut t: Vec<f64> = self
            .departed
            .iter()
            .filter_map(|d| match d.fate {
                Fate::Emitted { time_s, .. } => Some(time_s),
                _ => None,
            })
            .collect();
        t.sort_by(f64::total_cmp);
        t
    }

    /// Peak of the emission histogram (bin width `bin_width_s`, e.g. [`EMISSION_BIN_WIDTH_S`])
    /// and the times to 10/50/90 % of the released tracers emitted.
    pub fn emission_summary(&self, bin_width_s: f64) -> EmissionSummary {
        let counts = self.counts();
        let times = self.emission_times_s();
        let mut peak_time_s = None;
        if bin_width_s > 0.0 && !times.is_empty() {
            // Times are sorted: runs of equal bin index are the bins' counts.
            let (mut best_bin, mut best_n) = (0i64, 0usize);
            let mut run = (i64::MIN, 0usize);
            for &t in &times {
                let b = (t / bin_width_s).floor() as i64;
                run = if b == run.0 { (b, run.1 + 1) } else { (b, 1) };
                if run.1 > best_n {
                    (best_bin, best_n) = run;
                }
            }
            peak_time_s = Some((best_bin as f64 + 0.5) * bin_width_s);
        }
        let at = |fraction: f64| {
            let n = (fraction * counts.released as f64).ceil().max(1.0) as usize;
            (counts.released > 0).then(|| times.get(n - 1).copied()).flatten()
        };
        EmissionSummary { counts, bin_width_s, peak_time_s, t10_s: at(0.1), t50_s: at(0.5), t90_s: at(0.9) }
    }
}

/// `n` points uniform in the region `inside` within `bbox`, by rejection with a seeded stream;
/// gives up after `1000 n` attempts.
pub fn sample_uniform_in(inside: impl Fn(&Vec3) -> bool, bbox: &Aabb, n: usize, seed: u64) -> Result<Vec<Vec3>, ReleaseError> {
    let mut rng = SplitMix64::new(seed);
    let mut out = Vec::with_capacity(n);
    let max_attempts = 1000 * n as u64;
    let mut attempts = 0u64;
    let span = bbox.max - bbox.min;
    while out.len() < n {
        if attempts >= max_attempts {
            return Err(ReleaseError::RegionTooSmall { wanted: n, found: out.len(), attempts });
        }
        attempts += 1;
        let p = bbox.min + Vec3::new(rng.next_f64() * span.x, rng.next_f64() * span.y, rng.next_f64() * span.z);
        if inside(&p) {
            out.push(p);
        }
    }
    Ok(out)
}
