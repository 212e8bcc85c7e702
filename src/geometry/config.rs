//! The `[geometry]` section of a case file: which device (the parametric test rig or an STL), the
//! voxel size, every dimension of the rig, and the STL files with their patch names.
//!
//! Lengths at the case-file edge are in millimetres (`_mm` in the key); everything inside the
//! geometry module is SI (metres). Every key is optional (defaults in the field docs):
//!
//! ```toml
//! [geometry]
//! source = "test_rig"          # or "stl"
//! cell_size_mm = 0.25
//!
//! [geometry.rig]
//! chamber_height_mm = 8.0      # chamber and inlet height, inlet width and the pipe's outlet
//! inlet_height_mm = 8.0        #   diameter: the calibration, dp(60 L/min) = 4.53 kPa (1 mm grid)
//! inlet_width_mm = 3.3
//! pipe_outlet_diameter_mm = 7.75
//!
//! [geometry.stl]               # used with source = "stl"
//! path = "device.stl"          # multi-solid ASCII: one `solid NAME` per patch
//! # files = [{ path = "walls.stl", patch = "wall" }, { path = "in.stl", patch = "inlet_1" }]
//! unit = "mm"                  # "mm", "m" or "um"
//! inlets = ["inlet_1", "inlet_2"]
//! outlets = ["outlet"]
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::case::Problems;
use crate::case::problems::join;

/// Where the device comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum GeometrySource {
    /// The parametric NEXThaler-like test rig (DESIGN.md §5), dimensions in `[geometry.rig]`.
    #[default]
    TestRig,
    /// A user device from STL, files and patch names in `[geometry.stl]`.
    Stl,
}

/// `[geometry]`: the device and the voxel grid it is put on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GeometryConfig {
    /// Which device: `test_rig` (default) or `stl`.
    pub source: GeometrySource,
    /// Edge of the cubic voxels of the fluid grid, mm. Default 0.25 mm (12 cells across the
    /// default 3 mm inlet).
    pub cell_size_mm: f64,
    /// Dimensions of the parametric test rig (used when `source = "test_rig"`).
    pub rig: TestRigConfig,
    /// STL device (used when `source = "stl"`).
    pub stl: StlConfig,
}

impl Default for GeometryConfig {
    fn default() -> Self {
        Self { source: GeometrySource::TestRig, cell_size_mm: 0.25, rig: TestRigConfig::default(), stl: StlConfig::default() }
    }
}

