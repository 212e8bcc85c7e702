//! The profile figure (PNG) and table: pressure drop (kPa) and flow rate (L/min) against time,
//! the dose-protector threshold and trigger instant marked.

use std::path::Path;

use plotters::prelude::*;

use super::{Drive, ProfileError};

/// `n` rows `(time_s, pressure_drop_pa, flow_rate_lpm)` evenly spaced over [0, t_end] (both ends
/// included; `n` < 2 gives the single row t = 0).
pub fn table(drive: &Drive, t_end_s: f64, n: usize) -> Vec<(f64, f64, f64)> {
    let rows = n.max(1);
    (0..rows)
        .map(|i| {
            let t = if rows == 1 { 0.0 } else { t_end_s * i as f64 / (rows - 1) as f64 };
            (t, drive.pressure_drop_pa(t), drive.flow_rate_lpm(t))
        })
        .collect()
}

/// Number of samples per curve in the figure.
const PLOT_SAMPLES: usize = 1200;

/// Writes a 1200 x 900 PNG with two panels over [0, t_end]: pressure drop (kPa) above, flow rate
/// (L/min) below. `trigger = Some((threshold_pa, time))` draws the threshold as a dashed line in
/// the upper panel and, when `time` is `Some`, the trigger instant as a vertical line in both.
pub fn write_plot_png(
    drive: &Drive,
    t_end_s: f64,
    trigger: Option<(f64, Option<f64>)>,
    path: &Path,
) -> Result<(), ProfileError> {
    let plot_err = |e: &dyn std::fmt::Display| ProfileError::Plot { path: path.to_path_buf(), message: e.to_string() };
    if !(t_end_s.is_finite() && t_end_s > 0.0) {
        return Err(plot_err(&format!("the time span must be > 0 s, found {t_end_s}")));
    }
    crate::io::plot::ensure_fonts();
    let rows = table(drive, t_end_s, PLOT_SAMPLES);
    let dp_kpa: Vec<(f64, f64)> = rows.iter().map(|r| (r.0, r.1 / 1000.0)).collect();
    let q_lpm: Vec<(f64, f64)> = rows.iter().map(|r| (r.0, r.2)).collect();
    let threshold_kpa = trigger.map(|(p, _)| p / 1000.0);
    let trigger_s = trigger.and_then(|(_, t)| t);

    let range = |v: &[(f64, f64)], extra: Option<f64>| {
        let lo = v.iter().map(|p| p.1).chain(extra).fold(0.0, f64::min);
        let hi = v.iter().map(|p| p.1).chain(extra).fold(0.0, f64::max);
        let pad = 0.08 * (hi - lo).max(1e-9);
        (lo - if lo < 0.0 { pad } else { 0.0 })..(hi + pad)
    };

    let root = BitMapBackend::new(path, (1200, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(&e))?;
    let (title_area, body) = root.split_vertically(50);
    title_area
        .draw(&Text::new(
            format!("Inhalation profile: {}", drive.description()),
            (20, 15),
            ("sans-serif", 24).into_font(),
        ))
        .map_err(|e| plot_err(&e))?;
    let panels = body.split_evenly((2, 1));
    let trigger_label = trigger_s.map(|t| format!("threshold reached at {:.1} ms", t * 1000.0));

    let specs = [
        ("pressure drop, inlet - outlet (kPa)", &dp_kpa, range(&dp_kpa, threshold_kpa), RED),
        ("flow rate (L/min)", &q_lpm, range(&q_lpm, None), BLUE),
    ];
    for (panel_index, (panel, (y_desc, data, y_range, colour))) in panels.iter().zip(specs).enumerate() {
        let (y_lo, y_hi) = (y_range.start, y_range.end);
        let mut chart = ChartBuilder::on(panel)
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(80)
            .build_cartesian_2d(0.0..t_end_s, y_range)
            .map_err(|e| plot_err(&e))?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc(y_desc)
            .label_style(("sans-serif", 18))
            .axis_desc_style(("sans-serif", 20))
            .draw()
            .map_err(|e| plot_err(&e))?;
        let name = if panel_index == 0 { "pressure drop" } else { "flow rate" };
        chart
            .draw_series(LineSeries::new(data.iter().copied(), colour.stroke_width(3)))
            .map_err(|e| plot_err(&e))?
            .label(format!("{name} ({})", if drive.native_quantity().name() == name { "imposed" } else { "device model" }))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 25, y)], colour.stroke_width(3)));
        if let (0, Some(th)) = (panel_index, threshold_kpa) {
            chart
                .draw_series(DashedLineSeries::new(vec![(0.0, th), (t_end_s, th)], 10, 6, BLACK.stroke_width(2)))
                .map_err(|e| plot_err(&e))?
                .label(format!("dose protector threshold {th:.2} kPa"))
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 25, y)], BLACK.stroke_width(2)));
        }
        if let (Some(t), Some(label)) = (trigger_s, &trigger_label) {
            let green = RGBColor(0, 140, 0);
            chart
                .draw_series(LineSeries::new(vec![(t, y_lo), (t, y_hi)], green.stroke_width(2)))
                .map_err(|e| plot_err(&e))?
                .label(label.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 25, y)], green.stroke_width(2)));
        }
        // The legend goes where the curve is not: below it when the curve ends high, above it else.
        let end_value = data.last().map_or(0.0, |p| p.1);
        let legend_at = if end_value > 0.5 * (y_lo + y_hi) {
            SeriesLabelPosition::LowerRight
        } else {
            SeriesLabelPosition::UpperRight
        };
        chart
            .configure_series_labels()
            .position(legend_at)
            .label_font(("sans-serif", 18))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|e| plot_err(&e))?;
    }
    root.present().map_err(|e| plot_err(&e))?;
    Ok(())
}
