//! The rerun recording (rerun 0.36; DESIGN.md §6, issue 4 item 4).
//!
//! `[output.rerun] enabled = true` writes `<out>/run.rrd`, a recorded output: the sink is
//! [`Delivery::Lossless`], so every frame the solver offers is in the file. With
//! `output.rerun.connect = "HOST:PORT"` the same data also goes live to a running rerun viewer
//! through a second sink, [`Delivery::DropWhenFull`] like every visual stream: a slow or vanished
//! viewer costs frames on the live view, never solver time and never a frame of the file.
//!
//! Everything is logged from the sink's one worker thread (rerun's time cursor is per thread and
//! per recording); the device mesh is computed before the run (it is the setup's, and a failure
//! stops the run before anything is computed) and logged, static, with the first frame.
//!
//! ## What the recording holds
//!
//! Timelines: `sim_time` (simulated time, a duration in seconds; rerun stores whole nanoseconds)
//! and `step` (the drive step of the frame). The wall-clock `log_time` is switched off, so the
//! recording of a run depends on the run alone.
//!
//! | entity | archetype | when |
//! | --- | --- | --- |
//! | `device` | `ViewCoordinates` (up = against the carriers' gravity) | static |
//! | `device/mesh/<patch>` | `Mesh3D`, metres, vertex normals; walls translucent grey, inlets green, outlets red | static |
//! | `device/carriers` | `Points3D`: centres (m), true radii (m), colour by speed (below) | at most one per `particle_interval_s` slot of `sim_time` |
//! | `series/<quantity>` | `Scalars`, one per frame: `pressure_drop_pa` (Pa), `flow_rate_m3_s` (m^3/s), `inhaled_volume_m3` (m^3), and whatever [`Quantity`] the frame carries | every frame (`output.interval_s`) |
//! | `fluid/sections/<field>` | `EncodedImage`: the section PNG of `speed`, `axial`, `tangential`, `radial`, `pressure` (three mid-planes each, as `sections/*.png`) | fluid scenes, every `output.section_interval_s` |
//! | `events` | `TextLog`, level INFO, the event's JSON (`{"event": ..., "time_s": ...}`) | when it happens |
//!
//! The mesh is the fluid surface of [`crate::geometry::Device::surface_mesh`] (marching
//! tetrahedra, the same as `dpisim geometry --stl`) at `output.rerun.mesh_resolution_mm`, split
//! into one entity per patch.
//!
//! Colour map of the carriers: viridis (matplotlib's, sampled at five stops and interpolated
//! linearly in sRGB), from dark purple at 0 m/s to yellow at `output.rerun.color_speed_max_m_s`;
//! faster carriers are clamped to yellow.
//!
//! The blueprint, stored first in the file: the 3D view of `device` on the left (2/3 of the
//! width; in fluid scenes with sections above a tab per section field), on the right one
//! time-series plot per quantity and the event log.
//!
//! The fines of a frame ([`Frame::fines`], decimated as the carriers) go to [`ENTITY_FINES`] as
//! `Points3D` in one colour, drawn at 40 um radius (their own 0.5-2.5 um would not show).

use std::path::Path;
use std::sync::Arc;

use re_sdk::blueprint::{Blueprint, ContainerLike, Horizontal, Spatial2DView, Spatial3DView, Tabs, TextLogView, TimeSeriesView, Vertical};
use re_sdk::{EntityPath, EntityPathPart, RecordingStream, RecordingStreamBuilder, RecordingStreamError};
use re_sdk_types::archetypes::{EncodedImage, Mesh3D, Points3D, Scalars, TextLog, ViewCoordinates};
use re_sdk_types::components::{Color, MediaType, TextLogLevel};

use super::{Delivery, Frame, ParticleStates, Quantity, Sink, SinkError};
use crate::case::{Case, RerunConfig};
use crate::geometry::mesh::Mesh;
use crate::geometry::PatchKind;