/// `[geometry.rig]`: the NEXThaler-like test rig. Pipe axis +y, gravity -z, chamber floor at
/// y = 0, chamber axis on the pipe axis (x = z = 0).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TestRigConfig {
    /// Swirl-chamber diameter, mm. Default 14.
    pub chamber_diameter_mm: f64,
    /// Swirl-chamber height along y (floor at y = 0), mm. Default 8: part of the device-resistance
    /// calibration (see `pipe_outlet_diameter_mm`).
    pub chamber_height_mm: f64,
    /// Dose-cup diameter (recessed in the chamber floor, on the axis), mm. Default 4.
    pub cup_diameter_mm: f64,
    /// Dose-cup depth below the chamber floor, mm. Default 2 (cup volume 25.1 mm^3; 10 mg of
    /// lactose is about 11 mm^3 of bulk powder).
    pub cup_depth_mm: f64,
    /// Width of each tangential inlet channel (along z), mm. Default 3.3: part of the
    /// device-resistance calibration (see `pipe_outlet_diameter_mm`). The paper's inlet is 1.5 mm
    /// wide, but on this rig 1.5 mm inlets spin the chamber's vortex up too hard (0.75 mm grid:
    /// 11 kPa at 60 L/min with 1.5 × 4 mm, 7.7 kPa with 1.5 × 6 mm; 1 mm grid: ~6 kPa with
    /// 2.5 × 6 mm). Must stay below the chamber radius minus the pipe radius.
    pub inlet_width_mm: f64,
    /// Height of each inlet channel along y, from the chamber floor, mm. Default 8 (the chamber
    /// height, its bound; part of the calibration, see `pipe_outlet_diameter_mm`).
    pub inlet_height_mm: f64,
    /// Length of each inlet channel from the chamber's tangent point (x = 0) to the inlet
    /// boundary (the domain's ±x faces), mm. Must exceed the chamber radius and half the
    /// plenum width. Default 14.
    pub inlet_length_mm: f64,
    /// Pipe (mouthpiece) diameter where it leaves the chamber top (the sharp step edge), mm.
    /// Default 7 (the paper's value).
    pub pipe_diameter_mm: f64,
    /// Pipe diameter at the outlet end, mm; the pipe is a straight taper. Default 7.75: with the
    /// chamber and inlets 8 mm high and the inlets 3.3 mm wide, the device-resistance calibration
    /// (issue 3 item 6; VALIDATION.md "Device resistance of the test rig: seeded"), found by
    /// steady runs of `cases/rig_steady_60lpm.toml` (flow-driven 60 L/min, k-omega SST, 1 mm grid, the
    /// window-means criterion) so that the pressure drop of the state the flow settles in is the
    /// paper's 4.53 kPa: measured 4.422 kPa (-2.4 %); 3 mm wide inlets give 4.96-5.01 kPa. On
    /// the 1 mm grid these dimensions act in whole cells or nearly: the heights by cell rows
    /// (6 → 7 mm lowered dp by 21 %), the taper by where the pipe's next ring of axial faces
    /// (r = 3.54 mm) opens (y = 12 mm for 7.75; 7.25 mm gave +14 % before the chamber ceiling's
    /// faces were closed in `geometry::voxel`). Run without retuning: 80 L/min 7.915 kPa (-0.1 %
    /// against 7.92), peak speed 97.9 m/s against the paper's 95; 40 L/min 1.943 kPa (-3.3 %
    /// against 2.01).
    pub pipe_outlet_diameter_mm: f64,
    /// y of the pipe's outlet end (where it opens into the plenum), mm. Default 50.
    pub pipe_outlet_y_mm: f64,
    /// Plenum (discharge box beyond the outlet) width along x, mm. Default 24.
    pub plenum_width_mm: f64,
    /// Plenum depth along z, mm. Default 24.
    pub plenum_depth_mm: f64,
    /// Plenum length along y; its far side is the `outlet` boundary, mm. Default 20.
    pub plenum_length_mm: f64,
    /// Solid margin between the device and the closed faces of the domain box, mm. Default 1.
    pub margin_mm: f64,
}

impl Default for TestRigConfig {
    fn default() -> Self {
        Self {
            chamber_diameter_mm: 14.0,
            chamber_height_mm: 8.0,
            cup_diameter_mm: 4.0,
            cup_depth_mm: 2.0,
            // Calibrated (issue 3): chamber and inlet heights, inlet width and the pipe's outlet diameter,
            // so that the settled steady dp(60 L/min) is 4.53 kPa on the 1 mm grid (see
            // pipe_outlet_diameter_mm).
            inlet_width_mm: 3.3,
            inlet_height_mm: 8.0,
            inlet_length_mm: 14.0,
            pipe_diameter_mm: 7.0,
            pipe_outlet_diameter_mm: 7.75,
            pipe_outlet_y_mm: 50.0,
            plenum_width_mm: 24.0,
            plenum_depth_mm: 24.0,
            plenum_length_mm: 20.0,
            margin_mm: 1.0,
        }
    }
}

/// Length unit of the coordinates in an STL file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum StlUnit {
    /// Millimetres (default: most CAD exports).
    #[default]
    #[serde(rename = "mm")]
    Millimetre,
    /// Metres.
    #[serde(rename = "m")]
    Metre,
    /// Micrometres.
    #[serde(rename = "um")]
    Micrometre,
}

