//! Three mid-plane sections of a voxelisation in one PNG: the fluid fraction in grey (white =
//! fluid, dark = solid), cells at inlets green and at outlets red (cut cells tagged with the
//! patch, and cells behind open domain-boundary faces), axes in mm.

use std::path::Path;

use plotters::prelude::*;

use super::voxel::{NO_PATCH, Voxels};
use super::{GeometryError, PatchKind};

/// One section: cell colours on a regular 2-D grid, horizontal and vertical axes.
pub(crate) struct Section {
    pub(crate) title: String,
    pub(crate) h_label: &'static str,
    pub(crate) v_label: &'static str,
    pub(crate) h_range_mm: (f64, f64),
    pub(crate) v_range_mm: (f64, f64),
    pub(crate) cell_mm: f64,
    /// (column, row, colour)
    pub(crate) cells: Vec<(usize, usize, RGBColor)>,
}

fn colour(v: &Voxels, c: usize, boundary_patch: Option<u16>) -> RGBColor {
    let kind = |p: u16| if p == NO_PATCH { None } else { v.patches.get(p as usize).map(|q| q.kind) };
    let tag = kind(v.cell_patch[c]).or(boundary_patch.and_then(kind));
    let f = v.fluid_fraction[c];
    match tag {
        Some(PatchKind::Inlet) => RGBColor(30, 170, 60),
        Some(PatchKind::Outlet) => RGBColor(210, 40, 40),
        _ => {
            let g = (60.0 + 195.0 * f).round() as u8;
            RGBColor(g, g, g)
        }
    }
}

/// Patch of an open domain-boundary face of cell (i,j,k), if any.
fn boundary_patch(v: &Voxels, i: usize, j: usize, k: usize) -> Option<u16> {
    let [nx, ny, _] = v.dims;
    let fx = |i: usize| v.face_patch_x[i + (nx + 1) * (j + ny * k)];
    let fy = |j: usize| v.face_patch_y[i + nx * (j + (ny + 1) * k)];
    let fz = |k: usize| v.face_patch_z[i + nx * (j + ny * k)];
    [fx(i), fx(i + 1), fy(j), fy(j + 1), fz(k), fz(k + 1)].into_iter().find(|&p| p != NO_PATCH)
}

pub(crate) fn write_sections_png(v: &Voxels, path: &Path) -> Result<(), GeometryError> {
    let [nx, ny, nz] = v.dims;
    let h = v.cell_size_m;
    let mm = |m: f64| m * 1e3;
    let o = v.origin_m;
    let idx_of = |x: f64, axis: usize, n: usize| (((x - o[axis]) / h).floor().max(0.0) as usize).min(n - 1);
    let c = v.section_planes_m;
    let (i0, j0, k0) = (idx_of(c.x, 0, nx), idx_of(c.y, 1, ny), idx_of(c.z, 2, nz));
    let range = |axis: usize, n: usize| (mm(o[axis]), mm(o[axis] + n as f64 * h));
    // The cells of one plane, walked with the vertical index outermost; `at(h, v)` is the (i, j, k)
    // of horizontal index h and vertical index v.
    let plane = |n_h: usize, n_v: usize, at: &dyn Fn(usize, usize) -> (usize, usize, usize)| {
        let mut cells = Vec::with_capacity(n_h * n_v);
        for b in 0..n_v {
            for a in 0..n_h {
                let (i, j, k) = at(a, b);
                cells.push((a, b, colour(v, v.cell_index(i, j, k), boundary_patch(v, i, j, k))));
            }
        }
        cells
    };
    let sections = vec![
        // x = 0: y horizontal, z vertical.
        Section { title: format!("x = {:.2} mm", mm(o.x + (i0 as f64 + 0.5) * h)), h_label: "y (mm)", v_label: "z (mm)",
            h_range_mm: range(1, ny), v_range_mm: range(2, nz), cell_mm: mm(h), cells: plane(ny, nz, &|j, k| (i0, j, k)) },
        // z = 0: y horizontal, x vertical.
        Section { title: format!("z = {:.2} mm", mm(o.z + (k0 as f64 + 0.5) * h)), h_label: "y (mm)", v_label: "x (mm)",
            h_range_mm: range(1, ny), v_range_mm: range(0, nx), cell_mm: mm(h), cells: plane(ny, nx, &|j, i| (i, j, k0)) },
        // y = section plane: x horizontal, z vertical.
        Section { title: format!("y = {:.2} mm", mm(o.y + (j0 as f64 + 0.5) * h)), h_label: "x (mm)", v_label: "z (mm)",
            h_range_mm: range(0, nx), v_range_mm: range(2, nz), cell_mm: mm(h), cells: plane(nx, nz, &|i, k| (i, j0, k)) },
    ];

    let lines = [
        (RGBColor(255, 255, 255), "fluid (fraction 1)".to_string()),
        (RGBColor(60, 60, 60), "solid (fraction 0); greys: cut cells".to_string()),
        (RGBColor(30, 170, 60), "inlet patch".to_string()),
        (RGBColor(210, 40, 40), "outlet patch".to_string()),
    ];
    let info = format!("grid {} x {} x {}, h = {} mm", nx, ny, nz, mm(h));
    render_sections(path, &sections, &lines, &info)
}

/// Draws three sections (two on the left, one top right) and a legend of colour swatches with
/// their text and one line of `info` below it (bottom right) into a 1600 x 1000 PNG. Shared by
/// the geometry sections and the fluid fields (`sim::fluid_sections`).
pub(crate) fn render_sections(path: &Path, sections: &[Section], lines: &[(RGBColor, String)], info: &str) -> Result<(), GeometryError> {
    crate::io::plot::ensure_fonts();
    let err = |e: String| GeometryError::Png { file: path.display().to_string(), problem: e };
    let root = BitMapBackend::new(path, (1600, 1000)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let (left, right) = root.split_horizontally(1100);
    let (a, b) = left.split_vertically(500);
    let (c, legend) = right.split_vertically(500);
    for (area, s) in [a, b, c].iter().zip(sections.iter()) {
        let mut chart = ChartBuilder::on(area)
            .caption(&s.title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d(s.h_range_mm.0..s.h_range_mm.1, s.v_range_mm.0..s.v_range_mm.1)
            .map_err(|e| err(e.to_string()))?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc(s.h_label)
            .y_desc(s.v_label)
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 17))
            .draw()
            .map_err(|e| err(e.to_string()))?;
        let (h0, v0, d) = (s.h_range_mm.0, s.v_range_mm.0, s.cell_mm);
        chart
            .draw_series(s.cells.iter().map(|&(col, row, colour)| {
                let x = h0 + col as f64 * d;
                let y = v0 + row as f64 * d;
                Rectangle::new([(x, y), (x + d, y + d)], colour.filled())
            }))
            .map_err(|e| err(e.to_string()))?;
    }
    let style = ("sans-serif", 18).into_font();
    for (n, (col, text)) in lines.iter().enumerate() {
        let y = 40 + 34 * n as i32;
        legend.draw(&Rectangle::new([(30, y), (56, y + 22)], col.filled())).map_err(|e| err(e.to_string()))?;
        legend.draw(&Rectangle::new([(30, y), (56, y + 22)], BLACK)).map_err(|e| err(e.to_string()))?;
        legend.draw(&Text::new(text.as_str(), (66, y + 2), style.clone())).map_err(|e| err(e.to_string()))?;
    }
    let below = 40 + 34 * lines.len() as i32 + 10;
    legend.draw(&Text::new(info, (30, below), style.clone())).map_err(|e| err(e.to_string()))?;
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}
