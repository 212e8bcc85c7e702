//! The profile of a live input: the samples accepted so far, growing while the run goes.
//!
//! Samples are appended by the live-input core (`io::live`) in strictly increasing time, values
//! in SI (m^3/s or Pa) and already validated (finite, >= 0). The value at t is the linear
//! interpolant between the two samples around t, the first value before the first sample (zero
//! for t < 0, as every profile), and the last value past the last sample: a run in `live` pacing
//! never asks past the last sample (it waits for it), a `buffered` run holds the last value.
//! With no sample yet the value is zero.

use super::Quantity;

#[derive(Debug, Clone, PartialEq)]
pub struct LiveTrace {
    quantity: Quantity,
    time_s: Vec<f64>,
    value_si: Vec<f64>,
}

impl LiveTrace {
    pub fn new(quantity: Quantity) -> Self {
        Self { quantity, time_s: Vec::new(), value_si: Vec::new() }
    }

    pub fn quantity(&self) -> Quantity {
        self.quantity
    }

    /// Appends a sample. The caller guarantees `time_s` greater than the last one and a finite,
    /// non-negative value; a sample that breaks this is refused (returns false, nothing changes).
    pub fn push(&mut self, time_s: f64, value_si: f64) -> bool {
        let increasing = self.time_s.last().is_none_or(|&last| time_s > last);
        if !(increasing && time_s.is_finite() && value_si.is_finite() && value_si >= 0.0) {
            return false;
        }
        self.time_s.push(time_s);
        self.value_si.push(value_si);
        true
    }

    pub fn len(&self) -> usize {
        self.time_s.len()
    }

    pub fn is_empty(&self) -> bool {
        self.time_s.is_empty()
    }

    /// The last sample (time s, value SI).
    pub fn last(&self) -> Option<(f64, f64)> {
        Some((*self.time_s.last()?, *self.value_si.last()?))
    }

    /// Time of the last sample, s; None before the first.
    pub fn end_s(&self) -> Option<f64> {
        self.time_s.last().copied()
    }

    /// The value at t, SI (module doc).
    pub fn value_at(&self, t_s: f64) -> f64 {
        if t_s < 0.0 || self.time_s.is_empty() {
            return 0.0;
        }
        match super::series::interpolate(&self.time_s, &self.value_si, t_s) {
            Some(v) => v,
            None if t_s < self.time_s[0] => self.value_si[0],
            None => self.value_si[self.value_si.len() - 1],
        }
    }

    /// The slope of the segment holding t, SI per second; zero outside the samples.
    pub fn rate_at(&self, t_s: f64) -> f64 {
        match super::series::segment(&self.time_s, t_s) {
            Some(i) if t_s >= 0.0 => (self.value_si[i + 1] - self.value_si[i]) / (self.time_s[i + 1] - self.time_s[i]),
            _ => 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolates_linearly_and_holds_past_the_ends() {
        let mut t = LiveTrace::new(Quantity::FlowRate);
        assert_eq!(t.value_at(0.5), 0.0, "no sample: zero");
        assert!(t.push(0.1, 1.0));
        assert!(t.push(0.3, 3.0));
        assert!(!t.push(0.3, 4.0), "time must increase");
        assert!(!t.push(0.4, f64::NAN));
        assert!(!t.push(0.4, -1.0));
        assert_eq!(t.value_at(0.0), 1.0);
        // Rounding of 0.3 - 0.1: a few ulp.
        assert!((t.value_at(0.2) - 2.0).abs() < 1e-12);
        assert!((t.rate_at(0.2) - 10.0).abs() < 1e-9);
        assert_eq!(t.value_at(1.0), 3.0);
        assert_eq!(t.value_at(-1.0), 0.0);
    }
}