impl StlUnit {
    /// Metres per file unit.
    pub fn to_m(self) -> f64 {
        match self {
            StlUnit::Millimetre => 1e-3,
            StlUnit::Metre => 1.0,
            StlUnit::Micrometre => 1e-6,
        }
    }
}

/// One STL file holding one patch (all its triangles get the patch name `patch`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StlPatchFile {
    /// File path, relative to the case file's folder.
    pub path: PathBuf,
    /// Patch name of every triangle in the file.
    pub patch: String,
}

/// `[geometry.stl]`: a user device as a closed, outward-oriented triangle surface of the fluid
/// region. Either one (multi-solid) file `path`, whose ASCII `solid NAME` blocks name the patches,
/// or `files = [{ path, patch }, ...]`, one file per patch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StlConfig {
    /// One STL file (ASCII multi-solid: one solid per patch; or binary: one patch named after
    /// the file stem), relative to the case file's folder. Default: none.
    pub path: Option<PathBuf>,
    /// One file per patch (alternative to `path`). Default: empty.
    pub files: Vec<StlPatchFile>,
    /// Unit of the coordinates in the files: "mm" (default), "m" or "um".
    pub unit: StlUnit,
    /// Patch names that are inlets. Default `["inlet_1", "inlet_2"]`.
    pub inlets: Vec<String>,
    /// Vertices closer than this are merged (welded) before the closed-surface check, um.
    /// Default 0: only bitwise-equal coordinates merge (what a single CAD export writes); set
    /// e.g. 1 um for per-patch files whose shared rims were written with different rounding.
    pub merge_tolerance_um: f64,
    /// Patch names that are outlets. Default `["outlet"]`. Every other patch is a wall.
    pub outlets: Vec<String>,
}

impl Default for StlConfig {
    fn default() -> Self {
        Self {
            path: None,
            files: Vec::new(),
            unit: StlUnit::Millimetre,
            inlets: vec!["inlet_1".into(), "inlet_2".into()],
            outlets: vec!["outlet".into()],
            merge_tolerance_um: 0.0,
        }
    }
}

impl GeometryConfig {
    /// Pushes every problem of this section into `problems`; `at` is the section's key path
    /// (`"geometry"`), `base_dir` the case file's folder (STL paths are relative to it).
    pub fn validate(&self, at: &str, base_dir: &Path, problems: &mut Problems) {
        problems.positive(at, "cell_size_mm", self.cell_size_mm);
        match self.source {
            GeometrySource::TestRig => self.rig.validate(&join(at, "rig"), self.cell_size_mm, problems),
            GeometrySource::Stl => self.stl.validate(&join(at, "stl"), base_dir, problems),
        }
    }
}

