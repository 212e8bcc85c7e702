//! Mid-plane sections of the fluid fields as PNG, drawn by the geometry's section renderer
//! (`geometry::sections::render_sections`): the same three planes as `dpisim geometry --png`
//! (for the rig x = 0 and z = 0 through the pipe axis, y at mid-inlet height), one PNG per field:
//!
//! - `speed`: |u| at the cell centres (m/s), 0 → max;
//! - `axial`: u_y, along the pipe axis (m/s);
//! - `tangential`: u_theta = (z' u_x - x' u_z) / r, positive for a rotation about +y by the
//!   right-hand rule (x' = x - x_axis, z' = z - z_axis, r = sqrt(x'^2 + z'^2)) (m/s);
//! - `radial`: u_r = (x' u_x + z' u_z) / r, positive away from the axis (m/s);
//! - `pressure`: p relative to ambient (Pa).
//!
//! Cell-centre velocities are the means of the two face values per component. Signed fields use
//! a blue-white-red scale symmetric about 0 with the largest |value| in the three planes; speed
//! and pressure a dark-blue-to-yellow scale over their range. Cells whose centre is in a wall
//! are grey. Files: `sections/t<time in ms>ms_<field>.png`.
//!
//! The same planes as VTK beside them, one legacy ASCII file per plane and time,
//! `sections/t<time in ms>ms_plane_<x|y|z>.vtk` (`DATASET STRUCTURED_POINTS`, readable by
//! ParaView, VisIt and the `vtk` Python module): the plane is a slab one cell thick, its cells
//! the grid's own, with `ORIGIN` (the slab's low corner) and `SPACING` (the cell size) in metres,
//! so it lies where it does in the device. `CELL_DATA` (x fastest, then y, then z): the five
//! fields as `speed_m_s`, `axial_m_s`, `tangential_m_s`, `radial_m_s`, `pressure_pa`, the vector
//! `velocity_m_s` (the cell-centre velocity), and `fluid` (1 where the cell centre is in the
//! fluid, 0 in a wall, where every other field is written as 0). Values are written with Rust's
//! shortest round-trip formatting, so they read back bit for bit.

use std::path::{Path, PathBuf};

use plotters::style::RGBColor;

use super::fluid_scene::FluidScene;
use crate::Vec3;
use crate::geometry::GeometryError;
use crate::geometry::sections::{Section, render_sections};

const SOLID: RGBColor = RGBColor(150, 150, 150);

/// Sequential scale (dark blue → teal → yellow), `s` in [0, 1].
fn sequential(s: f64) -> RGBColor {
    const STOPS: [(f64, [f64; 3]); 5] =
        [(0.0, [48.0, 18.0, 110.0]), (0.25, [40.0, 90.0, 160.0]), (0.5, [30.0, 150.0, 140.0]), (0.75, [120.0, 200.0, 80.0]), (1.0, [250.0, 230.0, 40.0])];
    lerp_stops(&STOPS, s)
}

/// Diverging scale (blue → white → red), `s` in [-1, 1].
fn diverging(s: f64) -> RGBColor {
    const STOPS: [(f64, [f64; 3]); 3] = [(0.0, [40.0, 70.0, 190.0]), (0.5, [250.0, 250.0, 250.0]), (1.0, [200.0, 30.0, 30.0])];
    lerp_stops(&STOPS, 0.5 * (s + 1.0))
}

fn lerp_stops(stops: &[(f64, [f64; 3])], s: f64) -> RGBColor {
    let s = if s.is_finite() { s.clamp(0.0, 1.0) } else { 0.0 };
    let k = stops.windows(2).position(|w| s <= w[1].0).unwrap_or(stops.len() - 2);
    let (a, b) = (stops[k], stops[k + 1]);
    let f = (s - a.0) / (b.0 - a.0);
    let c = |i: usize| (a.1[i] + f * (b.1[i] - a.1[i])).round() as u8;
    RGBColor(c(0), c(1), c(2))
}

#[derive(Clone, Copy)]
enum Field {
    Speed,
    Axial,
    Tangential,
    Radial,
    Pressure,
}

/// The fields drawn, in the order of [`write`]; a file's name ends in `_<field>.png`.
pub const FIELD_NAMES: [&str; 5] = ["speed", "axial", "tangential", "radial", "pressure"];

