//! The run plots of a coupled run: PNG figures drawn from a run's `series.csv` after the fact.
//!
//! [`write_run_plots`] reads the series (columns found by their header name, any order; other
//! columns are ignored) and writes into the output folder, for whichever columns exist:
//!
//! | file | panels (value against `time_s`, drawn in ms) | columns |
//! |---|---|---|
//! | `plot_emitted_mass.png` | emitted mass (mg); the fines' emitted fraction of those released (-) | `emitted_mass_kg`; `fines_emitted`, `fines_in_device`, `fines_lost` |
//! | `plot_outlet_mass_flow.png` | outlet mass flow (mg/s); fines' outlet flow normalised to a peak of 1 (-) | `outlet_mass_flow_kg_s`; `fines_emitted_in_interval` |
//! | `plot_pressure_drop_flow_rate.png` | pressure drop, inlet - outlet (kPa); flow rate (L/min) | `pressure_drop_pa`; `flow_rate_lpm` |
//!
//! A panel is drawn when its columns are all present, and a figure when at least one of its
//! panels is; a figure with nothing to draw is skipped, as is every figure when the series has
//! fewer than two rows or no `time_s` column. None of these is an error.
//!
//! The fines' emitted fraction is the share of the released fines that left through the outlet,
//!
//! ```text
//! f(t) = fines_emitted / (fines_in_device + fines_emitted + fines_lost)
//! ```
//!
//! (the three columns in one unit, mass or count); rows where no fines are released yet
//! (denominator 0) carry no point. The normalised outlet flow of fines is
//! `fines_emitted_in_interval / max(fines_emitted_in_interval)` over the run, the form of
//! Ponzini et al. (2021), Fig. 14; a run that emits no fines draws it as 0.
//!
//! When the dose protector's opening time is given, every panel marks it with a labelled
//! vertical line (when it falls inside the series' time span).
//!
//! A malformed series (a cell of a column read here that is not a finite number, or a row whose
//! length differs from the header's) is an error naming the file, the row (1 = the first row
//! after the header, with its line in the file) and the column.

use std::collections::BTreeMap;
use std::ops::Range;
use std::path::{Path, PathBuf};

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

#[derive(Debug, thiserror::Error)]
pub enum RunPlotError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: {source}")]
    Csv { path: PathBuf, source: csv::Error },
    #[error("{path}: row {row} (line {line}), column '{column}': {message}")]
    Malformed { path: PathBuf, row: usize, line: u64, column: String, message: String },
    #[error("{path}: cannot draw the plot: {message}")]
    Plot { path: PathBuf, message: String },
}

/// The columns read from series.csv; all others are ignored.
const COLUMNS: [&str; 9] = [
    "time_s",
    "pressure_drop_pa",
    "flow_rate_lpm",
    "emitted_mass_kg",
    "outlet_mass_flow_kg_s",
    "fines_emitted",
    "fines_in_device",
    "fines_lost",
    "fines_emitted_in_interval",
];

/// Figure width in pixels; the height is [`PANEL_HEIGHT_PX`] per panel plus [`TITLE_HEIGHT_PX`].
const WIDTH_PX: u32 = 1200;
const PANEL_HEIGHT_PX: u32 = 425;
const TITLE_HEIGHT_PX: u32 = 50;
/// The strip at the top of each panel that holds its legend.
const LEGEND_HEIGHT_PX: u32 = 30;

const RED: RGBColor = RGBColor(200, 30, 30);
const BLUE: RGBColor = RGBColor(20, 90, 200);
const PURPLE: RGBColor = RGBColor(150, 60, 170);
const ORANGE: RGBColor = RGBColor(200, 120, 0);
const GREEN: RGBColor = RGBColor(0, 140, 0);

/// The columns of series.csv read here, by name, each with one value per row.
struct RunSeries {
    columns: BTreeMap<&'static str, Vec<f64>>,
}

impl RunSeries {
    fn get(&self, name: &str) -> Option<&[f64]> {
        self.columns.get(name).map(Vec::as_slice)
    }

    fn rows(&self) -> usize {
        self.get("time_s").map_or(0, <[f64]>::len)
    }
}

