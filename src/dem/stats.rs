//! Collision statistics (paper Fig. 16): per output interval, the number of particle-particle
//! and particle-wall contacts that started and their mean impact normal speed. A contact starts
//! at the first step with positive overlap of a pair that had no history; its impact speed is the
//! normal approach speed at that step.

use serde::{Deserialize, Serialize};

/// Count and summed impact normal speed of one kind of contact.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ImpactTally {
    pub started: u64,
    pub sum_normal_speed_m_s: f64,
}

impl ImpactTally {
    pub fn record(&mut self, approach_speed_m_s: f64) {
        self.started += 1;
        self.sum_normal_speed_m_s += approach_speed_m_s;
    }

    /// Mean impact normal speed (m/s); `None` when no contact started.
    pub fn mean_normal_speed_m_s(&self) -> Option<f64> {
        (self.started > 0).then(|| self.sum_normal_speed_m_s / self.started as f64)
    }
}

/// Accumulator of collisions since the last [`CollisionStatistics::take_interval`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CollisionStatistics {
    pub particle_particle: ImpactTally,
    pub particle_wall: ImpactTally,
}

impl CollisionStatistics {
    /// Returns the tallies of the interval that ends now and starts a new one.
    pub fn take_interval(&mut self) -> CollisionStatistics {
        std::mem::take(self)
    }
}
