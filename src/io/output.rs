//! The output folder contract (DESIGN.md §6): `summary.json` with the scalar results of a run
//! and `series.csv` with one row per output interval. Later stages only add keys and columns.
//!
//! Both writers keep what is already computed: series rows are flushed as they are written, the
//! summary is replaced atomically (write to a temporary file, then rename), and a non-finite
//! value is refused with the column and time named rather than written (NaN policy, STYLE.md).

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use serde::Serialize;

#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: {source}")]
    Csv { path: PathBuf, source: csv::Error },
    #[error("{path}: row has {found} values, the header has {expected} columns")]
    RowLength { path: PathBuf, expected: usize, found: usize },
    #[error("{path}: column '{column}' is {value} at time_s = {time_s}; non-finite values are never written")]
    NonFinite { path: PathBuf, column: String, value: f64, time_s: f64 },
    #[error("{path}: cannot continue it from the checkpoint: {message}")]
    Resume { path: PathBuf, message: String },
}

/// A run's output folder.
#[derive(Debug, Clone)]
pub struct OutputDir {
    pub path: PathBuf,
}

impl OutputDir {
    /// Creates the folder (and parents) if needed.
    pub fn create(path: &Path) -> Result<Self, OutputError> {
        std::fs::create_dir_all(path).map_err(|source| OutputError::Io { path: path.into(), source })?;
        Ok(Self { path: path.into() })
    }

    pub fn file(&self, name: &str) -> PathBuf {
        self.path.join(name)
    }
}

/// `summary.json`: names carry units (`pressure_drop_pa`, `sim_time_s`). Keys are sorted so that
/// two summaries diff cleanly.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Summary {
    #[serde(flatten)]
    values: BTreeMap<String, serde_json::Value>,
}

impl Summary {
    /// A summary with the keys every run has; `finish` fills the clock.
    pub fn new(case_name: &str) -> Self {
        let mut s = Self::default();
        s.set("case_name", case_name);
        s
    }

    pub fn set(&mut self, key: &str, value: impl Into<serde_json::Value>) {
        self.values.insert(key.to_string(), value.into());
    }

    pub fn get(&self, key: &str) -> Option<&serde_json::Value> {
        self.values.get(key)
    }

    /// The clock keys of every run: simulated and wall time, real-time factor, step counts.
    pub fn finish(&mut self, sim_time_s: f64, wall_time_s: f64, steps: &[(&str, u64)]) {
        self.set("sim_time_s", sim_time_s);
        self.set("wall_time_s", wall_time_s);
        // Real-time factor: simulated seconds per wall second (1 = live).
        let rtf = if wall_time_s > 0.0 { sim_time_s / wall_time_s } else { 0.0 };
        self.set("real_time_factor", rtf);
        for (name, count) in steps {
            self.set(&format!("{name}_steps"), *count);
        }
    }

    /// Writes `summary.json` atomically (temporary file, then rename).
    pub fn write(&self, path: &Path) -> Result<(), OutputError> {
        let io = |source| OutputError::Io { path: path.into(), source };
        let tmp = path.with_extension("json.tmp");
        let text = serde_json::to_string_pretty(self).map_err(|e| io(std::io::Error::other(e)))?;
        std::fs::write(&tmp, text + "\n").map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }
}

/// `series.csv`: a header of named columns (the first is `time_s`), then one row per output time,
/// flushed at once so that a crash or a stop loses nothing already written.
pub struct SeriesWriter {
    path: PathBuf,
    columns: Vec<String>,
    writer: csv::Writer<File>,
}

impl SeriesWriter {
    pub fn create(path: &Path, columns: &[&str]) -> Result<Self, OutputError> {
        let file = File::create(path).map_err(|source| OutputError::Io { path: path.into(), source })?;
        let mut series = Self::appending(path, columns, file);
        series.writer.write_record(columns).map_err(|source| OutputError::Csv { path: path.into(), source })?;
        series.writer.flush().map_err(|source| OutputError::Io { path: path.into(), source })?;
        Ok(series)
    }

    /// A writer of rows after what `file` already holds.
    fn appending(path: &Path, columns: &[&str], file: File) -> Self {
        Self { path: path.into(), columns: columns.iter().map(|c| c.to_string()).collect(), writer: csv::Writer::from_writer(file) }
    }

    /// Continues a file written by a run resumed from a checkpoint: keeps its header, which must
    /// be `columns`, and its first `rows` rows byte for byte (those of the checkpoint's time and
    /// before), drops the rest (rows the run wrote after it, which the resumed run writes again)
    /// and appends from there. A missing file is created when no row is to be kept.
    pub fn resume(path: &Path, columns: &[&str], rows: usize) -> Result<Self, OutputError> {
        let io = |source| OutputError::Io { path: path.into(), source };
        let text = match std::fs::read_to_string(path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound && rows == 0 => return Self::create(path, columns),
            other => other.map_err(io)?,
        };
        let mut lines = text.split_inclusive('\n');
        let header = lines.next().unwrap_or("");
        let expected = columns.join(",");
        if header.trim_end_matches(['\r', '\n']) != expected {
            return Err(OutputError::Resume {
                path: path.into(),
                message: format!("its header is not this case's columns ({expected})"),
            });
        }
        let kept: Vec<&str> = lines.take(rows).collect();
        if kept.len() < rows || kept.last().is_some_and(|l| !l.ends_with('\n')) {
            return Err(OutputError::Resume {
                path: path.into(),
                message: format!("it holds {} whole rows; the checkpoint was taken after row {rows}", kept.len().min(rows)),
            });
        }
        let mut file = File::create(path).map_err(io)?;
        use std::io::Write;
        file.write_all(header.as_bytes()).map_err(io)?;
        for line in kept {
            file.write_all(line.as_bytes()).map_err(io)?;
        }
        file.flush().map_err(io)?;
        Ok(Self::appending(path, columns, file))
    }

    pub fn columns(&self) -> &[String] {
        &self.columns
    }

    /// Appends one row (same order as the header); refuses a wrong length or a non-finite value.
    pub fn write_row(&mut self, values: &[f64]) -> Result<(), OutputError> {
        if values.len() != self.columns.len() {
            return Err(OutputError::RowLength { path: self.path.clone(), expected: self.columns.len(), found: values.len() });
        }
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(OutputError::NonFinite {
                path: self.path.clone(),
                column: self.columns[i].clone(),
                value: values[i],
                time_s: values[0],
            });
        }
        let record: Vec<String> = values.iter().map(|v| format!("{v}")).collect();
        self.writer.write_record(&record).map_err(|source| OutputError::Csv { path: self.path.clone(), source })?;
        self.writer.flush().map_err(|source| OutputError::Io { path: self.path.clone(), source })?;
        Ok(())
    }
}