/// Reads the columns of [`COLUMNS`] that the header names.
fn read_series(path: &Path) -> Result<RunSeries, RunPlotError> {
    let csv_err = |source: csv::Error| RunPlotError::Csv { path: path.to_path_buf(), source };
    // `flexible` so that a row of the wrong length reaches the check below, which names the column.
    let mut reader = csv::ReaderBuilder::new().trim(csv::Trim::All).flexible(true).from_path(path).map_err(csv_err)?;
    let header = reader.headers().map_err(csv_err)?.clone();
    let wanted: Vec<(usize, &'static str)> =
        COLUMNS.iter().filter_map(|&name| header.iter().position(|h| h == name).map(|index| (index, name))).collect();
    let mut values: Vec<Vec<f64>> = vec![Vec::new(); wanted.len()];
    for (index, record) in reader.records().enumerate() {
        let record = record.map_err(csv_err)?;
        let row = index + 1;
        let line = record.position().map_or(0, |p| p.line());
        let malformed = |column: String, message: String| RunPlotError::Malformed { path: path.to_path_buf(), row, line, column, message };
        if record.len() < header.len() {
            return Err(malformed(
                header[record.len()].to_string(),
                format!("missing: the row has {} values, the header {} columns", record.len(), header.len()),
            ));
        }
        if record.len() > header.len() {
            let last = header.iter().last().map_or("none".to_string(), |h| format!("'{h}'"));
            return Err(malformed(
                format!("#{} (past the header's last, {last})", header.len() + 1),
                format!("extra value: the row has {} values, the header {} columns", record.len(), header.len()),
            ));
        }
        for (&(column_index, name), column) in wanted.iter().zip(values.iter_mut()) {
            let text = &record[column_index];
            let value: f64 = text.parse().map_err(|_| malformed(name.to_string(), format!("'{text}' is not a number")))?;
            if !value.is_finite() {
                return Err(malformed(name.to_string(), format!("'{text}' is not finite")));
            }
            column.push(value);
        }
    }
    Ok(RunSeries { columns: wanted.iter().map(|&(_, name)| name).zip(values).collect() })
}

/// One curve of a panel: its legend label, points (time in ms, value in the panel's unit), colour.
struct Curve {
    label: String,
    points: Vec<(f64, f64)>,
    colour: RGBColor,
}

/// One panel: the value axis label (with its unit), its range and the curves.
struct Panel {
    y_desc: &'static str,
    y_range: Range<f64>,
    curves: Vec<Curve>,
}

/// One PNG: its file name, what it shows (after the run's title) and its panels, top to bottom.
struct Figure {
    file_name: &'static str,
    subject: &'static str,
    panels: Vec<Panel>,
}

/// From 0 (or below, if the values are) to the largest value, padded by 8 %.
fn range_from_zero(values: impl Iterator<Item = f64> + Clone) -> Range<f64> {
    let lo = values.clone().fold(0.0, f64::min);
    let hi = values.fold(0.0, f64::max);
    let pad = 0.08 * (hi - lo).max(1e-9);
    (lo - if lo < 0.0 { pad } else { 0.0 })..(hi + pad)
}

/// A panel of one column against time, scaled by `scale` into the panel's unit.
fn column_panel(
    series: &RunSeries,
    time_ms: &[f64],
    column: &str,
    scale: f64,
    (y_desc, label, colour): (&'static str, &str, RGBColor),
) -> Option<Panel> {
    let values = series.get(column)?;
    let points: Vec<(f64, f64)> = time_ms.iter().zip(values).map(|(&t, &v)| (t, v * scale)).collect();
    Some(Panel {
        y_desc,
        y_range: range_from_zero(points.iter().map(|p| p.1)),
        curves: vec![Curve { label: label.to_string(), points, colour }],
    })
}

/// The three figures of the module doc, each with the panels whose columns are present.
fn figures(series: &RunSeries) -> Vec<Figure> {
    let time_ms: Vec<f64> = series.get("time_s").unwrap_or(&[]).iter().map(|t| t * 1e3).collect();
    let fraction_of_released = || -> Option<Panel> {
        let (emitted, in_device, lost) = (series.get("fines_emitted")?, series.get("fines_in_device")?, series.get("fines_lost")?);
        let points: Vec<(f64, f64)> = time_ms
            .iter()
            .zip(emitted.iter().zip(in_device).zip(lost))
            .filter_map(|(&t, ((&e, &d), &l))| {
                let released = d + e + l;
                (released > 0.0).then(|| (t, e / released))
            })
            .collect();
        (!points.is_empty()).then(|| Panel {
            y_desc: "fines emitted / released (-)",
            y_range: 0.0..1.05,
            curves: vec![Curve { label: "fines: emitted / (in device + emitted + lost)".into(), points, colour: PURPLE }],
        })
    };
    let normalised_fines_flow = || -> Option<Panel> {
        let per_interval = series.get("fines_emitted_in_interval")?;
        let peak = per_interval.iter().copied().fold(0.0, f64::max);
        let scale = if peak > 0.0 { 1.0 / peak } else { 0.0 };
        let label = if peak > 0.0 { "fines emitted per interval / its peak" } else { "fines emitted per interval (none emitted)" };
        let points = time_ms.iter().zip(per_interval).map(|(&t, &v)| (t, v * scale)).collect();
        Some(Panel {
            y_desc: "normalised outlet flow of fines (-)",
            y_range: 0.0..1.05,
            curves: vec![Curve { label: label.into(), points, colour: ORANGE }],
        })
    };
    vec![
        Figure {
            file_name: "plot_emitted_mass.png",
            subject: "emitted mass",
            panels: [
                column_panel(
                    series,
                    &time_ms,
                    "emitted_mass_kg",
                    1e6,
                    ("emitted mass (mg)", "emitted through the outlet since t = 0", RED),
                ),
                fraction_of_released(),
            ]
            .into_iter()
            .flatten()
            .collect(),
        },
        Figure {
            file_name: "plot_outlet_mass_flow.png",
            subject: "outlet mass flow",
            panels: [
                column_panel(
                    series,
                    &time_ms,
                    "outlet_mass_flow_kg_s",
                    1e6,
                    ("outlet mass flow (mg/s)", "mass flow through the outlet, per output interval", RED),
                ),
                normalised_fines_flow(),
            ]
            .into_iter()
            .flatten()
            .collect(),
        },
        Figure {
            file_name: "plot_pressure_drop_flow_rate.png",
            subject: "pressure drop and flow rate",
            panels: [
                column_panel(series, &time_ms, "pressure_drop_pa", 1e-3, ("pressure drop, inlet - outlet (kPa)", "pressure drop", RED)),
                column_panel(series, &time_ms, "flow_rate_lpm", 1.0, ("flow rate (L/min)", "flow rate", BLUE)),
            ]
            .into_iter()
            .flatten()
            .collect(),
        },
    ]
}

/// Draws the curves' legend in a row across `strip`, from the left edge of the value axis: a
/// line of each curve's colour, then its label.
fn draw_legend<DB: DrawingBackend>(
    strip: &DrawingArea<DB, plotters::coord::Shift>,
    curves: &[Curve],
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let style = TextStyle::from(("sans-serif", 18).into_font()).pos(Pos::new(HPos::Left, VPos::Center));
    let y = LEGEND_HEIGHT_PX as i32 / 2 + 4;
    let mut x = 110;
    for curve in curves {
        strip.draw(&PathElement::new(vec![(x, y), (x + 30, y)], curve.colour.stroke_width(3)))?;
        strip.draw(&Text::new(curve.label.as_str(), (x + 38, y), style.clone()))?;
        let (width, _) = strip.estimate_text_size(&curve.label, &style)?;
        x += 38 + width as i32 + 40;
    }
    Ok(())
}

/// Draws `figure` into `path`: the title above, the panels stacked, time (ms) over `x_range`.
fn draw_figure(figure: &Figure, title: &str, x_range: Range<f64>, opened_ms: Option<f64>, path: &Path) -> Result<(), RunPlotError> {
    let plot_err = |e: &dyn std::fmt::Display| RunPlotError::Plot { path: path.to_path_buf(), message: e.to_string() };
    let height = TITLE_HEIGHT_PX + PANEL_HEIGHT_PX * figure.panels.len() as u32;
    let root = BitMapBackend::new(path, (WIDTH_PX, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(&e))?;
    let (title_area, body) = root.split_vertically(TITLE_HEIGHT_PX);
    title_area
        .draw(&Text::new(format!("{title}: {}", figure.subject), (20, 15), ("sans-serif", 24).into_font()))
        .map_err(|e| plot_err(&e))?;
    let panel_areas = body.split_evenly((figure.panels.len(), 1));
    // The label goes right of the line, or left of it when the line is in the right third.
    let x_span = x_range.end - x_range.start;
    let opened = opened_ms.filter(|t| x_range.contains(t) || *t == x_range.end);
    for (area, panel) in panel_areas.iter().zip(&figure.panels) {
        let (y_lo, y_hi) = (panel.y_range.start, panel.y_range.end);
        // The legend is a strip above the chart, so that it never hides a curve.
        let (legend_strip, chart_area) = area.split_vertically(LEGEND_HEIGHT_PX);
        draw_legend(&legend_strip, &panel.curves).map_err(|e| plot_err(&e))?;
        let mut chart = ChartBuilder::on(&chart_area)
            .margin(15)
            .margin_top(5)
            .margin_right(35)
            .x_label_area_size(50)
            .y_label_area_size(90)
            .build_cartesian_2d(x_range.clone(), panel.y_range.clone())
            .map_err(|e| plot_err(&e))?;
        chart
            .configure_mesh()
            .x_desc("time (ms)")
            .y_desc(panel.y_desc)
            .label_style(("sans-serif", 18))
            .axis_desc_style(("sans-serif", 20))
            .draw()
            .map_err(|e| plot_err(&e))?;
        for curve in &panel.curves {
            chart
                .draw_series(LineSeries::new(curve.points.iter().copied(), curve.colour.stroke_width(2)))
                .map_err(|e| plot_err(&e))?;
        }
        if let Some(t) = opened {
            chart
                .draw_series(DashedLineSeries::new(vec![(t, y_lo), (t, y_hi)], 10, 6, GREEN.stroke_width(2)))
                .map_err(|e| plot_err(&e))?;
            let left = t > x_range.start + 0.67 * x_span;
            let (offset, anchor) = if left { ((-8, 6), HPos::Right) } else { ((8, 6), HPos::Left) };
            let style = TextStyle::from(("sans-serif", 18).into_font()).color(&GREEN).pos(Pos::new(anchor, VPos::Top));
            chart
                .draw_series(std::iter::once(
                    EmptyElement::at((t, y_hi)) + Text::new(format!("dose protector opens, {t:.1} ms"), offset, style),
                ))
                .map_err(|e| plot_err(&e))?;
        }
    }
    root.present().map_err(|e| plot_err(&e))?;
    Ok(())
}

/// Reads `series_csv` and writes the run plots of the module doc into `out_dir` (created if
/// needed), titled `title`, with the dose protector's opening at `dose_protector_opened_s`
/// marked when given. Returns the paths written, in the order of the module doc's table.
pub fn write_run_plots(
    series_csv: &Path,
    out_dir: &Path,
    title: &str,
    dose_protector_opened_s: Option<f64>,
) -> Result<Vec<PathBuf>, RunPlotError> {
    let series = read_series(series_csv)?;
    if series.rows() < 2 {
        return Ok(Vec::new());
    }
    let time_ms: Vec<f64> = series.get("time_s").unwrap_or(&[]).iter().map(|t| t * 1e3).collect();
    let t_first = time_ms.iter().copied().fold(f64::INFINITY, f64::min);
    let t_last = time_ms.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    // A series whose rows share one time still gets an axis of non-zero length.
    let x_range = t_first..t_last.max(t_first + 1e-6);
    let figures: Vec<Figure> = figures(&series).into_iter().filter(|f| !f.panels.is_empty()).collect();
    if !figures.is_empty() {
        std::fs::create_dir_all(out_dir).map_err(|source| RunPlotError::Io { path: out_dir.to_path_buf(), source })?;
    }
    crate::io::plot::ensure_fonts();
    let opened_ms = dose_protector_opened_s.map(|t| t * 1e3);
    let mut written = Vec::with_capacity(figures.len());
    for figure in &figures {
        let path = out_dir.join(figure.file_name);
        draw_figure(figure, title, x_range.clone(), opened_ms, &path)?;
        written.push(path);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    //! The run plots from synthetic series: each figure is written for the columns present and
    //! only for them, at the size its panel count gives, with more than the background in it; a
    //! malformed cell or row is refused with its row and column named. A figure that came out
    //! blank (an empty range, a curve drawn off the chart) would fail the colour counts below,
    //! which ask for the curves' own colours, not only for some non-white pixel.

    use super::*;

    /// A coupled run's series: the drive columns, the DEM's outlet columns and the fines'.
    fn full_series() -> String {
        let mut s = String::from(concat!(
            "time_s,pressure_drop_pa,flow_rate_lpm,inhaled_volume_l,dose_protector_open,",
            "emitted_mass_kg,outlet_mass_flow_kg_s,lost_mass_kg,",
            "fines_emitted,fines_in_device,fines_lost,fines_emitted_in_interval\n",
        ));
        let (mut emitted_kg, mut fines_emitted) = (0.0f64, 0.0f64);
        for i in 0..=60 {
            let t = i as f64 * 1e-3;
            let dp = 4000.0 * (t / 0.015).min(1.0);
            let q = 60.0 * (dp / 4000.0).sqrt();
            let open = t >= 0.02;
            // Mass leaves the outlet from 25 ms on, peaking at 35 ms.
            let flow_kg_s = if t > 0.025 { 2e-3 * (-(t - 0.035f64).powi(2) / 1e-4).exp() } else { 0.0 };
            emitted_kg += flow_kg_s * 1e-3;
            let fines_interval = if t > 0.025 { (50.0 * (-(t - 0.035f64).powi(2) / 5e-5).exp()).round() } else { 0.0 };
            fines_emitted += fines_interval;
            let released = if open { 1000.0f64.min(fines_emitted + 200.0) } else { 0.0 };
            let lost = (0.05 * fines_emitted).round();
            let in_device = (released - fines_emitted - lost).max(0.0);
            s.push_str(&format!(
                "{t},{dp},{q},{},{},{emitted_kg},{flow_kg_s},0,{fines_emitted},{in_device},{lost},{fines_interval}\n",
                q * t / 60.0,
                u8::from(open)
            ));
        }
        s
    }

    fn write(dir: &Path, text: &str) -> PathBuf {
        let path = dir.join("series.csv");
        std::fs::write(&path, text).expect("write the synthetic series");
        path
    }

    /// Decodes a PNG: its size and RGB pixels.
    fn decode(path: &Path) -> ((u32, u32), Vec<[u8; 3]>) {
        let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).expect("open the PNG")));
        let mut reader = decoder.read_info().expect("a PNG header");
        let mut buf = vec![0; reader.output_buffer_size().expect("a buffer size")];
        let info = reader.next_frame(&mut buf).expect("a PNG frame");
        let pixels = buf[..info.buffer_size()].chunks(info.color_type.samples()).map(|p| [p[0], p[1], p[2]]).collect();
        ((info.width, info.height), pixels)
    }

    /// The number of pixels close to `colour` (antialiased edges included).
    fn count_near(pixels: &[[u8; 3]], colour: RGBColor) -> usize {
        let c = [colour.0, colour.1, colour.2];
        pixels.iter().filter(|p| p.iter().zip(c).all(|(&a, b)| a.abs_diff(b) < 30)).count()
    }

    #[test]
    fn coupled_series_gives_three_two_panel_figures_with_their_curves() {
        let dir = tempfile::tempdir().expect("a temp dir");
        let csv = write(dir.path(), &full_series());
        let out = dir.path().join("plots");
        let written = write_run_plots(&csv, &out, "rig 60 ms", Some(0.02)).expect("the run plots");
        let names: Vec<_> = written.iter().map(|p| p.file_name().and_then(|n| n.to_str()).unwrap_or("").to_string()).collect();
        assert_eq!(names, ["plot_emitted_mass.png", "plot_outlet_mass_flow.png", "plot_pressure_drop_flow_rate.png"]);
        let two_panels = (WIDTH_PX, TITLE_HEIGHT_PX + 2 * PANEL_HEIGHT_PX);
        for (path, lower_colour) in written.iter().zip([PURPLE, ORANGE, BLUE]) {
            let (size, pixels) = decode(path);
            assert_eq!(size, two_panels, "{}", path.display());
            let white = pixels.iter().filter(|p| **p == [255, 255, 255]).count();
            assert!(white < pixels.len() * 98 / 100, "{}: {white} of {} pixels white", path.display(), pixels.len());
            for (name, colour) in [("upper curve", RED), ("lower curve", lower_colour), ("dose protector line", GREEN)] {
                let n = count_near(&pixels, colour);
                assert!(n > 300, "{}: {name}: only {n} pixels of its colour", path.display());
            }
        }
        if let Ok(keep) = std::env::var("DPISIM_KEEP_PNG") {
            for path in &written {
                let _ = std::fs::copy(path, Path::new(&keep).join(path.file_name().unwrap_or_default()));
            }
        }
    }

    #[test]
    fn series_without_particle_columns_gives_only_the_pressure_and_flow_plot() {
        let dir = tempfile::tempdir().expect("a temp dir");
        let mut text = String::from("time_s,pressure_drop_pa,flow_rate_lpm,inhaled_volume_l,dose_protector_open\n");
        for i in 0..=40 {
            let t = i as f64 * 1e-3;
            text.push_str(&format!("{t},{},{},0,0\n", 4000.0 * (t / 0.01).min(1.0), 60.0 * (t / 0.01).min(1.0)));
        }
        let csv = write(dir.path(), &text);
        let written = write_run_plots(&csv, dir.path(), "drive only", None).expect("the run plots");
        assert_eq!(written, [dir.path().join("plot_pressure_drop_flow_rate.png")]);
        assert!(!dir.path().join("plot_emitted_mass.png").exists());
        assert!(!dir.path().join("plot_outlet_mass_flow.png").exists());
        let (size, pixels) = decode(&written[0]);
        assert_eq!(size, (WIDTH_PX, TITLE_HEIGHT_PX + 2 * PANEL_HEIGHT_PX));
        assert!(count_near(&pixels, RED) > 300 && count_near(&pixels, BLUE) > 300);
        assert_eq!(count_near(&pixels, GREEN), 0, "no dose protector line was asked for");
    }

    #[test]
    fn carrier_without_fines_gives_one_panel_figures() {
        let dir = tempfile::tempdir().expect("a temp dir");
        let text = "time_s,emitted_mass_kg,outlet_mass_flow_kg_s\n0,0,0\n0.001,1e-6,1e-3\n0.002,3e-6,2e-3\n";
        let csv = write(dir.path(), text);
        let written = write_run_plots(&csv, dir.path(), "carrier only", Some(0.0005)).expect("the run plots");
        assert_eq!(written.len(), 2);
        for path in &written {
            let (size, pixels) = decode(path);
            assert_eq!(size, (WIDTH_PX, TITLE_HEIGHT_PX + PANEL_HEIGHT_PX), "{}", path.display());
            assert!(count_near(&pixels, RED) > 300, "{}", path.display());
        }
    }

    #[test]
    fn series_of_fewer_than_two_rows_writes_nothing() {
        let dir = tempfile::tempdir().expect("a temp dir");
        let out = dir.path().join("plots");
        for text in ["time_s,pressure_drop_pa,flow_rate_lpm\n", "time_s,pressure_drop_pa,flow_rate_lpm\n0,100,5\n"] {
            let csv = write(dir.path(), text);
            assert_eq!(write_run_plots(&csv, &out, "short", Some(0.0)).expect("no error"), Vec::<PathBuf>::new());
        }
        assert!(!out.exists(), "no figure, so no folder either");
    }

    #[test]
    fn non_numeric_cell_is_refused_with_its_row_and_column() {
        let dir = tempfile::tempdir().expect("a temp dir");
        let csv = write(dir.path(), "time_s,pressure_drop_pa,flow_rate_lpm\n0,0,0\n0.001,100,5\n0.002,200,fast\n");
        let err = write_run_plots(&csv, dir.path(), "bad", None).expect_err("a malformed series");
        match &err {
            RunPlotError::Malformed { path, row, line, column, .. } => {
                assert_eq!((path, *row, *line, column.as_str()), (&csv, 3, 4, "flow_rate_lpm"));
            }
            other => panic!("expected Malformed, got {other:?}"),
        }
        let message = err.to_string();
        assert!(message.contains("series.csv") && message.contains("row 3") && message.contains("'fast'"), "{message}");
    }

    #[test]
    fn row_of_the_wrong_length_is_refused_with_its_row_and_column() {
        let dir = tempfile::tempdir().expect("a temp dir");
        let csv = write(dir.path(), "time_s,pressure_drop_pa,flow_rate_lpm\n0,0,0\n0.001,100\n");
        match write_run_plots(&csv, dir.path(), "short row", None) {
            Err(RunPlotError::Malformed { row: 2, line: 3, column, .. }) => assert_eq!(column, "flow_rate_lpm"),
            other => panic!("expected Malformed at row 2, got {other:?}"),
        }
        let csv = write(dir.path(), "time_s,pressure_drop_pa\n0,0\n0.001,100,7\n");
        let err = write_run_plots(&csv, dir.path(), "long row", None).expect_err("a malformed series");
        assert!(matches!(&err, RunPlotError::Malformed { row: 2, column, .. } if column.contains("#3")), "{err}");
    }

    #[test]
    fn non_finite_cell_is_refused() {
        let dir = tempfile::tempdir().expect("a temp dir");
        let csv = write(dir.path(), "time_s,emitted_mass_kg\n0,0\n0.001,NaN\n");
        let err = write_run_plots(&csv, dir.path(), "nan", None).expect_err("a non-finite value");
        assert!(matches!(&err, RunPlotError::Malformed { row: 2, column, .. } if column == "emitted_mass_kg"), "{err}");
    }
}