impl Field {
    const ALL: [Field; 5] = [Field::Speed, Field::Axial, Field::Tangential, Field::Radial, Field::Pressure];
    fn name(self) -> &'static str {
        FIELD_NAMES[self as usize]
    }
    fn label(self) -> &'static str {
        match self {
            Field::Speed => "velocity magnitude |u| (m/s)",
            Field::Axial => "axial velocity u_y (m/s)",
            Field::Tangential => "tangential velocity u_theta (m/s)",
            Field::Radial => "radial velocity u_r (m/s)",
            Field::Pressure => "pressure p (Pa, ambient = 0)",
        }
    }
    fn signed(self) -> bool {
        matches!(self, Field::Axial | Field::Tangential | Field::Radial)
    }
}

/// The cell index of each section plane: the cells holding the planes' x, y and z.
fn plane_cells(scene: &FluidScene) -> [usize; 3] {
    let d = scene.solver.domain();
    let planes = scene.section_planes_m();
    let idx_of = |axis: usize| (((planes[axis] - d.origin_m[axis]) / d.cell_size_m).floor().max(0.0) as usize).min(d.n_cells[axis] - 1);
    [idx_of(0), idx_of(1), idx_of(2)]
}

/// The value of `field` in cell `c`; `None` where the cell centre is in a wall.
fn value(scene: &FluidScene, field: Field, c: [usize; 3]) -> Option<f64> {
    let d = scene.solver.domain();
    let ci = d.cell_index(c[0], c[1], c[2]);
    if !scene.is_fluid_cell(ci) {
        return None;
    }
    if let Field::Pressure = field {
        return Some(scene.state.p_cell_pa[ci]);
    }
    let u = scene.cell_velocity(c);
    let x = d.cell_centre_m(c[0], c[1], c[2]);
    let axis = scene.section_planes_m();
    let (xr, zr) = (x.x - axis.x, x.z - axis.z);
    let r = (xr * xr + zr * zr).sqrt();
    Some(match field {
        Field::Speed => u.norm(),
        Field::Axial => u.y,
        Field::Tangential => if r > 0.0 { (zr * u.x - xr * u.z) / r } else { 0.0 },
        Field::Radial => if r > 0.0 { (xr * u.x + zr * u.z) / r } else { 0.0 },
        Field::Pressure => unreachable!("handled above"),
    })
}

/// Writes the three planes of the current state as legacy VTK into `folder` (module doc);
/// returns their paths.
pub(crate) fn write_vtk(scene: &FluidScene, folder: &Path) -> std::io::Result<Vec<PathBuf>> {
    use std::fmt::Write as _;
    let d = scene.solver.domain();
    let h = d.cell_size_m;
    let cut = plane_cells(scene);
    let mut written = Vec::new();
    for (axis, name) in ["x", "y", "z"].iter().enumerate() {
        // The slab: every cell across the plane, the one cell `cut[axis]` along its normal.
        let (mut lo, mut n) = ([0usize; 3], d.n_cells);
        lo[axis] = cut[axis];
        n[axis] = 1;
        let cells: Vec<[usize; 3]> =
            (0..n[2]).flat_map(move |k| (0..n[1]).flat_map(move |j| (0..n[0]).map(move |i| [lo[0] + i, lo[1] + j, lo[2] + k]))).collect();
        let corner = d.origin_m + Vec3::new(lo[0] as f64, lo[1] as f64, lo[2] as f64) * h;
        let mut text = String::new();
        let _ = writeln!(text, "# vtk DataFile Version 3.0");
        let _ = writeln!(text, "dpisim fluid section {name} = {:e} m, t = {:e} s", d.cell_centre_m(cut[0], cut[1], cut[2])[axis], scene.state.time_s);
        let _ = writeln!(text, "ASCII\nDATASET STRUCTURED_POINTS");
        let _ = writeln!(text, "DIMENSIONS {} {} {}", n[0] + 1, n[1] + 1, n[2] + 1);
        let _ = writeln!(text, "ORIGIN {:e} {:e} {:e}", corner.x, corner.y, corner.z);
        let _ = writeln!(text, "SPACING {h:e} {h:e} {h:e}");
        let _ = writeln!(text, "CELL_DATA {}", cells.len());
        for (field, unit) in Field::ALL.into_iter().zip(["m_s", "m_s", "m_s", "m_s", "pa"]) {
            let _ = writeln!(text, "SCALARS {}_{unit} double 1\nLOOKUP_TABLE default", field.name());
            for c in &cells {
                let _ = writeln!(text, "{:e}", value(scene, field, *c).unwrap_or(0.0));
            }
        }
        let _ = writeln!(text, "VECTORS velocity_m_s double");
        for c in &cells {
            let fluid = scene.is_fluid_cell(d.cell_index(c[0], c[1], c[2]));
            let u = if fluid { scene.cell_velocity(*c) } else { Vec3::zeros() };
            let _ = writeln!(text, "{:e} {:e} {:e}", u.x, u.y, u.z);
        }
        let _ = writeln!(text, "SCALARS fluid int 1\nLOOKUP_TABLE default");
        for c in &cells {
            let _ = writeln!(text, "{}", u8::from(scene.is_fluid_cell(d.cell_index(c[0], c[1], c[2]))));
        }
        let path = folder.join(format!("t{:09.4}ms_plane_{name}.vtk", scene.state.time_s * 1e3));
        std::fs::write(&path, text).map_err(|e| std::io::Error::new(e.kind(), format!("{}: {e}", path.display())))?;
        written.push(path);
    }
    Ok(written)
}

