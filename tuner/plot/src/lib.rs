//! PNG figures on plotters: grids of line panels ([`Figure`]) and heat maps ([`Heatmap`]).
//!
//! A thin layer: plotters draws the mesh, picks and places the ticks (linear and
//! `log_scale()` axes), draws the legends (series labels) and supplies the viridis
//! colormap (`ViridisRGB`). What is written here by hand is only what plotters does not do,
//! each with its reason at the place it is done:
//!
//! * clipping lines to the axis box ([`line`]): plotters maps off-range points to pixels
//!   outside the plotting area and draws them over the labels;
//! * choosing the legend corner that covers the fewest data points ([`line`]);
//! * the heat map's colour bar, cell marks and "no data" key (`heatmap.rs`);
//! * tick labels (`tick_label`) short enough for the label areas, and whole-decade log
//!   ranges, because plotters' log axis puts no tick on a range that holds no power of ten.
//!
//! The two entry points, [`render_png`] and [`render_heatmap_png`], register the bundled
//! DejaVu Sans font (plotters' `ab_glyph` backend needs no system fonts), draw into an
//! in-memory buffer and return the encoded PNG. Writing it is the caller's: this crate does no
//! file I/O, so every picture goes through the caller's one output writer.
//!
//! Non-finite points (and non-positive ones on a log axis) are skipped and break the line;
//! a series left without data keeps its legend entry, suffixed "(no data)". A panic inside
//! plotters is caught and returned as [`PlotError::Draw`], so a broken figure never ends a
//! long tuning run.
//!
//! # Example
//!
//! ```
//! use funnelbot_plot::{render_png, Figure, Panel, Series};
//!
//! let t: Vec<f64> = (0..1000).map(|i| f64::from(i) * 1e-3).collect();
//! let e: Vec<f64> = t.iter().map(|t| 0.2 * (-5.0 * t).exp() * (20.0 * t).cos()).collect();
//! let f: Vec<f64> = t.iter().map(|t| 0.25 * (-3.0 * t).exp() + 0.01).collect();
//! let fig = Figure::new(vec![
//!     Panel::new("Joint 1 tracking error", "time [s]", "error [rad]")
//!         .with_series(Series::line("e1", t.clone(), e).with_color(0))
//!         .with_funnel("±F", &t, &f, &f, 6),
//!     Panel::new("Convergence", "generation", "best cost")
//!         .with_series(Series::line("best", vec![0.0, 1.0, 2.0], vec![10.0, 1.0, 0.05]))
//!         .with_log_y(),
//! ])
//! .with_title("Run 42")
//! .with_columns(2);
//! let png: Vec<u8> = render_png(&fig)?;
//! assert!(png.starts_with(b"\x89PNG"));
//! # Ok::<(), funnelbot_plot::PlotError>(())
//! ```

mod heatmap;
mod line;

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::OnceLock;

use image::ImageEncoder;
use plotters::prelude::*;

pub use heatmap::Heatmap;
pub use line::{Figure, Legend, LineStyle, Panel, Series};

/// Okabe-Ito colour-blind-safe palette (RGB), indexed by [`Series::with_color`].
/// Yellow comes last because it is hard to see on white.
pub const PALETTE: [(u8, u8, u8); 8] = [
    (0x00, 0x72, 0xB2), // 0 blue
    (0xD5, 0x5E, 0x00), // 1 vermillion
    (0x00, 0x9E, 0x73), // 2 bluish green
    (0xCC, 0x79, 0xA7), // 3 reddish purple
    (0xE6, 0x9F, 0x00), // 4 orange
    (0x56, 0xB4, 0xE9), // 5 sky blue
    (0x00, 0x00, 0x00), // 6 black
    (0xF0, 0xE4, 0x42), // 7 yellow
];

/// Largest accepted picture side in pixels.
pub const MAX_SIDE: u32 = 16_384;

/// The crate's one error type. The caller, which writes the picture, names its file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlotError {
    /// A series has different numbers of x and y values.
    #[error("series `{series}` of panel `{panel}` has {x_len} x values but {y_len} y values")]
    LengthMismatch { panel: String, series: String, x_len: usize, y_len: usize },
    /// A field of the figure description is out of range.
    #[error("{field} = {value}, expected {expected}")]
    Invalid { field: String, value: String, expected: String },
    /// The bundled font could not be registered with plotters.
    #[error("could not register the bundled DejaVu font with plotters")]
    Font,
    /// Plotters failed (or panicked) while drawing.
    #[error("drawing failed: {reason}")]
    Draw { reason: String },
    /// PNG encoding failed.
    #[error("PNG encoding failed: {source}")]
    Encode { source: image::ImageError },
}

/// Renders `fig` as a PNG file's bytes.
pub fn render_png(fig: &Figure) -> Result<Vec<u8>, PlotError> {
    render(fig.pixel_size(), |area| line::draw_figure(area, fig))
}

/// Renders `map` as a PNG file's bytes.
pub fn render_heatmap_png(map: &Heatmap) -> Result<Vec<u8>, PlotError> {
    render(map.size, |area| heatmap::draw(area, map))
}

type R<T> = Result<T, PlotError>;

fn invalid(field: impl Into<String>, value: impl std::fmt::Display, expected: impl Into<String>) -> PlotError {
    PlotError::Invalid { field: field.into(), value: value.to_string(), expected: expected.into() }
}

