//! The error of this module: every message names the file and line, or the case key, that is at
//! fault, what was expected and what was found.

use std::path::PathBuf;

/// Errors from building a [`Drive`](super::Drive), reading or writing a profile CSV, or drawing
/// the profile figure.
#[derive(Debug, thiserror::Error)]
pub enum ProfileError {
    /// A time-series CSV that cannot be used; `line` is the 1-based line of the file (the header
    /// is line 1), absent when the fault is not on one line (e.g. too few rows).
    #[error("{}{}: {message}", path.display(), line.map(|l| format!(", line {l}")).unwrap_or_default())]
    Csv { path: PathBuf, line: Option<u64>, message: String },

    /// The file could not be opened, read or written.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// The `[drive]` section failed validation; `problems` lists every problem, one per line,
    /// each as `key: expected ..., found ...`.
    #[error("invalid drive configuration:\n{problems}")]
    Invalid { problems: String },

    /// The profile figure could not be drawn or written.
    #[error("{}: cannot draw the profile figure: {message}", path.display())]
    Plot { path: PathBuf, message: String },
}