/// The recording's file name in the output folder (DESIGN.md §6).
pub const RECORDING_FILE: &str = "run.rrd";
/// Application id of the recordings (the viewer groups recordings by it).
pub const APPLICATION_ID: &str = "dpisim";
pub const TIMELINE_SIM_TIME: &str = "sim_time";
pub const TIMELINE_STEP: &str = "step";
pub const ENTITY_DEVICE: &str = "device";
pub const ENTITY_MESH: &str = "device/mesh";
pub const ENTITY_CARRIERS: &str = "device/carriers";
/// Reserved for the fine tracers (not recorded yet: see the module doc).
pub const ENTITY_FINES: &str = "device/fines";
/// The fluid sections, `fluid/sections/<field>` (fluid scenes).
pub const ENTITY_FLUID_SECTIONS: &str = "fluid/sections";
use crate::sim::fluid_sections::FIELD_NAMES as SECTION_FIELDS;
pub const ENTITY_SERIES: &str = "series";
pub const ENTITY_EVENTS: &str = "events";

/// How long the end of a run waits for a live viewer to take what is queued for it.
const LIVE_FLUSH_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(10);

/// `series/<quantity name>`.
pub fn series_entity(q: Quantity) -> String {
    format!("{ENTITY_SERIES}/{}", q.name())
}

/// Viridis at 0, 1/4, 1/2, 3/4, 1 (sRGB).
const VIRIDIS: [[u8; 3]; 5] = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];

/// The colour of `speed_m_s` on the viridis map from 0 to `max_m_s`, clamped at both ends (a
/// non-finite speed gets the colour of 0).
pub fn speed_color(speed_m_s: f64, max_m_s: f64) -> [u8; 3] {
    let s = if speed_m_s.is_finite() { (speed_m_s / max_m_s).clamp(0.0, 1.0) } else { 0.0 };
    let x = s * (VIRIDIS.len() - 1) as f64;
    let i = (x.floor() as usize).min(VIRIDIS.len() - 2);
    let f = x - i as f64;
    let (a, b) = (VIRIDIS[i], VIRIDIS[i + 1]);
    std::array::from_fn(|c| (a[c] as f64 + f * (b[c] as f64 - a[c] as f64)).round() as u8)
}

/// One patch of the device surface, ready to log: positions (m), area-weighted vertex normals,
/// triangles indexing them.
#[derive(Debug, Clone, PartialEq)]
pub struct PatchMesh {
    pub name: String,
    pub kind: PatchKind,
    pub positions: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
}

/// Splits a labelled surface into one mesh per patch (patches without triangles left out), each
/// with its own vertex list.
pub fn split_by_patch(mesh: &Mesh, kinds: &[PatchKind]) -> Vec<PatchMesh> {
    let mut out = Vec::new();
    for (p, name) in mesh.patch_names.iter().enumerate() {
        let mut index = vec![u32::MAX; mesh.vertices_m.len()];
        let mut pm = PatchMesh {
            name: name.clone(),
            kind: kinds.get(p).copied().unwrap_or(PatchKind::Wall),
            positions: Vec::new(),
            normals: Vec::new(),
            triangles: Vec::new(),
        };
        let mut normals = Vec::new();
        for (t, tri) in mesh.triangles.iter().enumerate() {
            if mesh.triangle_patch[t] as usize != p {
                continue;
            }
            let [a, b, c] = tri.map(|v| mesh.vertices_m[v as usize]);
            // |(b - a) x (c - a)| is twice the area: the sum weights each face by its area.
            let face = (b - a).cross(&(c - a));
            let local = tri.map(|v| {
                let slot = &mut index[v as usize];
                if *slot == u32::MAX {
                    *slot = pm.positions.len() as u32;
                    let x = mesh.vertices_m[v as usize];
                    pm.positions.push([x.x as f32, x.y as f32, x.z as f32]);
                    normals.push(crate::Vec3::zeros());
                }
                *slot
            });
            for v in local {
                normals[v as usize] += face;
            }
            pm.triangles.push(local);
        }
        pm.normals = normals.iter().map(|n| {
            let n = n.try_normalize(0.0).unwrap_or_else(crate::Vec3::z);
            [n.x as f32, n.y as f32, n.z as f32]
        }).collect();
        if !pm.triangles.is_empty() {
            out.push(pm);
        }
    }
    out
}

