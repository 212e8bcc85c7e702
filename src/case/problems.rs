//! Validation problems of a case file, collected rather than thrown one at a time, so that
//! `dpisim check` reports every problem at once, each with its key path, what was expected and
//! what was found.

use std::fmt;
use std::path::Path;

/// One problem in a case: `key` is the dotted path (`carriers.diameter_min_um`).
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    pub key: String,
    pub expected: String,
    pub found: String,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: expected {}, found {}", self.key, self.expected, self.found)
    }
}

/// Collector of problems; each section's `validate(&self, at, problems)` pushes into it with
/// `at` the section's own key path.
#[derive(Debug, Default, Clone)]
pub struct Problems(pub Vec<Problem>);

/// `join("drive.profile", "t_ramp_s")` = `"drive.profile.t_ramp_s"`; an empty prefix gives the key.
pub fn join(at: &str, key: &str) -> String {
    if at.is_empty() { key.to_string() } else { format!("{at}.{key}") }
}

impl Problems {
    pub fn push(&mut self, key: impl Into<String>, expected: impl Into<String>, found: impl fmt::Display) {
        self.0.push(Problem { key: key.into(), expected: expected.into(), found: found.to_string() });
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// `value` must be finite and > 0.
    pub fn positive(&mut self, at: &str, key: &str, value: f64) {
        if !(value.is_finite() && value > 0.0) {
            self.push(join(at, key), "a finite value > 0", value);
        }
    }

    /// `value` must be finite and >= 0.
    pub fn non_negative(&mut self, at: &str, key: &str, value: f64) {
        if !(value.is_finite() && value >= 0.0) {
            self.push(join(at, key), "a finite value >= 0", value);
        }
    }

    /// `value` must lie in the closed interval [lo, hi].
    pub fn in_range(&mut self, at: &str, key: &str, value: f64, lo: f64, hi: f64) {
        if !(value.is_finite() && value >= lo && value <= hi) {
            self.push(join(at, key), format!("a value in [{lo}, {hi}]"), value);
        }
    }

    /// `path` must name an existing file.
    pub fn file_exists(&mut self, at: &str, key: &str, path: &Path) {
        if !path.is_file() {
            self.push(join(at, key), "an existing file", format!("'{}' (no such file)", path.display()));
        }
    }
}

impl fmt::Display for Problems {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, p) in self.0.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{p}")?;
        }
        Ok(())
    }
}
