//! Case files: one TOML file describes a run (DESIGN.md §6).
//!
//! Loading is three steps, each with its own error:
//! 1. TOML syntax (`toml` reports line and column);
//! 2. the schema (serde, `deny_unknown_fields` everywhere, key path by `serde_path_to_error`):
//!    a misspelt key names itself and the allowed keys;
//! 3. validation of ranges and cross-field rules, collecting every problem with its key path,
//!    what was expected and what was found.
//!
//! `--set key.path=value` overrides are applied to the TOML tree before step 2, so an override
//! is checked exactly like the file. Relative paths in a case (STL, CSV) are relative to the
//! case file's folder.

pub mod carriers;
pub mod print;
pub mod problems;
pub mod rerun;
pub mod sections;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

pub use carriers::*;
pub use problems::{Problem, Problems};
pub use self::rerun::RerunConfig;
pub use sections::*;

use crate::geometry::GeometryConfig;
use crate::profile::DriveConfig;

/// A whole case file. Only `[case] name` is required; every other value has a documented default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Case {
    pub case: CaseInfo,
    #[serde(default)]
    pub geometry: GeometryConfig,
    #[serde(default)]
    pub drive: DriveConfig,
    #[serde(default)]
    pub fluid: FluidConfig,
    #[serde(default)]
    pub carriers: CarriersConfig,
    #[serde(default)]
    pub coupling: CouplingConfig,
    #[serde(default)]
    pub fines: FinesConfig,
    #[serde(default)]
    pub dose_protector: DoseProtectorConfig,
    #[serde(default)]
    pub output: OutputConfig,
    #[serde(default)]
    pub stream: StreamConfig,
}

/// A case as loaded: the resolved values, where it came from, and the user's own TOML tree (to
/// tell defaults from values given).
#[derive(Debug, Clone)]
pub struct LoadedCase {
    pub case: Case,
    pub path: PathBuf,
    /// Folder against which relative paths in the case resolve.
    pub base_dir: PathBuf,
    /// The TOML tree as written, with `--set` overrides applied.
    pub given: toml::Table,
}

#[derive(Debug, thiserror::Error)]
pub enum CaseError {
    #[error("{path}: cannot read the case file: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("{path}: TOML syntax error: {message}")]
    Syntax { path: PathBuf, message: String },
    #[error("--set {arg}: {message}")]
    Override { arg: String, message: String },
    #[error("{path}: {key}: {message}")]
    Schema { path: PathBuf, key: String, message: String },
    /// One line per problem, each naming the file and the key.
    #[error("{}", problems.0.iter().map(|p| format!("{}: {p}", path.display())).collect::<Vec<_>>().join("\n"))]
    Invalid { path: PathBuf, problems: Problems },
}

impl Case {
    /// Every range and cross-field problem, with key paths.
    pub fn validate(&self, base_dir: &Path) -> Problems {
        let mut p = Problems::default();
        if self.case.name.trim().is_empty() {
            p.push("case.name", "a non-empty name", "\"\"");
        }
        p.positive("case", "end_time_s", self.case.end_time_s);
        p.positive("case", "trapped_after_s", self.case.trapped_after_s);
        self.geometry.validate("geometry", base_dir, &mut p);
        self.drive.validate("drive", base_dir, &mut p);
        self.fluid.validate("fluid", &mut p);
        let fluid_dt = self.fluid.enabled.then_some(self.fluid.dt_max_s);
        self.carriers.validate("carriers", base_dir, fluid_dt, &mut p);
        self.coupling.validate("coupling", &mut p);
        self.fines.validate("fines", &mut p);
        self.dose_protector.validate("dose_protector", &mut p);
        self.output.validate("output", self.case.end_time_s, &mut p);
        self.stream.validate("stream", &mut p);
        // Fines and carriers are carried by the air: without a fluid they cannot move except by
        // gravity, which is a DEM-only scene for carriers and meaningless for tracers.
        if !self.fluid.enabled && self.fines.enabled {
            p.push("fines.enabled", "false when fluid.enabled = false (tracers need an air flow)", true);
        }
        // The cup region needs the rig. Checked here for the DEM-only scene, which runs now; a
        // coupled scene meets the same refusal when its DEM stage builds the bed.
        let c = &self.carriers;
        if c.enabled
            && !self.fluid.enabled
            && c.initial != InitialBed::BedFile
            && c.insertion.region == InsertionRegionKind::Cup
            && self.geometry.source != crate::geometry::GeometrySource::TestRig
        {
            p.push(
                "carriers.insertion.region",
                "\"box\" or \"cylinder\" for an STL device (\"cup\" is the test rig's dose cup)",
                "\"cup\"",
            );
        }
        // A checkpoint holds the drive and fluid state only (sim::checkpoint).
        let checkpoints = self.output.checkpoint_interval_s;
        if checkpoints > 0.0 && self.carriers.enabled {
            p.push("output.checkpoint_interval_s", "0 for a case with carriers (the DEM state is not checkpointed)", checkpoints);
        }
        if checkpoints > 0.0 && self.fluid.enabled && self.fines.enabled {
            p.push("output.checkpoint_interval_s", "0 for a case with fines (the tracers are not checkpointed)", checkpoints);
        }
        if checkpoints > 0.0 && matches!(self.drive.profile, crate::profile::ProfileConfig::Live(_)) {
            p.push("output.checkpoint_interval_s", "0 for a live drive (its input cannot be replayed on resuming)", checkpoints);
        }
        // Under a pressure drive the measured drop is the prescribed one: a window of it is
        // steady from the start, whatever the flow does.
        let f = &self.fluid;
        if f.enabled && f.fidelity == Fidelity::Steady && f.steady_pressure_drop_window_s > 0.0 && self.drive.mode == crate::profile::DriveMode::Pressure {
            p.push(
                "fluid.steady_pressure_drop_window_s",
                "0 under drive.mode = \"pressure\" (the drop is prescribed there, so its window is steady at once; the run stops on fluid.steady_tolerance_per_s)",
                f.steady_pressure_drop_window_s,
            );
        }
        p
    }