/// `fluid/sections/<field>` of a section PNG named `..._<field>.png`; None for another name.
pub fn section_entity(png: &Path) -> Option<String> {
    let stem = png.file_stem()?.to_str()?;
    let field = stem.rsplit_once('_')?.1;
    SECTION_FIELDS.contains(&field).then(|| format!("{ENTITY_FLUID_SECTIONS}/{field}"))
}

/// The layout the recording opens with: a plot per quantity of `quantities`; with `sections`,
/// one tab per fluid section field under the 3D view.
pub fn blueprint(quantities: &[Quantity], sections: bool) -> Blueprint {
    let plots: Vec<ContainerLike> = quantities
        .iter()
        .map(|&q| {
            let entity = series_entity(q);
            TimeSeriesView::new(format!("{} ({})", q.topic(), q.unit())).with_origin(entity).into()
        })
        .chain([TextLogView::new("events").with_origin(ENTITY_EVENTS).into()])
        .collect();
    let device: ContainerLike = Spatial3DView::new("device").with_origin(ENTITY_DEVICE).into();
    let left = if sections {
        let tabs = SECTION_FIELDS.iter().map(|f| Spatial2DView::new(format!("section: {f}")).with_origin(format!("{ENTITY_FLUID_SECTIONS}/{f}")).into());
        Vertical::new([device, Tabs::new(tabs).into()]).into()
    } else {
        device
    };
    Blueprint::new(Horizontal::new([left, Vertical::new(plots).into()]).with_column_shares([2.0, 1.0]))
}

/// What is logged once, static, with the first frame.
struct Statics {
    up: ViewCoordinates,
    patches: Arc<Vec<PatchMesh>>,
}

/// A rerun sink: the recording file (lossless) or the live viewer stream (drops when full).
pub struct RerunSink {
    name: &'static str,
    delivery: Delivery,
    rec: RecordingStream,
    statics: Option<Statics>,
    color_speed_max_m_s: f64,
}

fn rerr(what: impl Into<String>) -> impl FnOnce(RecordingStreamError) -> SinkError {
    let what = what.into();
    move |e| SinkError::Rerun { what, why: e.to_string() }
}

/// The view's up axis: against the dominant component of the carriers' gravity (+z when there is
/// none).
fn up_axis(gravity_m_s2: [f64; 3]) -> ViewCoordinates {
    let axis = (0..3).max_by(|&a, &b| gravity_m_s2[a].abs().total_cmp(&gravity_m_s2[b].abs())).unwrap_or(2);
    match (axis, gravity_m_s2[axis] > 0.0) {
        (0, false) => ViewCoordinates::RIGHT_HAND_X_UP(),
        (0, true) => ViewCoordinates::RIGHT_HAND_X_DOWN(),
        (1, false) => ViewCoordinates::RIGHT_HAND_Y_UP(),
        (1, true) => ViewCoordinates::RIGHT_HAND_Y_DOWN(),
        (_, false) => ViewCoordinates::RIGHT_HAND_Z_UP(),
        (_, true) => ViewCoordinates::RIGHT_HAND_Z_DOWN(),
    }
}

