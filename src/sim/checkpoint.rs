//! Checkpoints of a run and its resumption (`output.checkpoint_interval_s`, `dpisim run
//! --resume`).
//!
//! A checkpoint is the state alone (STYLE.md): the clock, the drive state and the running
//! integrals of the observe stage, the stage timers, the number of series.csv rows written, and
//! for a fluid scene its fields and accumulated diagnostics (`FluidCheckpoint`: velocities,
//! pressure and the last pressure correction, k and omega, the eddy viscosity the solver holds,
//! the probe samples, the section schedule, step counts and peaks). Everything else (grid,
//! solver tables, drive, sinks) is rebuilt from the case, which must be the checkpoint's: its
//! resolved values are stored and compared key by key, except `case.end_time_s` (a run may be
//! extended), `output.dir`, `output.checkpoint_interval_s` and `[stream]`. Save -> restore -> step gives
//! bitwise the rows, probe samples and sections of the run that did not stop
//! (tests/checkpoint.rs). A fluid scene's initial k and omega come from the drive's speed at
//! `case.end_time_s`: a run extended past its first end time continues from its own state, but
//! that state is not the one a run started with the later end time would have reached. A steady
//! run holds the drive at its value at the end time: a later end time that changes that value is
//! refused, naming the key (a constant drive may be extended, e.g. a run that did not converge).
//!
//! The file: `checkpoint.bin` in the output folder, replaced atomically (temporary file, then
//! rename) every `checkpoint_interval_s` of simulated time (rounded to whole output rows), at
//! the end of the run and at a stop; a failed run keeps the last one it took before failing.
//! Format: the 8 bytes `DPISIMCK`, the format number (u32, little-endian), then the postcard
//! encoding of [`Checkpoint`] (f64 as their 8 bytes: exact). Format 1 (without a steady scene's
//! held drive value) is read too.
//!
//! Scenes: drive-only and fluid-only. The case validation refuses checkpoints with carriers (the
//! DEM contact state is not in one) and with a live drive (its input cannot be replayed).
//! Resuming with a recording sink (`output.rerun`, `output.mcap`) is refused: the recording would
//! start again empty.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::fluid_scene::FluidCheckpoint;
use super::{Clock, DriveState, Observed, SimError, StageTimers};
use crate::case::Case;

/// The checkpoint's file name in the output folder.
pub const FILE: &str = "checkpoint.bin";
const MAGIC: &[u8; 8] = b"DPISIMCK";
/// 2: a fluid scene's held steady drive value added.
const FORMAT: u32 = 2;

/// The state of a run at an output row.
#[derive(Serialize, Deserialize)]
pub(crate) struct Checkpoint {
    /// The dpisim version that wrote it (reported on a mismatch of the case).
    pub dpisim_version: String,
    /// The case's resolved values as JSON, the keys a resumed run may change taken out.
    pub case_json: String,
    pub clock: Clock,
    pub drive: DriveState,
    pub observed: Observed,
    pub timers: StageTimers,
    /// series.csv rows written up to and including the checkpoint's time.
    pub series_rows: u64,
    pub fluid: Option<FluidCheckpoint>,
}

/// The keys a resumed run may set differently from the run that wrote the checkpoint, and the
/// sections (`stream`: where the topics go changes nothing computed).
const FREE_KEYS: [(&str, &str); 3] = [("case", "end_time_s"), ("output", "dir"), ("output", "checkpoint_interval_s")];
const FREE_SECTIONS: [&str; 1] = ["stream"];

/// The case as the checkpoint stores and compares it: its resolved values without [`FREE_KEYS`]
/// and [`FREE_SECTIONS`].
pub(crate) fn comparable_case(case: &Case) -> serde_json::Value {
    let mut v = serde_json::to_value(case).unwrap_or_default();
    strip_free(&mut v);
    v
}

/// Takes [`FREE_KEYS`] and [`FREE_SECTIONS`] out of a resolved case (also out of one stored by an
/// older dpisim that kept some of them).
fn strip_free(v: &mut serde_json::Value) {
    for (section, key) in FREE_KEYS {
        if let Some(s) = v.get_mut(section).and_then(|s| s.as_object_mut()) {
            s.remove(key);
        }
    }
    if let Some(top) = v.as_object_mut() {
        for section in FREE_SECTIONS {
            top.remove(section);
        }
    }
}

/// The dotted keys whose values differ between two resolved cases.
pub(crate) fn case_differences(a: &serde_json::Value, b: &serde_json::Value, at: &str, out: &mut Vec<String>) {
    match (a, b) {
        (serde_json::Value::Object(x), serde_json::Value::Object(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                let path = if at.is_empty() { k.clone() } else { format!("{at}.{k}") };
                match (x.get(k), y.get(k)) {
                    (Some(p), Some(q)) => case_differences(p, q, &path, out),
                    _ => out.push(path),
                }
            }
        }
        _ if a != b => out.push(format!("{at} ({a} in the checkpoint, {b} now)")),
        _ => {}
    }
}

