//! A particle bed on disk (`bed.csv`) and in a picture (`bed.png`).
//!
//! `bed.csv`: a header `id,x_m,y_m,z_m,diameter_m`, then one particle per line, SI, numbers in
//! Rust's shortest round-trip form, so that reading a bed back gives the same bits (a run from a
//! saved bed is the same run). Reading checks every line and names the file, line and column of a
//! bad value.
//!
//! `bed.png`: a side view and a top view of the particles as circles of their true radii over a
//! container outline, axes in mm, equal scales.

use std::path::{Path, PathBuf};

use plotters::prelude::*;

use crate::Vec3;

#[derive(Debug, thiserror::Error)]
pub enum BedError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: {source}")]
    Csv { path: PathBuf, source: csv::Error },
    #[error("{path}: header: expected columns id,x_m,y_m,z_m,diameter_m, found {found}")]
    Header { path: PathBuf, found: String },
    #[error("{path}: line {line}, column {column}: expected {expected}, found '{found}'")]
    Value { path: PathBuf, line: u64, column: &'static str, expected: &'static str, found: String },
    #[error("{path}: no particles")]
    Empty { path: PathBuf },
    #[error("{path}: cannot write the PNG: {problem}")]
    Png { path: PathBuf, problem: String },
}

/// One particle of a bed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BedParticle {
    pub id: u64,
    pub position: Vec3,
    pub diameter_m: f64,
}

const COLUMNS: [&str; 5] = ["id", "x_m", "y_m", "z_m", "diameter_m"];

/// Writes `bed.csv` (module doc).
pub fn write_bed_csv(path: &Path, bed: &[BedParticle]) -> Result<(), BedError> {
    let csv_err = |source| BedError::Csv { path: path.into(), source };
    let mut w = csv::Writer::from_path(path).map_err(csv_err)?;
    w.write_record(COLUMNS).map_err(csv_err)?;
    for p in bed {
        let rec = [p.id.to_string(), format!("{}", p.position.x), format!("{}", p.position.y), format!("{}", p.position.z), format!("{}", p.diameter_m)];
        w.write_record(&rec).map_err(csv_err)?;
    }
    w.flush().map_err(|source| BedError::Io { path: path.into(), source })
}

/// Reads a `bed.csv`.
pub fn read_bed_csv(path: &Path) -> Result<Vec<BedParticle>, BedError> {
    let mut r = csv::Reader::from_path(path).map_err(|source| BedError::Csv { path: path.into(), source })?;
    let header = r.headers().map_err(|source| BedError::Csv { path: path.into(), source })?.clone();
    if header.iter().map(str::trim).ne(COLUMNS) {
        return Err(BedError::Header { path: path.into(), found: header.iter().collect::<Vec<_>>().join(",") });
    }
    let mut bed = Vec::new();
    for (k, rec) in r.records().enumerate() {
        let line = k as u64 + 2;
        let rec = rec.map_err(|source| BedError::Csv { path: path.into(), source })?;
        let field = |i: usize| rec.get(i).unwrap_or("").trim().to_string();
        let id = field(0).parse::<u64>().map_err(|_| BedError::Value {
            path: path.into(),
            line,
            column: "id",
            expected: "an unsigned integer",
            found: field(0),
        })?;
        let mut v = [0.0; 4];
        for (i, slot) in v.iter_mut().enumerate() {
            let text = field(i + 1);
            let x = text.parse::<f64>().ok().filter(|x| x.is_finite());
            let positive_ok = i < 3 || x.is_some_and(|d| d > 0.0);
            *slot = match (x, positive_ok) {
                (Some(x), true) => x,
                _ => {
                    return Err(BedError::Value {
                        path: path.into(),
                        line,
                        column: COLUMNS[i + 1],
                        expected: if i < 3 { "a finite number (m)" } else { "a finite diameter > 0 (m)" },
                        found: text,
                    });
                }
            };
        }
        bed.push(BedParticle { id, position: Vec3::new(v[0], v[1], v[2]), diameter_m: v[3] });
    }
    if bed.is_empty() {
        return Err(BedError::Empty { path: path.into() });
    }
    Ok(bed)
}