/// Writes the five field PNGs of the current state into `folder`; returns their paths.
pub(crate) fn write(scene: &FluidScene, folder: &Path) -> Result<Vec<PathBuf>, GeometryError> {
    let d = scene.solver.domain();
    let [nx, ny, nz] = d.n_cells;
    let h = d.cell_size_m;
    let o = d.origin_m;
    let [i0, j0, k0] = plane_cells(scene);
    // The three planes as (horizontal count, vertical count, cell of (h, v)).
    let at_x = |a: usize, b: usize| [i0, a, b];
    let at_z = |a: usize, b: usize| [b, a, k0];
    let at_y = |a: usize, b: usize| [a, j0, b];
    let plane_list: [(usize, usize, &dyn Fn(usize, usize) -> [usize; 3]); 3] = [(ny, nz, &at_x), (ny, nx, &at_z), (nx, nz, &at_y)];
    let mm = |m: f64| m * 1e3;
    let range = |axis: usize, n: usize| (mm(o[axis]), mm(o[axis] + n as f64 * h));
    let mut written = Vec::new();
    for field in Field::ALL {
        let values: Vec<Vec<(usize, usize, Option<f64>)>> = plane_list
            .iter()
            .map(|(n_h, n_v, at)| {
                let mut cells = Vec::with_capacity(n_h * n_v);
                for b in 0..*n_v {
                    for a in 0..*n_h {
                        cells.push((a, b, value(scene, field, at(a, b))));
                    }
                }
                cells
            })
            .collect();
        let all = values.iter().flatten().filter_map(|c| c.2);
        let (lo, hi) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
        let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (0.0, 0.0) };
        let (lo, hi) = if field.signed() { let m = lo.abs().max(hi.abs()); (-m, m) } else if matches!(field, Field::Speed) { (0.0, hi) } else { (lo, hi) };
        let span = if hi > lo { hi - lo } else { 1.0 };
        let colour = |v: f64| if field.signed() { diverging(v / (0.5 * span)) } else { sequential((v - lo) / span) };
        let sections: Vec<Section> = values
            .into_iter()
            .enumerate()
            .map(|(p, cells)| {
                let cells = cells.into_iter().map(|(a, b, v)| (a, b, v.map_or(SOLID, colour))).collect();
                let (title, h_label, v_label, h_range_mm, v_range_mm) = match p {
                    0 => (format!("x = {:.2} mm", mm(o.x + (i0 as f64 + 0.5) * h)), "y (mm)", "z (mm)", range(1, ny), range(2, nz)),
                    1 => (format!("z = {:.2} mm", mm(o.z + (k0 as f64 + 0.5) * h)), "y (mm)", "x (mm)", range(1, ny), range(0, nx)),
                    _ => (format!("y = {:.2} mm", mm(o.y + (j0 as f64 + 0.5) * h)), "x (mm)", "z (mm)", range(0, nx), range(2, nz)),
                };
                Section { title, h_label, v_label, h_range_mm, v_range_mm, cell_mm: mm(h), cells }
            })
            .collect();
        let mut lines = vec![(RGBColor(255, 255, 255), field.label().to_string())];
        for s in 0..=8 {
            let v = hi - span * s as f64 / 8.0;
            lines.push((colour(v), format!("{v:.4}")));
        }
        lines.push((SOLID, "wall (cell centre in the solid)".to_string()));
        let info = format!("t = {:.4} ms, grid {nx} x {ny} x {nz}, h = {} mm", scene.state.time_s * 1e3, mm(h));
        let path = folder.join(format!("t{:09.4}ms_{}.png", scene.state.time_s * 1e3, field.name()));
        render_sections(&path, &sections, &lines, &info)?;
        written.push(path);
    }
    Ok(written)
}