    /// The output folder: `output.dir`, or `out/<case.name>`.
    pub fn output_dir(&self) -> PathBuf {
        if self.output.dir.is_empty() {
            PathBuf::from("out").join(&self.case.name)
        } else {
            PathBuf::from(&self.output.dir)
        }
    }
}

/// Loads, overrides, deserialises and validates a case file.
pub fn load(path: &Path, overrides: &[String]) -> Result<LoadedCase, CaseError> {
    let text = std::fs::read_to_string(path).map_err(|source| CaseError::Read { path: path.into(), source })?;
    let mut given: toml::Table =
        toml::from_str(&text).map_err(|e| CaseError::Syntax { path: path.into(), message: one_line(&e.to_string()) })?;
    for arg in overrides {
        apply_override(&mut given, arg)?;
    }
    let case: Case = serde_path_to_error::deserialize(toml::Value::Table(given.clone())).map_err(|e| {
        let key = e.path().to_string();
        CaseError::Schema { path: path.into(), key, message: one_line(&e.into_inner().to_string()) }
    })?;
    let base_dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let problems = case.validate(&base_dir);
    if !problems.is_empty() {
        return Err(CaseError::Invalid { path: path.into(), problems });
    }
    Ok(LoadedCase { case, path: path.into(), base_dir, given })
}

/// Applies `key.path=value` to a TOML tree. The value is read as a TOML value (`0.5`, `true`,
/// `"text"`, `[1, 2]`); anything that is not valid TOML is taken as a string, so
/// `--set drive.profile.kind=csv` works without quotes.
pub fn apply_override(table: &mut toml::Table, arg: &str) -> Result<(), CaseError> {
    let err = |message: String| CaseError::Override { arg: arg.to_string(), message };
    let (key, raw) = arg.split_once('=').ok_or_else(|| err("expected key.path=value".into()))?;
    let keys: Vec<&str> = key.trim().split('.').collect();
    if keys.iter().any(|k| k.is_empty()) {
        return Err(err(format!("'{key}' is not a dotted key path")));
    }
    let value = match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
        Ok(mut t) => t.remove("v").unwrap_or_else(|| toml::Value::String(raw.to_string())),
        Err(_) => toml::Value::String(raw.trim().to_string()),
    };
    let (last, parents) = keys.split_last().ok_or_else(|| err("empty key".into()))?;
    let mut node = table;
    for (i, k) in parents.iter().enumerate() {
        let entry = node.entry(k.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        node = entry
            .as_table_mut()
            .ok_or_else(|| err(format!("'{}' is a value, not a section", keys[..=i].join("."))))?;
    }
    node.insert(last.to_string(), value);
    Ok(())
}

/// Serde and TOML messages may span several lines (with a source excerpt); errors here are one
/// line each.
fn one_line(message: &str) -> String {
    message.split_whitespace().collect::<Vec<_>>().join(" ")
}