/// A container outline in one view: polylines in the view's (horizontal, vertical) coordinates, m.
pub type Outline = Vec<Vec<(f64, f64)>>;

/// One view of a bed: the axis directions it projects onto, its outline and labels.
pub struct BedView {
    pub title: String,
    pub horizontal: Vec3,
    pub vertical: Vec3,
    pub h_label: &'static str,
    pub v_label: &'static str,
    pub outline: Outline,
}

/// Draws the views side by side; particles are filled circles of their true radii, drawn back to
/// front along the viewing direction (`horizontal × vertical`, towards the viewer).
pub fn write_bed_png(path: &Path, title: &str, bed: &[BedParticle], views: &[BedView]) -> Result<(), BedError> {
    crate::io::plot::ensure_fonts();
    let err = |e: &dyn std::fmt::Display| BedError::Png { path: path.into(), problem: e.to_string() };
    let panel_px = 640u32;
    let root = BitMapBackend::new(path, (panel_px * views.len().max(1) as u32, panel_px + 60)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let body = root.titled(title, ("sans-serif", 24)).map_err(|e| err(&e))?;
    let panels = body.split_evenly((1, views.len().max(1)));
    let mm = 1e3;
    for (panel, view) in panels.iter().zip(views) {
        let project = |p: &Vec3| (p.dot(&view.horizontal) * mm, p.dot(&view.vertical) * mm);
        // Equal scales: one square range around everything drawn.
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        let mut grow = |h: f64, v: f64, r: f64| {
            lo = [lo[0].min(h - r), lo[1].min(v - r)];
            hi = [hi[0].max(h + r), hi[1].max(v + r)];
        };
        for p in bed {
            let (h, v) = project(&p.position);
            grow(h, v, 0.5 * p.diameter_m * mm);
        }
        for line in &view.outline {
            for &(h, v) in line {
                grow(h * mm, v * mm, 0.0);
            }
        }
        if !lo[0].is_finite() {
            (lo, hi) = ([-1.0; 2], [1.0; 2]);
        }
        let half = 0.55 * (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1e-3);
        let centre = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])];
        let mut chart = ChartBuilder::on(panel)
            .caption(&view.title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(55)
            .build_cartesian_2d(centre[0] - half..centre[0] + half, centre[1] - half..centre[1] + half)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc(view.h_label)
            .y_desc(view.v_label)
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 17))
            .draw()
            .map_err(|e| err(&e))?;
        let towards_viewer = view.horizontal.cross(&view.vertical);
        let mut order: Vec<usize> = (0..bed.len()).collect();
        order.sort_by(|&a, &b| bed[a].position.dot(&towards_viewer).total_cmp(&bed[b].position.dot(&towards_viewer)));
        let (d_min, d_max) = bed.iter().fold((f64::INFINITY, 0.0f64), |(a, b), p| (a.min(p.diameter_m), b.max(p.diameter_m)));
        for &i in &order {
            let p = &bed[i];
            let (h, v) = project(&p.position);
            let r = 0.5 * p.diameter_m * mm;
            let circle: Vec<(f64, f64)> = (0..32)
                .map(|k| {
                    let a = k as f64 * std::f64::consts::TAU / 32.0;
                    (h + r * a.cos(), v + r * a.sin())
                })
                .collect();
            // Colour by diameter: small blue, large orange.
            let s = if d_max > d_min { (p.diameter_m - d_min) / (d_max - d_min) } else { 0.5 };
            let fill = RGBColor((60.0 + 180.0 * s) as u8, (110.0 + 40.0 * s) as u8, (200.0 - 160.0 * s) as u8);
            chart.draw_series(std::iter::once(Polygon::new(circle.clone(), fill.filled()))).map_err(|e| err(&e))?;
            let mut closed = circle;
            closed.push(closed[0]);
            chart.draw_series(std::iter::once(PathElement::new(closed, BLACK.mix(0.6)))).map_err(|e| err(&e))?;
        }
        for line in &view.outline {
            let pts: Vec<(f64, f64)> = line.iter().map(|&(h, v)| (h * mm, v * mm)).collect();
            chart.draw_series(std::iter::once(PathElement::new(pts, RED.stroke_width(3)))).map_err(|e| err(&e))?;
        }
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}
