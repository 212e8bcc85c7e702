//! Shared plotting setup: PNG figures are drawn with `plotters` (bitmap backend) and text with the
//! DejaVu Sans font bundled in `viz/fonts` (no system font lookup, so figures render the same on
//! every machine).

use std::sync::Once;

static FONT: &[u8] = include_bytes!("../../viz/fonts/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

/// Registers the bundled font as "sans-serif" once per process; call before drawing text.
pub fn ensure_fonts() {
    REGISTER.call_once(|| {
        // The bundled font is a valid TTF, so registration cannot fail for a well-formed build.
        let _ = plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, FONT);
    });
}