/// The rerun sinks of `[output.rerun]`: the recording `<out_dir>/run.rrd` and, with `connect`, the
/// live stream to a viewer; a plot per quantity of `quantities` (the run's [`Quantity::reported`]). Builds the device and its surface mesh (`base_dir`: the case file's
/// folder), creates the file and checks that a viewer answers at `connect`; any failure is an
/// error here, before the run computes anything.
pub fn open(case: &Case, base_dir: &Path, out_dir: &Path, quantities: &[Quantity]) -> Result<Vec<Box<dyn Sink>>, SinkError> {
    let cfg = &case.output.rerun;
    let device = crate::geometry::build(&case.geometry, base_dir)
        .map_err(|e| SinkError::Rerun { what: "building the device for its surface mesh".into(), why: e.to_string() })?;
    let mesh = device
        .surface_mesh(cfg.mesh_resolution_mm * 1e-3)
        .map_err(|e| SinkError::Rerun { what: "output.rerun.mesh_resolution_mm".into(), why: e.to_string() })?;
    let kinds: Vec<PatchKind> = device.patches.iter().map(|p| p.kind).collect();
    let patches = Arc::new(split_by_patch(&mesh, &kinds));
    let statics = || Statics { up: up_axis(case.carriers.gravity_m_s2), patches: patches.clone() };
    // One recording id for the file and the live stream: the viewer sees one recording.
    let id = re_sdk::external::re_log_types::RecordingId::random();
    let builder = || {
        RecordingStreamBuilder::new(APPLICATION_ID)
            .recording_id(id.clone())
            .recording_name(case.case.name.clone())
            .with_blueprint(blueprint(quantities, case.fluid.enabled && case.output.section_interval_s > 0.0))
    };
    let path = out_dir.join(RECORDING_FILE);
    let rec = builder().save(&path).map_err(rerr(format!("creating {}", path.display())))?;
    let mut sinks: Vec<Box<dyn Sink>> = vec![Box::new(RerunSink::new("rerun", Delivery::Lossless, rec, statics(), cfg))];
    if !cfg.connect.is_empty() {
        let rec = connect(builder(), &cfg.connect)?;
        sinks.push(Box::new(RerunSink::new("rerun_viewer", Delivery::DropWhenFull, rec, statics(), cfg)));
    }
    Ok(sinks)
}

/// A recording stream to the viewer at `HOST:PORT`, after checking that something accepts TCP
/// connections there (rerun's gRPC client would otherwise retry silently and, once its queue is
/// full, block its caller for good).
fn connect(builder: RecordingStreamBuilder, address: &str) -> Result<RecordingStream, SinkError> {
    use std::net::ToSocketAddrs;
    let what = || format!("output.rerun.connect = \"{address}\"");
    let fail = |why: String| SinkError::Rerun { what: what(), why };
    if crate::case::rerun::parse_host_port(address).is_none() {
        return Err(fail("expected HOST:PORT with a port in 1..=65535".into()));
    }
    let addrs: Vec<_> = address.to_socket_addrs().map_err(|e| fail(format!("cannot resolve the address: {e}")))?.collect();
    let timeout = std::time::Duration::from_secs(2);
    let reachable = addrs.iter().any(|a| std::net::TcpStream::connect_timeout(a, timeout).is_ok());
    if !reachable {
        return Err(fail("no rerun viewer answers there (start one with `rerun`, which listens on port 9876)".into()));
    }
    builder.connect_grpc_opts(format!("rerun+http://{address}/proxy")).map_err(rerr(what()))
}

impl RerunSink {
    fn new(name: &'static str, delivery: Delivery, rec: RecordingStream, statics: Statics, cfg: &RerunConfig) -> Self {
        // Only the two timelines of the module doc (no wall-clock `log_time`).
        rec.set_log_time_enabled(false);
        rec.set_log_tick_enabled(false);
        Self { name, delivery, rec, statics: Some(statics), color_speed_max_m_s: cfg.color_speed_max_m_s }
    }

    fn log_statics(&mut self) -> Result<(), SinkError> {
        let Some(s) = self.statics.take() else { return Ok(()) };
        self.rec.log_static(ENTITY_DEVICE, &s.up).map_err(rerr("logging the view coordinates"))?;
        for p in s.patches.iter() {
            let albedo = match p.kind {
                PatchKind::Wall => 0xB4B4BE50u32,
                PatchKind::Inlet => 0x3CC85A90,
                PatchKind::Outlet => 0xDC503C90,
            };
            let mesh = Mesh3D::new(p.positions.iter().copied())
                .with_vertex_normals(p.normals.iter().copied())
                .with_triangle_indices(p.triangles.iter().copied())
                .with_albedo_factor(albedo);
            let entity = EntityPath::from(vec![EntityPathPart::new("device"), EntityPathPart::new("mesh"), EntityPathPart::new(p.name.as_str())]);
            self.rec.log_static(entity, &mesh).map_err(rerr(format!("logging the mesh of patch '{}'", p.name)))?;
        }
        Ok(())
    }