/// `?` for plotters' results.
trait OrDraw<T> {
    fn dr(self) -> R<T>;
}

impl<T, E: std::fmt::Display> OrDraw<T> for Result<T, E> {
    fn dr(self) -> R<T> {
        self.map_err(|e| PlotError::Draw { reason: e.to_string() })
    }
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

fn render((w, h): (u32, u32), draw: impl FnOnce(&Area<'_>) -> R<()>) -> Result<Vec<u8>, PlotError> {
    if !(64..=MAX_SIDE).contains(&w) || !(64..=MAX_SIDE).contains(&h) {
        return Err(invalid("picture size", format!("{w}x{h} pixels"), format!("64..={MAX_SIDE} per side")));
    }
    if !fonts_registered() {
        return Err(PlotError::Font);
    }
    let mut rgb = vec![255u8; w as usize * h as usize * 3];
    // Plotters panics on some degenerate inputs; a figure must not end the run that draws it.
    let drawn = catch_unwind(AssertUnwindSafe(|| {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        draw(&root)?;
        root.present().dr()
    }))
    .unwrap_or_else(|panic| {
        let msg = panic
            .downcast_ref::<&str>()
            .map(|s| (*s).to_string())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_default();
        Err(PlotError::Draw { reason: format!("plotters panicked: {msg}") })
    });
    drawn?;
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png)
        .write_image(&rgb, w, h, image::ColorType::Rgb8)
        .map_err(|source| PlotError::Encode { source })?;
    Ok(png)
}

// ---------------------------------------------------------------------------
// Fonts, colours, labels shared by both kinds of figure.

const FONT: &str = "sans-serif";

/// Registers DejaVu Sans (regular and bold) as `"sans-serif"`, once per process.
fn fonts_registered() -> bool {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    *REGISTERED.get_or_init(|| {
        let normal = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular()).is_ok();
        let bold = plotters::style::register_font(FONT, FontStyle::Bold, dejavu::sans::bold()).is_ok();
        normal && bold
    })
}

/// Font and line scale of a picture relative to a 640×400 panel.
fn scale_for((w, h): (u32, u32)) -> f64 {
    ((f64::from(w) * f64::from(h)) / (640.0 * 400.0)).sqrt().clamp(0.8, 4.0)
}

/// A length in pixels at scale `s`, at least one pixel.
fn px(len: f64, s: f64) -> u32 {
    (len * s).round().max(1.0) as u32
}

fn font(size: f64) -> TextStyle<'static> {
    TextStyle::from((FONT, size).into_font()).color(&BLACK)
}

fn bold_font(size: f64) -> TextStyle<'static> {
    // `FontDesc::style` keeps the face already loaded in plotters 0.3.7, so the bold face
    // must be asked for when the description is made.
    TextStyle::from(FontDesc::new(FontFamily::Name(FONT), size, FontStyle::Bold)).color(&BLACK)
}

fn rgb((r, g, b): (u8, u8, u8)) -> RGBColor {
    RGBColor(r, g, b)
}

const AXIS_GREY: RGBColor = RGBColor(0x40, 0x40, 0x40);

/// Width in pixels of `text` in `style` (0 if the font cannot measure it).
fn text_width(area: &Area<'_>, text: &str, style: &TextStyle<'_>) -> u32 {
    area.estimate_text_size(text, style).map_or(0, |(w, _)| w)
}

/// A font size at which `text` fits into `avail` pixels, at most `size`.
fn fitting(area: &Area<'_>, text: &str, size: f64, avail: f64) -> f64 {
    let w = f64::from(text_width(area, text, &bold_font(size)));
    if w > avail && w > 0.0 { size * avail / w } else { size }
}

/// A tick label of at most four significant digits (see [`short_number`]); a value within
/// 10⁻⁹ of the axis `span` of zero is "0" (plotters' ticks carry float noise such as
/// -2.776e-17). Plotters' own f64 labels print up to eleven digits, too wide for the label areas.
fn tick_label(v: f64, span: f64) -> String {
    if v.abs() <= 1e-9 * span { "0".into() } else { short_number(v, 4) }
}

/// `v` rounded to `digits` significant digits and printed without float noise ("0.3", not
/// "0.30000000000000004"), in `1e-5` notation outside 10⁻³..10⁴.
fn short_number(v: f64, digits: usize) -> String {
    if v == 0.0 || !v.is_finite() {
        return "0".into();
    }
    let rounded: f64 = format!("{v:.*e}", digits.saturating_sub(1)).parse().unwrap_or(v);
    if (1e-3..1e4).contains(&rounded.abs()) { format!("{rounded}") } else { format!("{rounded:e}") }
}

/// The range `lo..hi` widened to whole powers of ten, so a log axis always has at least two
/// labelled decades (plotters' log axis labels only powers of ten).
fn decades(lo: f64, hi: f64) -> (f64, f64) {
    let a = lo.log10().floor();
    let b = hi.log10().ceil().max(a + 1.0);
    // A hair wider, so that plotters, rounding log10 of the ends, still ticks both decades.
    (10f64.powf(a) * (1.0 - 1e-9), 10f64.powf(b) * (1.0 + 1e-9))
}

#[cfg(test)]
mod tests;