impl Checkpoint {
    /// Writes it to `path`, replacing the file atomically.
    pub fn write(&self, path: &Path) -> Result<(), SimError> {
        let err = |e: String| SimError::Checkpoint(format!("{}: {e}", path.display()));
        let mut bytes = Vec::with_capacity(1 << 20);
        bytes.extend_from_slice(MAGIC);
        bytes.extend_from_slice(&FORMAT.to_le_bytes());
        let body = postcard::to_stdvec(self).map_err(|e| err(e.to_string()))?;
        bytes.extend_from_slice(&body);
        let tmp = path.with_extension("bin.tmp");
        std::fs::write(&tmp, &bytes).map_err(|e| err(e.to_string()))?;
        std::fs::rename(&tmp, path).map_err(|e| err(e.to_string()))
    }

    /// Reads one, naming the file and what is wrong with it.
    pub fn read(path: &Path) -> Result<Checkpoint, SimError> {
        let err = |e: String| SimError::Checkpoint(format!("{}: {e}", path.display()));
        let bytes = std::fs::read(path).map_err(|e| {
            err(if e.kind() == std::io::ErrorKind::NotFound {
                "no checkpoint to resume from (a run writes one when output.checkpoint_interval_s > 0)".into()
            } else {
                e.to_string()
            })
        })?;
        if bytes.len() < 12 || &bytes[..8] != MAGIC {
            return Err(err("not a dpisim checkpoint (it does not start with DPISIMCK)".into()));
        }
        let format = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
        if format != FORMAT && format != 1 {
            return Err(err(format!("checkpoint format {format}; this dpisim reads formats 1 and {FORMAT}")));
        }
        let mut body = bytes[12..].to_vec();
        if format == 1 {
            // Format 1 lacked `FluidCheckpoint::held_value`, the last field of the encoding: with
            // a transient scene's `None` (one zero byte) appended it reads as format 2. A steady
            // scene's then fails the held-value check of the restore, which names it.
            body.push(0);
        }
        let (checkpoint, rest): (Checkpoint, &[u8]) =
            postcard::take_from_bytes(&body).map_err(|e| err(format!("unreadable ({e}): truncated or damaged")))?;
        // A format-1 checkpoint without a fluid leaves the appended byte.
        let spare = usize::from(format == 1 && checkpoint.fluid.is_none());
        if rest.len() != spare {
            return Err(err(format!("{} bytes after the checkpoint's end: damaged", rest.len().abs_diff(spare))));
        }
        Ok(checkpoint)
    }

    /// Refuses a checkpoint of another case, naming each key that differs.
    pub fn check_case(&self, case: &Case, path: &Path) -> Result<(), SimError> {
        let mut stored: serde_json::Value = serde_json::from_str(&self.case_json)
            .map_err(|e| SimError::Checkpoint(format!("{}: its case is unreadable: {e}", path.display())))?;
        strip_free(&mut stored);
        let mut differ = Vec::new();
        case_differences(&stored, &comparable_case(case), "", &mut differ);
        if differ.is_empty() {
            return Ok(());
        }
        Err(SimError::Checkpoint(format!(
            "{}: written by dpisim {} for another case; these keys differ: {} (only {} and [{}] may change on resuming)",
            path.display(),
            self.dpisim_version,
            differ.join("; "),
            FREE_KEYS.map(|(s, k)| format!("{s}.{k}")).join(", "),
            FREE_SECTIONS.join("], [")
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The resume check names each differing leaf by its dotted key, a key present on one side
    /// only included, and nothing when the trees are equal.
    #[test]
    fn case_differences_name_each_differing_key() {
        let a = serde_json::json!({"fluid": {"limiter": "van_leer", "courant_max": 0.5}, "geometry": {"cell_size_mm": 1.0}});
        let b = serde_json::json!({"fluid": {"limiter": "quick", "courant_max": 0.5}, "geometry": {"cell_size_mm": 1.0, "rig": {}}});
        let mut out = Vec::new();
        case_differences(&a, &b, "", &mut out);
        assert_eq!(out, vec!["fluid.limiter (\"van_leer\" in the checkpoint, \"quick\" now)".to_string(), "geometry.rig".to_string()]);
        out.clear();
        case_differences(&a, &a, "", &mut out);
        assert!(out.is_empty(), "{out:?}");
    }

    /// The free keys and sections are out of the compared case, also of a stored one that kept
    /// them (format 1 kept `[stream]`).
    #[test]
    fn free_keys_and_sections_are_not_compared() {
        let mut case = serde_json::json!({"case": {"name": "x", "end_time_s": 0.1}, "output": {"dir": "a", "interval_s": 1e-3}, "stream": {"zenoh": {}}});
        strip_free(&mut case);
        assert_eq!(case, serde_json::json!({"case": {"name": "x"}, "output": {"interval_s": 1e-3}}));
    }
}