    fn carriers(&self, p: &ParticleStates) -> Points3D {
        let positions = p.position.iter().map(|x| [x.x as f32, x.y as f32, x.z as f32]);
        let radii = p.diameter_m.iter().map(|d| (0.5 * d) as f32);
        let colors = p.velocity.iter().map(|u| {
            let [r, g, b] = speed_color(u.norm(), self.color_speed_max_m_s);
            Color::from_rgb(r, g, b)
        });
        Points3D::new(positions).with_radii(radii).with_colors(colors)
    }
}

/// Radius the fines are drawn with, m: their own 0.5-2.5 um would not show beside 250 um carriers.
const FINES_DRAWN_RADIUS_M: f32 = 40e-6;

/// The fines as points, one colour, at [`FINES_DRAWN_RADIUS_M`].
fn fines(f: &ParticleStates) -> Points3D {
    let positions = f.position.iter().map(|x| [x.x as f32, x.y as f32, x.z as f32]);
    Points3D::new(positions).with_radii([FINES_DRAWN_RADIUS_M]).with_colors([Color::from_rgb(255, 140, 0)])
}

impl Sink for RerunSink {
    fn name(&self) -> &'static str {
        self.name
    }

    fn delivery(&self) -> Delivery {
        self.delivery
    }

    fn write(&mut self, frame: &Frame) -> Result<(), SinkError> {
        self.log_statics()?;
        let rec = &self.rec;
        rec.set_duration_secs(TIMELINE_SIM_TIME, frame.time_s);
        rec.set_time_sequence(TIMELINE_STEP, frame.step as i64);
        for s in &frame.scalars {
            rec.log(series_entity(s.quantity), &Scalars::single(s.value)).map_err(rerr(format!("logging {}", s.quantity.name())))?;
        }
        if let Some(p) = &frame.particles {
            rec.log(ENTITY_CARRIERS, &self.carriers(p)).map_err(rerr("logging the carriers"))?;
        }
        if let Some(f) = &frame.fines {
            rec.log(ENTITY_FINES, &fines(f)).map_err(rerr("logging the fines"))?;
        }
        for png in &frame.section_images {
            let Some(entity) = section_entity(png) else { continue };
            let bytes = std::fs::read(png).map_err(|e| SinkError::Rerun { what: format!("reading the section {}", png.display()), why: e.to_string() })?;
            rec.log(entity, &EncodedImage::new(bytes).with_media_type(MediaType::png())).map_err(rerr(format!("logging the section {}", png.display())))?;
        }
        for e in &frame.events {
            let log = TextLog::new(e.to_json()).with_level(TextLogLevel::INFO);
            rec.log(ENTITY_EVENTS, &log).map_err(rerr(format!("logging the event {}", e.name())))?;
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<(), SinkError> {
        // A run without frames still gets its device.
        self.log_statics()?;
        let flushed = match self.delivery {
            Delivery::Lossless => self.rec.flush_blocking(),
            Delivery::DropWhenFull => self.rec.flush_with_timeout(LIVE_FLUSH_TIMEOUT),
        };
        // The file's footer (its manifest) is written when its sink closes: now, before the run
        // writes summary.json, not at process exit. A no-op for the live stream.
        self.rec.finalize_deferred_sinks();
        flushed.map_err(|e| SinkError::Rerun { what: format!("flushing the {} sink", self.name), why: e.to_string() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Vec3;

    #[test]
    fn speed_colors_run_from_the_first_to_the_last_viridis_stop_and_clamp() {
        assert_eq!(speed_color(0.0, 5.0), VIRIDIS[0]);
        assert_eq!(speed_color(2.5, 5.0), VIRIDIS[2]);
        assert_eq!(speed_color(5.0, 5.0), VIRIDIS[4]);
        assert_eq!(speed_color(50.0, 5.0), VIRIDIS[4]);
        assert_eq!(speed_color(-1.0, 5.0), VIRIDIS[0]);
        assert_eq!(speed_color(f64::NAN, 5.0), VIRIDIS[0]);
        // Halfway between two stops is their mean (rounded).
        let mid = speed_color(0.625, 5.0);
        assert_eq!(mid, std::array::from_fn(|c| ((VIRIDIS[0][c] as f64 + VIRIDIS[1][c] as f64) / 2.0).round() as u8));
        // Viridis brightens monotonically: the green channel never falls with speed.
        let greens: Vec<u8> = (0..=100).map(|k| speed_color(k as f64 * 0.05, 5.0)[1]).collect();
        assert!(greens.windows(2).all(|w| w[0] <= w[1]), "{greens:?}");
    }

    /// A unit cube's six faces as two patches: each patch mesh keeps exactly its triangles, with
    /// its own vertices, and the vertex normals point out of the cube.
    #[test]
    fn split_by_patch_keeps_each_patch_and_outward_normals() {
        let v = |x: f64, y: f64, z: f64| Vec3::new(x, y, z);
        let vertices_m = vec![v(0., 0., 0.), v(1., 0., 0.), v(1., 1., 0.), v(0., 1., 0.), v(0., 0., 1.), v(1., 0., 1.), v(1., 1., 1.), v(0., 1., 1.)];
        // Outward (counter-clockwise seen from outside); the top face (z = 1) is patch 1.
        let triangles = vec![
            [0, 2, 1], [0, 3, 2], // z = 0
            [4, 5, 6], [4, 6, 7], // z = 1
            [0, 1, 5], [0, 5, 4], // y = 0
            [3, 7, 6], [3, 6, 2], // y = 1
            [0, 4, 7], [0, 7, 3], // x = 0
            [1, 2, 6], [1, 6, 5], // x = 1
        ];
        let triangle_patch = vec![0, 0, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0];
        let mesh = Mesh { vertices_m, triangles, triangle_patch, patch_names: vec!["wall".into(), "outlet".into(), "unused".into()] };
        assert!(mesh.signed_volume_m3() > 0.0, "the test cube is outward");
        let parts = split_by_patch(&mesh, &[PatchKind::Wall, PatchKind::Outlet, PatchKind::Inlet]);
        assert_eq!(parts.len(), 2, "a patch without triangles is left out");
        assert_eq!((parts[0].name.as_str(), parts[0].triangles.len(), parts[0].positions.len()), ("wall", 10, 8));
        assert_eq!((parts[1].name.as_str(), parts[1].kind, parts[1].triangles.len(), parts[1].positions.len()), ("outlet", PatchKind::Outlet, 2, 4));
        for p in &parts {
            for (x, n) in p.positions.iter().zip(&p.normals) {
                let out = Vec3::new(x[0] as f64 - 0.5, x[1] as f64 - 0.5, x[2] as f64 - 0.5);
                let n = Vec3::new(n[0] as f64, n[1] as f64, n[2] as f64);
                assert!((n.norm() - 1.0).abs() < 1e-6 && n.dot(&out) > 0.0, "{}: normal {n:?} at {x:?}", p.name);
            }
            assert!(p.triangles.iter().flatten().all(|&i| (i as usize) < p.positions.len()));
        }
        // The top patch alone: every normal is +z.
        assert!(parts[1].normals.iter().all(|n| *n == [0.0, 0.0, 1.0]));
    }

    #[test]
    fn the_view_is_up_against_gravity() {
        assert_eq!(up_axis([0.0, -9.81, 0.0]), ViewCoordinates::RIGHT_HAND_Y_UP());
        assert_eq!(up_axis([0.0, 0.0, -9.81]), ViewCoordinates::RIGHT_HAND_Z_UP());
        assert_eq!(up_axis([9.81, 0.0, 0.0]), ViewCoordinates::RIGHT_HAND_X_DOWN());
        assert_eq!(up_axis([0.0, 0.0, 0.0]), ViewCoordinates::RIGHT_HAND_Z_UP());
    }
}