impl TestRigConfig {
    /// Ranges and consistency of the rig's dimensions; `cell_size_mm` for the inlet resolution.
    pub fn validate(&self, at: &str, cell_size_mm: f64, problems: &mut Problems) {
        let r = self;
        for (key, v) in [
            ("chamber_diameter_mm", r.chamber_diameter_mm),
            ("chamber_height_mm", r.chamber_height_mm),
            ("cup_diameter_mm", r.cup_diameter_mm),
            ("cup_depth_mm", r.cup_depth_mm),
            ("inlet_width_mm", r.inlet_width_mm),
            ("inlet_height_mm", r.inlet_height_mm),
            ("inlet_length_mm", r.inlet_length_mm),
            ("pipe_diameter_mm", r.pipe_diameter_mm),
            ("pipe_outlet_diameter_mm", r.pipe_outlet_diameter_mm),
            ("plenum_width_mm", r.plenum_width_mm),
            ("plenum_depth_mm", r.plenum_depth_mm),
            ("plenum_length_mm", r.plenum_length_mm),
            ("margin_mm", r.margin_mm),
        ] {
            problems.positive(at, key, v);
        }
        let d = r.chamber_diameter_mm;
        let less = |problems: &mut Problems, key: &str, v: f64, limit: f64, what: &str| {
            if v.is_finite() && limit.is_finite() && v >= limit {
                problems.push(join(at, key), format!("a value < {limit} ({what})"), v);
            }
        };
        less(problems, "cup_diameter_mm", r.cup_diameter_mm, d, "the cup must be narrower than the chamber");
        less(problems, "pipe_diameter_mm", r.pipe_diameter_mm, d, "the pipe must be narrower than the chamber (step edge)");
        less(problems, "inlet_width_mm", r.inlet_width_mm, d / 2.0 - r.pipe_diameter_mm.max(r.cup_diameter_mm) / 2.0,
            "the inlet channel must lie between the chamber wall and the pipe/cup radius");
        if r.inlet_height_mm.is_finite() && r.inlet_height_mm > r.chamber_height_mm {
            problems.push(join(at, "inlet_height_mm"), format!("a value <= chamber_height_mm = {}", r.chamber_height_mm), r.inlet_height_mm);
        }
        less(problems, "pipe_outlet_diameter_mm", r.pipe_outlet_diameter_mm, r.plenum_width_mm.min(r.plenum_depth_mm),
            "the pipe must open into a wider plenum");
        if !r.pipe_outlet_y_mm.is_finite() || r.pipe_outlet_y_mm <= r.chamber_height_mm {
            problems.push(join(at, "pipe_outlet_y_mm"), format!("a value > chamber_height_mm = {}", r.chamber_height_mm), r.pipe_outlet_y_mm);
        }
        let min_len = (d / 2.0).max(r.plenum_width_mm / 2.0);
        if r.inlet_length_mm.is_finite() && r.inlet_length_mm <= min_len {
            problems.push(join(at, "inlet_length_mm"),
                format!("a value > {min_len} (the chamber radius and half the plenum width, so that only the inlet channels reach the ±x boundaries)"),
                r.inlet_length_mm);
        }
        if cell_size_mm.is_finite() && cell_size_mm > 0.0 && r.inlet_width_mm.is_finite() && r.inlet_width_mm < 2.0 * cell_size_mm {
            problems.push(join(at, "inlet_width_mm"),
                format!("at least 2 cells across the inlet (>= {} mm at cell_size_mm = {cell_size_mm})", 2.0 * cell_size_mm),
                r.inlet_width_mm);
        }
    }
}

impl StlConfig {
    /// Exactly one of `path` / `files`; every file exists; patch names unique.
    pub fn validate(&self, at: &str, base_dir: &Path, problems: &mut Problems) {
        match (&self.path, self.files.is_empty()) {
            (Some(p), true) => problems.file_exists(at, "path", &base_dir.join(p)),
            (None, false) => {
                for (i, f) in self.files.iter().enumerate() {
                    let at_i = format!("{}[{i}]", join(at, "files"));
                    problems.file_exists(&at_i, "path", &base_dir.join(&f.path));
                    if f.patch.trim().is_empty() {
                        problems.push(join(&at_i, "patch"), "a non-empty patch name", "\"\"");
                    }
                    if self.files[..i].iter().any(|g| g.patch == f.patch) {
                        problems.push(join(&at_i, "patch"), "a patch name not used by an earlier file", &f.patch);
                    }
                }
            }
            (Some(_), false) => problems.push(join(at, "path"), "either `path` or `files`, not both", "both"),
            (None, true) => problems.push(join(at, "path"), "an STL file (`path`) or a list of `files`", "neither"),
        }
        problems.non_negative(at, "merge_tolerance_um", self.merge_tolerance_um);
        if self.inlets.is_empty() {
            problems.push(join(at, "inlets"), "at least one inlet patch name", "[]");
        }
        if self.outlets.is_empty() {
            problems.push(join(at, "outlets"), "at least one outlet patch name", "[]");
        }
        for name in &self.inlets {
            if self.outlets.contains(name) {
                problems.push(join(at, "outlets"), "patch names not also listed as inlets", name);
            }
        }
    }
}
