//! Small PNG charting module: multi-panel line/point figures and heat maps.
//!
//! Used by the tuner report (convergence curve, tracking errors with their funnel
//! bounds, torques, voltages) and by experiment figures (multi-panel paper figures,
//! heat maps over parameter grids).
//!
//! # Example
//!
//! ```no_run
//! use funnelbot_tuner::plot::{write_heatmap_png, write_png, Figure, Heatmap, Panel, Series};
//! use std::path::Path;
//!
//! let t: Vec<f64> = (0..1000).map(|i| f64::from(i) * 1e-3).collect();
//! let e: Vec<f64> = t.iter().map(|t| 0.2 * (-5.0 * t).exp() * (20.0 * t).cos()).collect();
//! let f: Vec<f64> = t.iter().map(|t| 0.25 * (-3.0 * t).exp() + 0.01).collect();
//! let tau: Vec<f64> = t.iter().map(|t| (7.0 * t).sin()).collect();
//!
//! let fig = Figure::new(vec![
//!     // error curve (solid) plus its funnel bounds +F / -F (dashed, same colour)
//!     Panel::new("Joint 1 tracking error", "time [s]", "error [rad]")
//!         .with_funnel("e1", &t, &e, &f, 0),
//!     Panel::new("Joint torque", "time [s]", "torque [N m]")
//!         .with_series(Series::line("tau1", t.clone(), tau)),
//!     Panel::new("Convergence", "generation", "best cost")
//!         .with_series(Series::indexed("best", vec![10.0, 3.0, 1.0, 0.2, 0.05]))
//!         .with_log_y(),
//! ])
//! .with_title("Run 42")
//! .with_columns(2);
//! write_png(Path::new("report/run42.png"), &fig)?;
//!
//! let map = Heatmap::new(
//!     "Worst-case cost",
//!     "k_p [1/s]",
//!     "k_d [-]",
//!     vec![1.0, 2.0, 4.0],
//!     vec![0.1, 0.2],
//!     vec![vec![0.3, 0.2, f64::NAN], vec![0.1, 0.5, 0.9]],
//! )
//! .with_colorbar_label("cost [-]")
//! .with_marks(vec![vec![false, false, false], vec![false, false, true]], "breach")
//! .with_log_x();
//! write_heatmap_png(Path::new("report/grid.png"), &map)?;
//! # Ok::<(), funnelbot_tuner::plot::PlotError>(())
//! ```
//!
//! # Design decisions
//!
//! * **Fonts.** The crate uses plotters' `ab_glyph` text backend (no system
//!   fontconfig needed). DejaVu Sans (regular and bold, embedded by the `dejavu`
//!   crate) is registered as the `"sans-serif"` family exactly once per process via a
//!   [`std::sync::OnceLock`]; every public entry point calls the registration before
//!   drawing, so callers never have to.
//! * **Atomic writes.** Pictures are rendered into an in-memory RGB buffer
//!   (`BitMapBackend::with_buffer`) and encoded with the `image` crate into a
//!   uniquely named hidden temporary file in the destination directory
//!   (`.<name>.<pid>-<n>.tmp`), which is fsync'ed and then renamed over the
//!   destination. A killed run therefore leaves either the old PNG or the new one,
//!   never half a PNG (at worst a stray hidden `.tmp` file). This avoids relying on
//!   plotters picking the encoder from the file extension.
//! * **Non-finite data.** NaN/±inf points (and non-positive values on a log axis)
//!   are skipped and break the line there; an isolated valid point is drawn as a dot.
//!   Empty series, single points and constant data give a valid picture with a
//!   sensible axis range. A series whose points all fall away still gets its legend
//!   entry, suffixed "(no data)".
//! * **Clipping.** Lines are clipped to the axis box in data space (Liang-Barsky),
//!   so user-given `x_range`/`y_range` never make lines spill over the labels.
//! * **Decimation.** Line series longer than four points per pixel column are
//!   reduced with M4 aggregation: for every run of consecutive points falling into
//!   the same pixel column only the first, minimum, maximum and last points are kept
//!   (in their original order). The rasterised polyline covers exactly the same pixels
//!   vertically in every column, so spikes and the min/max envelope stay honest,
//!   while 10^5-point trajectories draw in a few milliseconds. Point series are
//!   de-duplicated per pixel.
//! * **Errors.** Everything returns [`PlotError`] naming the output path; plotters
//!   drawing errors are mapped into it, and as a last line of defence a panic inside
//!   the plotting library is caught and reported as [`PlotError::Draw`] so that a
//!   broken figure never kills a long tuning run.
//! * **Colours.** Series use the colour-blind-safe Okabe-Ito palette ([`PALETTE`]);
//!   heat maps use the perceptually uniform, colour-blind-friendly viridis map, with
//!   missing cells in light grey.

use std::collections::HashSet;
use std::fs::{self, OpenOptions};
use std::io::{BufWriter, Write};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};

use image::ImageEncoder;
use plotters::coord::Shift;
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint};
use plotters::coord::types::RangedCoordf64;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

/// Okabe-Ito colour-blind-safe palette (RGB), in the order series get it.
/// Yellow comes last because it is hard to see on white.
pub const PALETTE: [(u8, u8, u8); 8] = [
    (0x00, 0x72, 0xB2), // blue
    (0xD5, 0x5E, 0x00), // vermillion
    (0x00, 0x9E, 0x73), // bluish green
    (0xCC, 0x79, 0xA7), // reddish purple
    (0xE6, 0x9F, 0x00), // orange
    (0x56, 0xB4, 0xE9), // sky blue
    (0x00, 0x00, 0x00), // black
    (0xF0, 0xE4, 0x42), // yellow
];

/// Colour (RGB) of palette index `i` (wraps around).
pub fn palette_color(i: usize) -> (u8, u8, u8) {
    PALETTE[i % PALETTE.len()]
}

/// Colour of heat map cells without data (NaN / ±inf, or non-positive with `log_z`).
pub const NO_DATA_COLOR: (u8, u8, u8) = (0xC8, 0xC8, 0xC8);

/// Default size of one panel in pixels.
pub const DEFAULT_PANEL_SIZE: (u32, u32) = (640, 400);
/// Default size of a heat map picture in pixels.
pub const DEFAULT_HEATMAP_SIZE: (u32, u32) = (720, 480);

/// Largest accepted picture side in pixels.
pub const MAX_SIDE: u32 = 16_384;
/// Largest accepted picture area in pixels.
pub const MAX_PIXELS: u64 = 1 << 26;

const FONT: &str = "sans-serif";

/// Errors of this module; every variant names the output file.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// A series has different numbers of x and y values.
    #[error("plot {path}: series {series} in panel {panel} has {x_len} x values but {y_len} y values")]
    LengthMismatch { path: PathBuf, panel: String, series: String, x_len: usize, y_len: usize },
    /// Invalid figure description (bad range, bad size, ragged heat map, ...).
    #[error("plot {path}: {reason}")]
    InvalidInput { path: PathBuf, reason: String },
    /// The embedded font could not be registered with plotters.
    #[error("plot {path}: could not register the embedded DejaVu font with plotters")]
    Font { path: PathBuf },
    /// Plotters failed while drawing.
    #[error("plot {path}: drawing failed: {reason}")]
    Draw { path: PathBuf, reason: String },
    /// PNG encoding failed.
    #[error("plot {path}: PNG encoding failed: {source}")]
    Encode {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
    /// Creating, writing or renaming the file failed.
    #[error("plot {path}: {action} failed: {source}")]
    Io {
        path: PathBuf,
        action: &'static str,
        #[source]
        source: std::io::Error,
    },
}

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LineStyle {
    /// Solid line.
    #[default]
    Solid,
    /// Dashed line (e.g. funnel bounds).
    Dashed,
    /// Unconnected filled dots.
    Points,
}

/// One data series of a panel.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Series {
    /// Legend text; an empty label gets no legend entry.
    pub label: String,
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    pub style: LineStyle,
    /// Palette index ([`PALETTE`]); `None` picks the next unused colour of the panel.
    pub color: Option<usize>,
}

impl Series {
    /// A series with explicit style.
    pub fn new(label: impl Into<String>, x: impl Into<Vec<f64>>, y: impl Into<Vec<f64>>, style: LineStyle) -> Self {
        Self { label: label.into(), x: x.into(), y: y.into(), style, color: None }
    }

    /// Solid line.
    pub fn line(label: impl Into<String>, x: impl Into<Vec<f64>>, y: impl Into<Vec<f64>>) -> Self {
        Self::new(label, x, y, LineStyle::Solid)
    }

    /// Dashed line.
    pub fn dashed(label: impl Into<String>, x: impl Into<Vec<f64>>, y: impl Into<Vec<f64>>) -> Self {
        Self::new(label, x, y, LineStyle::Dashed)
    }

    /// Unconnected points.
    pub fn points(label: impl Into<String>, x: impl Into<Vec<f64>>, y: impl Into<Vec<f64>>) -> Self {
        Self::new(label, x, y, LineStyle::Points)
    }

    /// Solid line over the index `0, 1, 2, ...` (e.g. cost per generation).
    pub fn indexed(label: impl Into<String>, y: impl Into<Vec<f64>>) -> Self {
        let y = y.into();
        let x = (0..y.len()).map(|i| i as f64).collect::<Vec<_>>();
        Self::line(label, x, y)
    }

    /// The dashed pair `+bound` (labelled `label`) and `-bound` (unlabelled),
    /// both in palette colour `color`: the usual drawing of a funnel.
    pub fn funnel_bounds(label: impl Into<String>, x: &[f64], bound: &[f64], color: usize) -> [Series; 2] {
        let neg: Vec<f64> = bound.iter().map(|b| -b).collect();
        [Series::dashed(label, x, bound).with_color(color), Series::dashed("", x, neg).with_color(color)]
    }

    /// Sets the palette index.
    pub fn with_color(mut self, palette_index: usize) -> Self {
        self.color = Some(palette_index);
        self
    }

    /// Sets the drawing style.
    pub fn with_style(mut self, style: LineStyle) -> Self {
        self.style = style;
        self
    }
}

/// Where a panel's legend goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Legend {
    /// Shown when the panel has more than one series, in the corner that covers
    /// the fewest data.
    #[default]
    Auto,
    /// Never shown.
    Hidden,
    UpperLeft,
    UpperRight,
    LowerLeft,
    LowerRight,
}

/// One chart (axes, series, legend).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Panel {
    /// Panel title (empty: none).
    pub title: String,
    /// X axis label including unit, e.g. `"time [s]"`.
    pub x_label: String,
    /// Y axis label including unit.
    pub y_label: String,
    pub series: Vec<Series>,
    /// Logarithmic y axis; non-positive values are skipped.
    pub log_y: bool,
    /// Fixed x range (data units); `None`: the data range.
    pub x_range: Option<(f64, f64)>,
    /// Fixed y range (data units); `None`: the data range plus 5 % margin.
    pub y_range: Option<(f64, f64)>,
    pub legend: Legend,
}

impl Panel {
    /// An empty panel with title and axis labels.
    pub fn new(title: impl Into<String>, x_label: impl Into<String>, y_label: impl Into<String>) -> Self {
        Self { title: title.into(), x_label: x_label.into(), y_label: y_label.into(), ..Self::default() }
    }

    /// Adds a series.
    pub fn with_series(mut self, series: Series) -> Self {
        self.series.push(series);
        self
    }

    /// Adds a series (in place).
    pub fn push(&mut self, series: Series) -> &mut Self {
        self.series.push(series);
        self
    }

    /// Adds an error curve `e` (solid, labelled `label`) and its funnel bounds
    /// `±bound` (dashed, labelled `"±F (label)"`), all in palette colour `color`.
    pub fn with_funnel(mut self, label: &str, x: &[f64], e: &[f64], bound: &[f64], color: usize) -> Self {
        self.series.push(Series::line(label, x, e).with_color(color));
        let [pos, neg] = Series::funnel_bounds(format!("±F ({label})"), x, bound, color);
        self.series.push(pos);
        self.series.push(neg);
        self
    }

    /// Logarithmic y axis.
    pub fn with_log_y(mut self) -> Self {
        self.log_y = true;
        self
    }

    /// Fixed x range.
    pub fn with_x_range(mut self, lo: f64, hi: f64) -> Self {
        self.x_range = Some((lo, hi));
        self
    }

    /// Fixed y range.
    pub fn with_y_range(mut self, lo: f64, hi: f64) -> Self {
        self.y_range = Some((lo, hi));
        self
    }

    /// Legend placement.
    pub fn with_legend(mut self, legend: Legend) -> Self {
        self.legend = legend;
        self
    }
}

/// A grid of panels, row-major, with an optional overall title.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    pub title: Option<String>,
    pub panels: Vec<Panel>,
    /// Panels per row (0 is treated as 1; more than `panels.len()` is reduced).
    pub columns: usize,
    /// Size of one panel in pixels (fonts and lines scale with it).
    pub panel_size: (u32, u32),
}

impl Default for Figure {
    fn default() -> Self {
        Self { title: None, panels: Vec::new(), columns: 1, panel_size: DEFAULT_PANEL_SIZE }
    }
}

impl Figure {
    /// One column of default-sized panels.
    pub fn new(panels: Vec<Panel>) -> Self {
        Self { panels, ..Self::default() }
    }

    /// Overall title above all panels.
    pub fn with_title(mut self, title: impl Into<String>) -> Self {
        self.title = Some(title.into());
        self
    }

    /// Panels per row.
    pub fn with_columns(mut self, columns: usize) -> Self {
        self.columns = columns;
        self
    }

    /// Size of one panel in pixels.
    pub fn with_panel_size(mut self, width: u32, height: u32) -> Self {
        self.panel_size = (width, height);
        self
    }

    /// `(columns, rows)` of the panel grid.
    pub fn grid(&self) -> (usize, usize) {
        let n = self.panels.len().max(1);
        let cols = self.columns.clamp(1, n);
        (cols, n.div_ceil(cols))
    }

    /// Size of the whole picture in pixels (saturating).
    pub fn pixel_size(&self) -> (u32, u32) {
        let (cols, rows) = self.grid();
        let (pw, ph) = self.panel_size;
        let w = u64::from(pw) * cols as u64;
        let h = u64::from(ph) * rows as u64 + u64::from(self.title_height());
        (u32::try_from(w).unwrap_or(u32::MAX), u32::try_from(h).unwrap_or(u32::MAX))
    }

    fn scale(&self) -> f64 {
        scale_for(self.panel_size)
    }

    fn title_height(&self) -> u32 {
        match &self.title {
            Some(t) if !t.is_empty() => (36.0 * self.scale()).round() as u32,
            _ => 0,
        }
    }
}

/// A colour-coded grid `z[row][col]` at cell centres `(x[col], y[row])`; row 0 is
/// drawn at the bottom. Non-finite cells are drawn grey ("no data").
#[derive(Debug, Clone, PartialEq)]
pub struct Heatmap {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    /// Column centres, strictly increasing and finite (positive with `log_x`).
    pub x: Vec<f64>,
    /// Row centres, strictly increasing and finite (positive with `log_y`).
    pub y: Vec<f64>,
    /// `y.len()` rows of `x.len()` values each.
    pub z: Vec<Vec<f64>>,
    pub colorbar_label: String,
    /// Cells to mark (e.g. funnel breaches); same shape as `z`. Marked cells get a
    /// contrasting frame and, unless `annotate` is set, a cross.
    pub mark: Option<Vec<Vec<bool>>>,
    /// What a mark means, shown under the colour bar (empty: nothing shown).
    pub mark_label: String,
    /// Fixed colour range (data units); `None`: the finite data range.
    pub z_range: Option<(f64, f64)>,
    /// Logarithmically spaced columns (cell edges at geometric midpoints).
    pub log_x: bool,
    /// Logarithmically spaced rows.
    pub log_y: bool,
    /// Logarithmic colour scale; non-positive cells count as "no data".
    pub log_z: bool,
    /// Print the value into each cell when the cell is large enough.
    pub annotate: bool,
    /// Picture size in pixels.
    pub size: (u32, u32),
}

impl Heatmap {
    /// A heat map with default size and no marks.
    pub fn new(
        title: impl Into<String>,
        x_label: impl Into<String>,
        y_label: impl Into<String>,
        x: Vec<f64>,
        y: Vec<f64>,
        z: Vec<Vec<f64>>,
    ) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            x,
            y,
            z,
            colorbar_label: String::new(),
            mark: None,
            mark_label: String::new(),
            z_range: None,
            log_x: false,
            log_y: false,
            log_z: false,
            annotate: false,
            size: DEFAULT_HEATMAP_SIZE,
        }
    }

    /// Label of the colour bar (with unit).
    pub fn with_colorbar_label(mut self, label: impl Into<String>) -> Self {
        self.colorbar_label = label.into();
        self
    }

    /// Cells to mark, and what the mark means.
    pub fn with_marks(mut self, mark: Vec<Vec<bool>>, label: impl Into<String>) -> Self {
        self.mark = Some(mark);
        self.mark_label = label.into();
        self
    }

    /// Fixed colour range.
    pub fn with_z_range(mut self, lo: f64, hi: f64) -> Self {
        self.z_range = Some((lo, hi));
        self
    }

    /// Logarithmic x spacing.
    pub fn with_log_x(mut self) -> Self {
        self.log_x = true;
        self
    }

    /// Logarithmic y spacing.
    pub fn with_log_y(mut self) -> Self {
        self.log_y = true;
        self
    }

    /// Logarithmic colour scale.
    pub fn with_log_z(mut self) -> Self {
        self.log_z = true;
        self
    }

    /// Print values into the cells.
    pub fn with_annotations(mut self) -> Self {
        self.annotate = true;
        self
    }

    /// Picture size in pixels.
    pub fn with_size(mut self, width: u32, height: u32) -> Self {
        self.size = (width, height);
        self
    }
}

/// Renders `fig` and writes it atomically as a PNG to `path`.
pub fn write_png(path: &Path, fig: &Figure) -> Result<(), PlotError> {
    let (buf, w, h) = guarded(|| render_figure(fig)).map_err(|f| f.at(path))?;
    write_atomic(path, &buf, w, h)
}

/// Renders `map` and writes it atomically as a PNG to `path`.
pub fn write_heatmap_png(path: &Path, map: &Heatmap) -> Result<(), PlotError> {
    let (buf, w, h) = guarded(|| render_heatmap(map)).map_err(|f| f.at(path))?;
    write_atomic(path, &buf, w, h)
}

// ---------------------------------------------------------------------------
// Internal error type (path-free), mapped to PlotError at the public boundary.

enum Fail {
    Mismatch { panel: String, series: String, x_len: usize, y_len: usize },
    Input(String),
    Font,
    Draw(String),
}

impl Fail {
    fn at(self, path: &Path) -> PlotError {
        let path = path.to_path_buf();
        match self {
            Fail::Mismatch { panel, series, x_len, y_len } => {
                PlotError::LengthMismatch { path, panel, series, x_len, y_len }
            }
            Fail::Input(reason) => PlotError::InvalidInput { path, reason },
            Fail::Font => PlotError::Font { path },
            Fail::Draw(reason) => PlotError::Draw { path, reason },
        }
    }
}

type R<T> = Result<T, Fail>;

trait OrDraw<T> {
    fn dr(self) -> R<T>;
}

impl<T, E: std::fmt::Display> OrDraw<T> for Result<T, E> {
    fn dr(self) -> R<T> {
        self.map_err(|e| Fail::Draw(e.to_string()))
    }
}

fn guarded<T>(f: impl FnOnce() -> R<T>) -> R<T> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(payload) => {
            let msg = payload
                .downcast_ref::<&str>()
                .map(|s| (*s).to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".to_string());
            Err(Fail::Draw(format!("plotting library panicked: {msg}")))
        }
    }
}

// ---------------------------------------------------------------------------
// Fonts, sizes, colours.

fn ensure_fonts() -> R<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        let normal = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular()).is_ok();
        let bold = plotters::style::register_font(FONT, FontStyle::Bold, dejavu::sans::bold()).is_ok();
        normal && bold
    });
    if ok { Ok(()) } else { Err(Fail::Font) }
}

/// Font/line scale relative to a 640×400 panel.
fn scale_for((w, h): (u32, u32)) -> f64 {
    ((f64::from(w) * f64::from(h)) / (640.0 * 400.0)).sqrt().clamp(0.8, 4.0)
}

fn px(v: f64) -> u32 {
    v.round().max(1.0) as u32
}

fn rgb((r, g, b): (u8, u8, u8)) -> RGBColor {
    RGBColor(r, g, b)
}

fn font(size: f64) -> TextStyle<'static> {
    TextStyle::from((FONT, size).into_font()).color(&BLACK)
}

fn bold_font(size: f64) -> TextStyle<'static> {
    // Note: `FontDesc::style` keeps the already loaded face in plotters 0.3.7, so the
    // bold face must be requested when the description is created.
    TextStyle::from(FontDesc::new(FontFamily::Name(FONT), size, FontStyle::Bold)).color(&BLACK)
}

fn check_size((w, h): (u32, u32), what: &str) -> R<()> {
    if w < 64 || h < 64 || w > MAX_SIDE || h > MAX_SIDE {
        return Err(Fail::Input(format!("{what} {w}x{h} pixels is outside 64..={MAX_SIDE} per side")));
    }
    Ok(())
}

/// Viridis colour map, `t` in [0, 1].
fn viridis(t: f64) -> (u8, u8, u8) {
    const STOPS: [(u8, u8, u8); 11] = [
        (0x44, 0x01, 0x54),
        (0x48, 0x24, 0x75),
        (0x41, 0x44, 0x87),
        (0x35, 0x5F, 0x8D),
        (0x2A, 0x78, 0x8E),
        (0x21, 0x91, 0x8C),
        (0x22, 0xA8, 0x84),
        (0x44, 0xBF, 0x70),
        (0x7A, 0xD1, 0x51),
        (0xBD, 0xDF, 0x26),
        (0xFD, 0xE7, 0x25),
    ];
    let t = if t.is_finite() { t.clamp(0.0, 1.0) } else { 0.0 };
    let pos = t * (STOPS.len() - 1) as f64;
    let i = (pos.floor() as usize).min(STOPS.len() - 2);
    let f = pos - i as f64;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    let mix = |u: u8, v: u8| (f64::from(u) + (f64::from(v) - f64::from(u)) * f).round() as u8;
    (mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// Black or white, whichever reads better on `c`.
fn contrast((r, g, b): (u8, u8, u8)) -> RGBColor {
    let lum = 0.299 * f64::from(r) + 0.587 * f64::from(g) + 0.114 * f64::from(b);
    if lum > 140.0 { BLACK } else { WHITE }
}

// ---------------------------------------------------------------------------
// Number formatting and ticks.

fn superscript(s: &str) -> String {
    s.chars()
        .map(|c| match c {
            '-' => '⁻',
            '0' => '⁰',
            '1' => '¹',
            '2' => '²',
            '3' => '³',
            '4' => '⁴',
            '5' => '⁵',
            '6' => '⁶',
            '7' => '⁷',
            '8' => '⁸',
            '9' => '⁹',
            other => other,
        })
        .collect()
}

/// `mantissa × 10^exp` with `decimals` mantissa decimals, e.g. `1.5×10⁻⁴`.
fn fmt_sci(v: f64, decimals: usize) -> String {
    let s = format!("{v:.decimals$e}");
    match s.split_once('e') {
        Some((m, e)) => {
            let exp = superscript(e);
            match m {
                "1" => format!("10{exp}"),
                "-1" => format!("-10{exp}"),
                _ => format!("{m}×10{exp}"),
            }
        }
        None => s,
    }
}

/// `v` with about `sig` significant digits, trailing zeros removed.
fn fmt_sig(v: f64, sig: usize) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    if v == 0.0 {
        return "0".to_string();
    }
    let e = v.abs().log10().floor();
    if !(-3.0..5.0).contains(&e) {
        let s = fmt_sci(v, sig.saturating_sub(1));
        return trim_mantissa(&s);
    }
    let decimals = (sig as f64 - 1.0 - e).clamp(0.0, 12.0) as usize;
    let s = format!("{v:.decimals$}");
    trim_zeros(&s)
}

fn trim_zeros(s: &str) -> String {
    if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.').to_string() } else { s.to_string() }
}

fn trim_mantissa(s: &str) -> String {
    match s.split_once('×') {
        Some((m, rest)) => {
            let m = trim_zeros(m);
            if m == "1" { rest.to_string() } else { format!("{m}×{rest}") }
        }
        None => s.to_string(),
    }
}

/// A tick label for `v` on an axis with tick spacing `step`.
fn fmt_tick(v: f64, step: f64, sci: bool) -> String {
    if v.abs() < step * 1e-6 {
        return "0".to_string();
    }
    if sci {
        let ev = v.abs().log10().floor();
        let es = (step.log10() + 1e-9).floor();
        fmt_sci(v, (ev - es).clamp(0.0, 6.0) as usize)
    } else {
        let d = (-(step.log10() + 1e-9).floor()).clamp(0.0, 12.0) as usize;
        format!("{v:.d$}")
    }
}

/// Ticks of one axis, in axis space (log10 of the data on log axes).
#[derive(Debug, Clone, Default)]
struct Ticks {
    major: Vec<f64>,
    minor: Vec<f64>,
    labels: Vec<String>,
}

impl Ticks {
    fn label_at(&self, v: f64, lo: f64, hi: f64) -> String {
        let tol = (hi - lo).abs() * 1e-6;
        self.major
            .iter()
            .position(|t| (t - v).abs() <= tol)
            .map(|i| self.labels[i].clone())
            .unwrap_or_else(|| fmt_sig(v, 4))
    }
}

fn nice_step(span: f64, target: usize) -> f64 {
    let raw = span / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let f = raw / mag;
    let nf = if f < 1.5 {
        1.0
    } else if f < 3.5 {
        2.0
    } else if f < 7.5 {
        5.0
    } else {
        10.0
    };
    nf * mag
}

fn linear_ticks(lo: f64, hi: f64, target: usize) -> Ticks {
    let span = hi - lo;
    let step = nice_step(span, target);
    let k0 = (lo / step - 1e-9).ceil();
    let k1 = (hi / step + 1e-9).floor();
    let n = k1 - k0 + 1.0;
    if !(step.is_finite() && step > 0.0 && n.is_finite() && (1.0..=200.0).contains(&n)) {
        return Ticks { major: vec![lo, hi], minor: vec![], labels: vec![fmt_sig(lo, 4), fmt_sig(hi, 4)] };
    }
    let major: Vec<f64> = (0..n as usize)
        .map(|i| {
            let v = (k0 + i as f64) * step;
            if v.abs() < step * 1e-9 { 0.0 } else { v.clamp(lo, hi) }
        })
        .collect();
    let maxabs = major.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let sci = maxabs >= 1e5 || (maxabs > 0.0 && maxabs < 1e-3);
    let labels = major.iter().map(|&v| fmt_tick(v, step, sci)).collect();
    Ticks { major, minor: vec![], labels }
}

/// Ticks for a log10 axis spanning `lo..hi` (in decades).
fn log_ticks(lo: f64, hi: f64, target: usize) -> Ticks {
    let k0 = (lo - 1e-9).ceil() as i64;
    let k1 = (hi + 1e-9).floor() as i64;
    let inside = |v: f64| v >= lo - 1e-9 && v <= hi + 1e-9;
    let n_dec = k1 - k0 + 1;
    if n_dec >= 3 {
        let stride = (n_dec as f64 / target.max(2) as f64).ceil().max(1.0) as i64;
        let major_k: Vec<i64> = (k0..=k1).filter(|k| (k - k0) % stride == 0).collect();
        let major: Vec<f64> = major_k.iter().map(|&k| k as f64).collect();
        let labels = major_k.iter().map(|k| format!("10{}", superscript(&k.to_string()))).collect();
        let mut minor = Vec::new();
        if hi - lo <= 10.0 {
            for k in (k0 - 1)..=k1 {
                for m in 2..=9 {
                    let v = k as f64 + f64::from(m).log10();
                    if inside(v) {
                        minor.push(v);
                    }
                }
            }
        }
        minor.extend((k0..=k1).filter(|k| (k - k0) % stride != 0).map(|k| k as f64));
        return Ticks { major, minor, labels };
    }
    // Less than three decades: 1-2-5 sequence, else plain linear ticks.
    let mut major = Vec::new();
    let mut labels = Vec::new();
    for k in (lo.floor() as i64)..=(hi.ceil() as i64) {
        for m in [1.0f64, 2.0, 5.0] {
            let v = k as f64 + m.log10();
            if inside(v) {
                major.push(v.clamp(lo, hi));
                labels.push(fmt_sig(m * 10f64.powi(k as i32), 3));
            }
        }
    }
    if major.len() >= 3 {
        let mut minor = Vec::new();
        for k in (lo.floor() as i64)..=(hi.ceil() as i64) {
            for m in [3.0f64, 4.0, 6.0, 7.0, 8.0, 9.0] {
                let v = k as f64 + m.log10();
                if inside(v) {
                    minor.push(v);
                }
            }
        }
        return Ticks { major, minor, labels };
    }
    let (a, b) = (10f64.powf(lo), 10f64.powf(hi));
    let lin = linear_ticks(a, b, target.min(5));
    let mut t = Ticks::default();
    for (v, l) in lin.major.iter().zip(lin.labels) {
        if *v > 0.0 {
            t.major.push(v.log10().clamp(lo, hi));
            t.labels.push(l);
        }
    }
    t
}

fn axis_ticks(lo: f64, hi: f64, log: bool, target: usize) -> Ticks {
    if log { log_ticks(lo, hi, target) } else { linear_ticks(lo, hi, target) }
}

/// Range `min..max` (axis space) widened by `pad` of its span; degenerate or
/// missing ranges get a sensible width (±10 % or ±1 linear, ±½ decade log).
fn auto_range(min: f64, max: f64, pad: f64, log: bool) -> R<(f64, f64)> {
    if !(min.is_finite() && max.is_finite()) || min > max {
        return Ok((0.0, 1.0));
    }
    let span = max - min;
    let mag = min.abs().max(max.abs());
    let (lo, hi) = if span <= mag * 1e-12 || span <= f64::MIN_POSITIVE {
        let c = 0.5 * (min + max);
        let half = if log {
            0.5
        } else if mag > 0.0 {
            0.1 * mag
        } else {
            1.0
        };
        (c - half, c + half)
    } else {
        (min - pad * span, max + pad * span)
    };
    if lo.is_finite() && hi.is_finite() && hi > lo {
        Ok((lo, hi))
    } else {
        Err(Fail::Input(format!("data range {min}..{max} is too large to plot")))
    }
}

/// Validates a user range (data units) and converts it to axis space.
fn user_range(r: (f64, f64), log: bool, what: &str) -> R<(f64, f64)> {
    let (lo, hi) = r;
    let bad = !(lo.is_finite() && hi.is_finite() && lo < hi) || (log && lo <= 0.0);
    if bad {
        return Err(Fail::Input(format!(
            "invalid {what} ({lo}, {hi}): need finite lo < hi{}",
            if log { " and lo > 0 on a log axis" } else { "" }
        )));
    }
    if log { Ok((lo.log10(), hi.log10())) } else { Ok((lo, hi)) }
}

// ---------------------------------------------------------------------------
// Geometry: runs, clipping, decimation.

#[derive(Debug, Clone, Copy)]
struct Bounds {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
}

type Pt = (f64, f64);

impl Bounds {
    fn contains(&self, (x, y): Pt) -> bool {
        x >= self.x0 && x <= self.x1 && y >= self.y0 && y <= self.y1
    }
}

/// Splits a series into runs of consecutive drawable points (axis space).
fn runs(x: &[f64], y: &[f64], log_y: bool) -> Vec<Vec<Pt>> {
    let mut out = Vec::new();
    let mut cur = Vec::new();
    for (&xi, &yi) in x.iter().zip(y) {
        let ok = xi.is_finite() && yi.is_finite() && (!log_y || yi > 0.0);
        if ok {
            cur.push((xi, if log_y { yi.log10() } else { yi }));
        } else if !cur.is_empty() {
            out.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// Liang-Barsky: parameter interval of segment `p→q` inside `b`.
fn clip_segment(p: Pt, q: Pt, b: &Bounds) -> Option<(f64, f64)> {
    let (dx, dy) = (q.0 - p.0, q.1 - p.1);
    let mut t0 = 0.0f64;
    let mut t1 = 1.0f64;
    for (pp, qq) in [(-dx, p.0 - b.x0), (dx, b.x1 - p.0), (-dy, p.1 - b.y0), (dy, b.y1 - p.1)] {
        if pp == 0.0 {
            if qq < 0.0 {
                return None;
            }
        } else {
            let r = qq / pp;
            if pp < 0.0 {
                if r > t1 {
                    return None;
                }
                t0 = t0.max(r);
            } else {
                if r < t0 {
                    return None;
                }
                t1 = t1.min(r);
            }
        }
    }
    Some((t0, t1))
}

fn lerp(p: Pt, q: Pt, t: f64) -> Pt {
    (p.0 + (q.0 - p.0) * t, p.1 + (q.1 - p.1) * t)
}

/// Clips a polyline to `b`, splitting it where it leaves the box.
fn clip_polyline(run: &[Pt], b: &Bounds) -> Vec<Vec<Pt>> {
    let mut out = Vec::new();
    if run.len() == 1 {
        if b.contains(run[0]) {
            out.push(vec![run[0]]);
        }
        return out;
    }
    let mut cur: Vec<Pt> = Vec::new();
    for w in run.windows(2) {
        let (p, q) = (w[0], w[1]);
        match clip_segment(p, q, b) {
            None => {
                if !cur.is_empty() {
                    out.push(std::mem::take(&mut cur));
                }
            }
            Some((t0, t1)) => {
                if t0 > 0.0 || cur.is_empty() {
                    if !cur.is_empty() {
                        out.push(std::mem::take(&mut cur));
                    }
                    cur.push(lerp(p, q, t0));
                }
                cur.push(lerp(p, q, t1));
                if t1 < 1.0 {
                    out.push(std::mem::take(&mut cur));
                }
            }
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// M4 decimation: per run of consecutive points in the same pixel column keep
/// first, min, max and last (in index order). No-op for short polylines.
fn decimate_m4(pts: &[Pt], b: &Bounds, width_px: u32) -> Vec<Pt> {
    let width = width_px.max(1) as usize;
    if pts.len() <= 4 * width {
        return pts.to_vec();
    }
    let scale = width as f64 / (b.x1 - b.x0);
    let col = |x: f64| ((x - b.x0) * scale).floor() as i64;
    let mut out = Vec::with_capacity(4 * width + 4);
    let mut i = 0;
    while i < pts.len() {
        let c = col(pts[i].0);
        let (mut imin, mut imax) = (i, i);
        let mut j = i + 1;
        while j < pts.len() && col(pts[j].0) == c {
            if pts[j].1 < pts[imin].1 {
                imin = j;
            }
            if pts[j].1 > pts[imax].1 {
                imax = j;
            }
            j += 1;
        }
        let mut idx = [i, imin, imax, j - 1];
        idx.sort_unstable();
        let mut last = usize::MAX;
        for k in idx {
            if k != last {
                out.push(pts[k]);
                last = k;
            }
        }
        i = j;
    }
    out
}

/// Keeps one point per pixel cell (for point series with many points).
fn dedupe_points(pts: Vec<Pt>, b: &Bounds, (w, h): (u32, u32)) -> Vec<Pt> {
    if pts.len() <= w as usize {
        return pts;
    }
    let sx = f64::from(w) / (b.x1 - b.x0);
    let sy = f64::from(h) / (b.y1 - b.y0);
    let mut seen = HashSet::new();
    pts.into_iter()
        .filter(|&(x, y)| seen.insert((((x - b.x0) * sx).floor() as i64, ((y - b.y0) * sy).floor() as i64)))
        .collect()
}

// ---------------------------------------------------------------------------
// Figure rendering.

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// A linear axis (in axis space) whose tick positions we choose ourselves.
#[derive(Clone)]
struct Axis {
    inner: RangedCoordf64,
    lo: f64,
    hi: f64,
    major: Vec<f64>,
    minor: Vec<f64>,
}

impl Axis {
    fn new(lo: f64, hi: f64, ticks: &Ticks) -> Self {
        Self { inner: (lo..hi).into(), lo, hi, major: ticks.major.clone(), minor: ticks.minor.clone() }
    }
}

impl Ranged for Axis {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        self.inner.map(value, limit)
    }

    fn key_points<H: KeyPointHint>(&self, hint: H) -> Vec<f64> {
        if hint.weight().allow_light_points() { self.minor.clone() } else { self.major.clone() }
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.lo..self.hi
    }
}

fn validate_figure(fig: &Figure) -> R<()> {
    if fig.panels.is_empty() {
        return Err(Fail::Input("figure has no panels".to_string()));
    }
    check_size(fig.panel_size, "panel size")?;
    let (w, h) = fig.pixel_size();
    if w > MAX_SIDE || h > MAX_SIDE || u64::from(w) * u64::from(h) > MAX_PIXELS {
        return Err(Fail::Input(format!(
            "figure of {w}x{h} pixels is too large (max {MAX_SIDE} per side, {MAX_PIXELS} pixels)"
        )));
    }
    for (pi, panel) in fig.panels.iter().enumerate() {
        for (si, s) in panel.series.iter().enumerate() {
            if s.x.len() != s.y.len() {
                return Err(Fail::Mismatch {
                    panel: panel_name(panel, pi),
                    series: series_name(s, si),
                    x_len: s.x.len(),
                    y_len: s.y.len(),
                });
            }
        }
    }
    Ok(())
}

fn panel_name(p: &Panel, i: usize) -> String {
    if p.title.is_empty() { format!("#{i}") } else { format!("#{i} '{}'", p.title) }
}

fn series_name(s: &Series, i: usize) -> String {
    if s.label.is_empty() { format!("#{i}") } else { format!("#{i} '{}'", s.label) }
}

fn render_figure(fig: &Figure) -> R<(Vec<u8>, u32, u32)> {
    validate_figure(fig)?;
    ensure_fonts()?;
    let (w, h) = fig.pixel_size();
    let (cols, rows) = fig.grid();
    let s = fig.scale();
    let mut buf = vec![255u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).dr()?;
        let th = fig.title_height();
        let body = if th > 0 {
            let (top, rest) = root.split_vertically(th);
            let title = fig.title.as_deref().unwrap_or_default();
            let style = bold_font(20.0 * s).pos(Pos::new(HPos::Center, VPos::Center));
            top.draw(&Text::new(title, ((w / 2) as i32, (th / 2) as i32), style)).dr()?;
            rest
        } else {
            root.clone()
        };
        let cells = body.split_evenly((rows, cols));
        for (pi, (panel, cell)) in fig.panels.iter().zip(cells.iter()).enumerate() {
            draw_panel(cell, panel, s).map_err(|f| match f {
                Fail::Draw(m) => Fail::Draw(format!("panel {}: {m}", panel_name(panel, pi))),
                Fail::Input(m) => Fail::Input(format!("panel {}: {m}", panel_name(panel, pi))),
                other => other,
            })?;
        }
        root.present().dr()?;
    }
    Ok((buf, w, h))
}

struct Prepared<'a> {
    series: &'a Series,
    color: RGBColor,
    runs: Vec<Vec<Pt>>,
}

fn assign_colors(series: &[Series]) -> Vec<usize> {
    let used: HashSet<usize> = series.iter().filter_map(|s| s.color.map(|c| c % PALETTE.len())).collect();
    let mut free = (0..PALETTE.len()).filter(|c| !used.contains(c)).cycle();
    series
        .iter()
        .map(|s| match s.color {
            Some(c) => c,
            None => free.next().unwrap_or(0),
        })
        .collect()
}

fn text_width(area: &Area<'_>, text: &str, style: &TextStyle<'_>) -> u32 {
    if text.is_empty() {
        return 0;
    }
    area.estimate_text_size(text, style)
        .map(|(w, _)| w)
        .unwrap_or((text.chars().count() as f64 * style.font.get_size() * 0.6) as u32)
}

fn draw_panel(area: &Area<'_>, panel: &Panel, s: f64) -> R<()> {
    let log = panel.log_y;
    let colors = assign_colors(&panel.series);
    let prepared: Vec<Prepared<'_>> = panel
        .series
        .iter()
        .zip(&colors)
        .map(|(series, &c)| Prepared { series, color: rgb(palette_color(c)), runs: runs(&series.x, &series.y, log) })
        .collect();

    // Ranges in axis space.
    let (mut xmin, mut xmax, mut ymin, mut ymax) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    let x_fixed = match panel.x_range {
        Some(r) => Some(user_range(r, false, "x_range")?),
        None => None,
    };
    for p in &prepared {
        for &(x, y) in p.runs.iter().flatten() {
            xmin = xmin.min(x);
            xmax = xmax.max(x);
            // Auto y range only over points inside a fixed x range.
            if x_fixed.is_none_or(|(a, b)| x >= a && x <= b) {
                ymin = ymin.min(y);
                ymax = ymax.max(y);
            }
        }
    }
    let (x0, x1) = match x_fixed {
        Some(r) => r,
        None => auto_range(xmin, xmax, 0.0, false)?,
    };
    let (y0, y1) = match panel.y_range {
        Some(r) => user_range(r, log, "y_range")?,
        None => auto_range(ymin, ymax, 0.05, log)?,
    };
    let bounds = Bounds { x0, x1, y0, y1 };

    // Ticks and label areas.
    let (aw, ah) = area.dim_in_pixel();
    let tick_font = font(13.0 * s);
    let desc_font = font(15.0 * s);
    let x_target = ((f64::from(aw) * 0.8) / (95.0 * s)).clamp(2.0, 10.0) as usize;
    let y_target = ((f64::from(ah) * 0.7) / (55.0 * s)).clamp(2.0, 8.0) as usize;
    let xt = linear_ticks(x0, x1, x_target);
    let yt = axis_ticks(y0, y1, log, y_target);
    let max_y_label = yt.labels.iter().map(|l| text_width(area, l, &tick_font)).max().unwrap_or(0);
    let y_area = max_y_label + px(14.0 * s) + if panel.y_label.is_empty() { 0 } else { px(24.0 * s) };
    let x_area = px(26.0 * s) + if panel.x_label.is_empty() { 0 } else { px(22.0 * s) };

    let mut builder = ChartBuilder::on(area);
    builder.margin(px(8.0 * s)).margin_right(px(18.0 * s)).x_label_area_size(x_area).y_label_area_size(y_area);
    if !panel.title.is_empty() {
        builder.caption(&panel.title, bold_font(16.0 * s));
    }
    let mut chart = builder.build_cartesian_2d(Axis::new(x0, x1, &xt), Axis::new(y0, y1, &yt)).dr()?;

    let xfmt = |v: &f64| xt.label_at(*v, x0, x1);
    let yfmt = |v: &f64| yt.label_at(*v, y0, y1);
    chart
        .configure_mesh()
        .x_desc(panel.x_label.as_str())
        .y_desc(panel.y_label.as_str())
        .label_style(tick_font.clone())
        .axis_desc_style(desc_font)
        .x_label_formatter(&xfmt)
        .y_label_formatter(&yfmt)
        .bold_line_style(RGBColor(0xDD, 0xDD, 0xDD).stroke_width(1))
        .light_line_style(RGBColor(0xF0, 0xF0, 0xF0).stroke_width(1))
        .axis_style(RGBColor(0x40, 0x40, 0x40).stroke_width(1))
        .draw()
        .dr()?;

    let plot_dim = chart.plotting_area().dim_in_pixel();
    let lw = px(2.0 * s);
    let dot = (2.5 * s).max(1.5) as i32;
    let dash = (9.0 * s).round().max(2.0) as i32;
    let gap = (5.0 * s).round().max(2.0) as i32;
    let mut drawn: Vec<Vec<Pt>> = Vec::new(); // for legend placement

    for p in &prepared {
        match p.series.style {
            LineStyle::Points => {
                let pts: Vec<Pt> = p.runs.iter().flatten().copied().filter(|&q| bounds.contains(q)).collect();
                let pts = dedupe_points(pts, &bounds, plot_dim);
                chart.draw_series(pts.iter().map(|&q| Circle::new(q, dot, p.color.filled()))).dr()?;
                drawn.push(pts);
            }
            LineStyle::Solid | LineStyle::Dashed => {
                for run in &p.runs {
                    for poly in clip_polyline(run, &bounds) {
                        let poly = decimate_m4(&poly, &bounds, plot_dim.0);
                        if poly.len() == 1 {
                            chart.draw_series(std::iter::once(Circle::new(poly[0], dot, p.color.filled()))).dr()?;
                        } else {
                            let pattern = (p.series.style == LineStyle::Dashed).then_some((dash, gap));
                            stroke_polyline(&chart, &poly, p.color, lw, pattern)?;
                        }
                        drawn.push(poly);
                    }
                }
            }
        }
    }

    // Legend.
    let labelled: Vec<&Prepared<'_>> = prepared.iter().filter(|p| !p.series.label.is_empty()).collect();
    let show = match panel.legend {
        Legend::Hidden => false,
        Legend::Auto => panel.series.len() > 1 && !labelled.is_empty(),
        _ => !labelled.is_empty(),
    };
    if !show {
        return Ok(());
    }
    let legend_font = font(12.5 * s);
    let sample = px(28.0 * s);
    let mut max_w = 0;
    for p in &labelled {
        let has_data = p.runs.iter().flatten().any(|&q| bounds.contains(q));
        let label = if has_data { p.series.label.clone() } else { format!("{} (no data)", p.series.label) };
        max_w = max_w.max(text_width(area, &label, &legend_font));
        let style = p.color.stroke_width(lw);
        let color = p.color;
        let anno = chart.draw_series(LineSeries::new(Vec::<Pt>::new(), style)).dr()?;
        anno.label(label);
        let len = sample as i32 - 4;
        match p.series.style {
            LineStyle::Solid => {
                anno.legend(move |(x, y)| PathElement::new(vec![(x, y), (x + len, y)], style));
            }
            LineStyle::Dashed => {
                anno.legend(move |(x, y)| {
                    DashedPathElement::new(vec![(x, y), (x + len, y)], dash.min(len / 3), gap, style)
                });
            }
            LineStyle::Points => {
                anno.legend(move |(x, y)| Circle::new((x + len / 2, y), dot + 1, color.filled()));
            }
        }
    }
    let margin = px(6.0 * s);
    let legend_w = max_w + sample + 2 * margin;
    let legend_h = (labelled.len() as f64 * 12.5 * s * 1.3) as u32 + 2 * margin;
    let position = match panel.legend {
        Legend::UpperLeft => SeriesLabelPosition::UpperLeft,
        Legend::UpperRight => SeriesLabelPosition::UpperRight,
        Legend::LowerLeft => SeriesLabelPosition::LowerLeft,
        Legend::LowerRight => SeriesLabelPosition::LowerRight,
        Legend::Auto | Legend::Hidden => best_legend_corner(&drawn, &bounds, plot_dim, (legend_w, legend_h)),
    };
    chart
        .configure_series_labels()
        .position(position)
        .margin(margin)
        .legend_area_size(sample)
        .label_font(legend_font)
        .background_style(WHITE.mix(0.88))
        .border_style(RGBColor(0xA0, 0xA0, 0xA0))
        .draw()
        .dr()?;
    Ok(())
}

type Chart<'a, 'b> = ChartContext<'a, BitMapBackend<'b>, Cartesian2d<Axis, Axis>>;

/// Draws a polyline `lw` pixels wide by stamping a 1-pixel line with a small
/// square/disc brush. Plotters' own wide strokes (polygonised miter joins on integer
/// coordinates) grow spikes on dense polylines with sub-pixel segments; the brush does
/// not. `dash` is `(dash, gap)` in pixels; every copy shares the same dash phase.
fn stroke_polyline(chart: &Chart<'_, '_>, poly: &[Pt], color: RGBColor, lw: u32, dash: Option<(i32, i32)>) -> R<()> {
    let area = chart.plotting_area();
    let (bx, by) = area.get_base_pixel();
    let mut pts: Vec<(i32, i32)> = Vec::with_capacity(poly.len());
    for p in poly {
        let (x, y) = chart.backend_coord(p);
        let q = (x - bx, y - by);
        if pts.last() != Some(&q) {
            pts.push(q);
        }
    }
    if pts.len() == 1 {
        pts.push(pts[0]);
    }
    let plain = area.strip_coord_spec();
    let style = color.stroke_width(1);
    let lw = lw.clamp(1, 16) as i32;
    let lo = -(lw / 2);
    let r2 = (f64::from(lw) / 2.0).powi(2) + 0.25;
    for dx in lo..lo + lw {
        for dy in lo..lo + lw {
            if lw > 2 {
                let (cx, cy) =
                    (f64::from(dx - lo) + 0.5 - f64::from(lw) / 2.0, f64::from(dy - lo) + 0.5 - f64::from(lw) / 2.0);
                if cx * cx + cy * cy > r2 {
                    continue;
                }
            }
            let shifted: Vec<(i32, i32)> = pts.iter().map(|&(x, y)| (x + dx, y + dy)).collect();
            match dash {
                None => plain.draw(&PathElement::new(shifted, style)).dr()?,
                Some((d, g)) => plain.draw(&DashedPathElement::new(shifted, d, g, style)).dr()?,
            }
        }
    }
    Ok(())
}

/// The candidate legend position whose box covers the fewest drawn samples.
fn best_legend_corner(drawn: &[Vec<Pt>], b: &Bounds, (w, h): (u32, u32), (lw, lh): (u32, u32)) -> SeriesLabelPosition {
    use SeriesLabelPosition as P;
    let (w, h, lw, lh) = (f64::from(w), f64::from(h), f64::from(lw), f64::from(lh));
    let to_px = |(x, y): Pt| ((x - b.x0) / (b.x1 - b.x0) * w, (b.y1 - y) / (b.y1 - b.y0) * h);
    let cands = [
        (P::UpperRight, w - lw - 5.0, 5.0),
        (P::UpperLeft, 5.0, 5.0),
        (P::LowerRight, w - lw - 5.0, h - lh - 5.0),
        (P::LowerLeft, 5.0, h - lh - 5.0),
        (P::UpperMiddle, (w - lw) / 2.0, 5.0),
        (P::LowerMiddle, (w - lw) / 2.0, h - lh - 5.0),
    ];
    let mut counts = [0usize; 6];
    let mut count = |(px_, py_): Pt| {
        for (k, (_, cx, cy)) in cands.iter().enumerate() {
            if px_ >= cx - 4.0 && px_ <= cx + lw + 4.0 && py_ >= cy - 4.0 && py_ <= cy + lh + 4.0 {
                counts[k] += 1;
            }
        }
    };
    for poly in drawn {
        let mut prev: Option<Pt> = None;
        for &q in poly {
            let c = to_px(q);
            if let Some(p) = prev {
                let d = (c.0 - p.0).hypot(c.1 - p.1);
                let n = (d / 4.0).ceil().clamp(1.0, 50.0) as usize;
                for i in 1..=n {
                    count(lerp(p, c, i as f64 / n as f64));
                }
            } else {
                count(c);
            }
            prev = Some(c);
        }
    }
    let best = (0..cands.len()).min_by_key(|&k| counts[k]).unwrap_or(0);
    match cands[best].0 {
        P::UpperRight => P::UpperRight,
        P::UpperLeft => P::UpperLeft,
        P::LowerRight => P::LowerRight,
        P::LowerLeft => P::LowerLeft,
        P::UpperMiddle => P::UpperMiddle,
        _ => P::LowerMiddle,
    }
}

// ---------------------------------------------------------------------------
// Heat map rendering.

/// Converts centres to axis space, checking finiteness, order and positivity.
fn heat_axis(c: &[f64], log: bool, name: &str) -> R<Vec<f64>> {
    let mut out = Vec::with_capacity(c.len());
    for (i, &v) in c.iter().enumerate() {
        if !v.is_finite() || (log && v <= 0.0) {
            return Err(Fail::Input(format!(
                "heat map {name}[{i}] = {v} is not {}",
                if log { "finite and positive" } else { "finite" }
            )));
        }
        out.push(if log { v.log10() } else { v });
    }
    if let Some(i) = out.windows(2).position(|w| w[1] <= w[0]) {
        return Err(Fail::Input(format!(
            "heat map {name} centres must be strictly increasing ({name}[{}] = {} >= {name}[{}] = {})",
            i,
            c[i],
            i + 1,
            c[i + 1]
        )));
    }
    Ok(out)
}

/// Cell edges from centres (axis space): midpoints, ends extended by half a cell.
fn cell_edges(c: &[f64], log: bool) -> Vec<f64> {
    match c.len() {
        0 => vec![0.0, 1.0],
        1 => {
            let half = if log || c[0] == 0.0 { 0.5 } else { 0.5 * c[0].abs() };
            vec![c[0] - half, c[0] + half]
        }
        n => {
            let mut e = Vec::with_capacity(n + 1);
            e.push(c[0] - 0.5 * (c[1] - c[0]));
            e.extend(c.windows(2).map(|w| 0.5 * (w[0] + w[1])));
            e.push(c[n - 1] + 0.5 * (c[n - 1] - c[n - 2]));
            e
        }
    }
}

/// Ticks at the cell centres (labelled with the grid values) when every cell is at
/// least `needed(labels)` pixels long on an axis of about `axis_px` pixels, else
/// ordinary ticks.
fn heat_ticks(
    centres: &[f64],
    orig: &[f64],
    edges: &[f64],
    log: bool,
    axis_px: f64,
    needed: impl Fn(&[String]) -> f64,
    target: usize,
) -> Ticks {
    let (e0, e1) = (edges[0], edges[edges.len() - 1]);
    if !centres.is_empty() {
        let labels: Vec<String> = orig.iter().map(|&v| fmt_sig(v, 3)).collect();
        let narrowest = edges.windows(2).map(|w| (w[1] - w[0]) / (e1 - e0) * axis_px).fold(f64::INFINITY, f64::min);
        if narrowest >= needed(&labels) {
            return Ticks { major: centres.to_vec(), minor: vec![], labels };
        }
    }
    axis_ticks(e0, e1, log, target)
}

fn validate_heatmap(map: &Heatmap) -> R<(Vec<f64>, Vec<f64>)> {
    check_size(map.size, "heat map size")?;
    if u64::from(map.size.0) * u64::from(map.size.1) > MAX_PIXELS {
        return Err(Fail::Input("heat map is too large".to_string()));
    }
    let xa = heat_axis(&map.x, map.log_x, "x")?;
    let ya = heat_axis(&map.y, map.log_y, "y")?;
    if map.z.len() != map.y.len() {
        return Err(Fail::Input(format!("heat map z has {} rows but y has {} centres", map.z.len(), map.y.len())));
    }
    if let Some((r, row)) = map.z.iter().enumerate().find(|(_, row)| row.len() != map.x.len()) {
        return Err(Fail::Input(format!(
            "heat map z row {r} has {} values but x has {} centres",
            row.len(),
            map.x.len()
        )));
    }
    if let Some(mark) = &map.mark {
        let bad = mark.len() != map.z.len() || mark.iter().any(|row| row.len() != map.x.len());
        if bad {
            return Err(Fail::Input(format!(
                "heat map mark must have the shape of z ({} rows x {} columns)",
                map.y.len(),
                map.x.len()
            )));
        }
    }
    Ok((xa, ya))
}

fn render_heatmap(map: &Heatmap) -> R<(Vec<u8>, u32, u32)> {
    let (xa, ya) = validate_heatmap(map)?;
    ensure_fonts()?;
    let (w, h) = map.size;
    let s = scale_for((w, h)) * 0.95;
    let mut buf = vec![255u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).dr()?;
        draw_heatmap(&root, map, &xa, &ya, s)?;
        root.present().dr()?;
    }
    Ok((buf, w, h))
}

fn draw_heatmap(root: &Area<'_>, map: &Heatmap, xa: &[f64], ya: &[f64], s: f64) -> R<()> {
    let (w, h) = root.dim_in_pixel();
    let tick_font = font(13.0 * s);
    let desc_font = font(15.0 * s);
    let small_font = font(12.0 * s);

    // Colour scale (in colour space, log10 with log_z).
    let zc = |v: f64| -> f64 {
        if !v.is_finite() || (map.log_z && v <= 0.0) {
            f64::NAN
        } else if map.log_z {
            v.log10()
        } else {
            v
        }
    };
    let (zmin, zmax) = map
        .z
        .iter()
        .flatten()
        .map(|&v| zc(v))
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    let any_missing = map.z.iter().flatten().any(|&v| !zc(v).is_finite());
    let (z0, z1) = match map.z_range {
        Some(r) => user_range(r, map.log_z, "z_range")?,
        None => auto_range(zmin, zmax, 0.0, map.log_z)?,
    };
    let zt = axis_ticks(z0, z1, map.log_z, ((f64::from(h) * 0.6) / (50.0 * s)).clamp(2.0, 8.0) as usize);

    // Colour bar column width from its labels.
    let max_z_label = zt.labels.iter().map(|l| text_width(root, l, &tick_font)).max().unwrap_or(0);
    let bar_x = px(14.0 * s) as i32;
    let bar_w = px(20.0 * s) as i32;
    let tick_len = px(5.0 * s) as i32;
    let mut legend_w = 0;
    if any_missing {
        legend_w = legend_w.max(text_width(root, "no data", &small_font) + px(22.0 * s));
    }
    let has_marks = map.mark.as_ref().is_some_and(|m| m.iter().flatten().any(|&b| b));
    if has_marks && !map.mark_label.is_empty() {
        legend_w = legend_w.max(text_width(root, &map.mark_label, &small_font) + px(22.0 * s));
    }
    let desc_w = if map.colorbar_label.is_empty() { 0 } else { px(26.0 * s) };
    let cb_w = ((bar_x + bar_w + tick_len) as u32 + px(6.0 * s) + max_z_label + desc_w + px(8.0 * s))
        .max(legend_w + bar_x as u32 + px(6.0 * s))
        .min(w / 2);
    let (main, cb) = root.split_horizontally(w - cb_w);

    // Main chart.
    let xe = cell_edges(xa, map.log_x);
    let ye = cell_edges(ya, map.log_y);
    let (mw, mh) = main.dim_in_pixel();
    let widest = |labels: &[String]| labels.iter().map(|l| text_width(root, l, &tick_font)).max().unwrap_or(0);
    let xt = heat_ticks(
        xa,
        &map.x,
        &xe,
        map.log_x,
        f64::from(mw) * 0.8,
        |l| f64::from(widest(l)) + 10.0 * s,
        ((f64::from(mw) * 0.8) / (95.0 * s)).clamp(2.0, 10.0) as usize,
    );
    let yt = heat_ticks(
        ya,
        &map.y,
        &ye,
        map.log_y,
        f64::from(mh) * 0.75,
        |_| 20.0 * s,
        ((f64::from(mh) * 0.7) / (55.0 * s)).clamp(2.0, 8.0) as usize,
    );
    let max_y_label = yt.labels.iter().map(|l| text_width(root, l, &tick_font)).max().unwrap_or(0);
    let y_area = max_y_label + px(14.0 * s) + if map.y_label.is_empty() { 0 } else { px(24.0 * s) };
    let x_area = px(26.0 * s) + if map.x_label.is_empty() { 0 } else { px(22.0 * s) };
    let (x0, x1) = (xe[0], xe[xe.len() - 1]);
    let (y0, y1) = (ye[0], ye[ye.len() - 1]);

    let mut builder = ChartBuilder::on(&main);
    builder.margin(px(8.0 * s)).margin_right(px(4.0 * s)).x_label_area_size(x_area).y_label_area_size(y_area);
    if !map.title.is_empty() {
        // The caption is centred over the map; shrink a title wider than it instead of clipping.
        let avail = f64::from(w - cb_w) - 16.0 * s;
        let width = f64::from(text_width(root, &map.title, &bold_font(16.0 * s)));
        let size = if width > avail && width > 0.0 { 16.0 * s * avail / width } else { 16.0 * s };
        builder.caption(&map.title, bold_font(size));
    }
    let mut chart = builder.build_cartesian_2d(Axis::new(x0, x1, &xt), Axis::new(y0, y1, &yt)).dr()?;
    let xfmt = |v: &f64| xt.label_at(*v, x0, x1);
    let yfmt = |v: &f64| yt.label_at(*v, y0, y1);
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(map.x_label.as_str())
        .y_desc(map.y_label.as_str())
        .label_style(tick_font.clone())
        .axis_desc_style(desc_font.clone())
        .x_label_formatter(&xfmt)
        .y_label_formatter(&yfmt)
        .axis_style(RGBColor(0x40, 0x40, 0x40).stroke_width(1))
        .draw()
        .dr()?;

    let color_of = |v: f64| -> (u8, u8, u8) {
        let c = zc(v);
        if c.is_finite() { viridis((c - z0) / (z1 - z0)) } else { NO_DATA_COLOR }
    };
    let cells = map.z.iter().enumerate().flat_map(|(r, row)| row.iter().enumerate().map(move |(c, &v)| (r, c, v)));
    chart
        .draw_series(
            cells
                .clone()
                .map(|(r, c, v)| Rectangle::new([(xe[c], ye[r]), (xe[c + 1], ye[r + 1])], rgb(color_of(v)).filled())),
        )
        .dr()?;

    let (pw, ph) = chart.plotting_area().dim_in_pixel();
    let cell_w = f64::from(pw) / map.x.len().max(1) as f64;
    let cell_h = f64::from(ph) / map.y.len().max(1) as f64;
    // A contrasting inset frame, plus a cross unless values are printed in the cell;
    // small cells get a thin cross only, so the colour stays visible.
    let big = cell_w.min(cell_h) >= 24.0 * s;
    let mark_frame = big || map.annotate;
    if let Some(mark) = &map.mark {
        let lw = if big { px(1.6 * s) } else { 1 };
        let (fx, fy) = (3.0 / cell_w.max(1.0), 3.0 / cell_h.max(1.0));
        for (r, c, v) in cells.clone() {
            if !mark[r][c] {
                continue;
            }
            let col = contrast(color_of(v)).stroke_width(lw);
            let (ax, bx) = (xe[c], xe[c + 1]);
            let (ay, by) = (ye[r], ye[r + 1]);
            let (ix, iy) = (fx * (bx - ax), fy * (by - ay));
            if mark_frame {
                chart
                    .draw_series(std::iter::once(Rectangle::new([(ax + ix, ay + iy), (bx - ix, by - iy)], col)))
                    .dr()?;
            }
            if !map.annotate {
                let ix = 0.25 * (bx - ax);
                let iy = 0.25 * (by - ay);
                chart
                    .draw_series([
                        PathElement::new(vec![(ax + ix, ay + iy), (bx - ix, by - iy)], col),
                        PathElement::new(vec![(ax + ix, by - iy), (bx - ix, ay + iy)], col),
                    ])
                    .dr()?;
            }
        }
    }
    if map.annotate {
        let ann_font = font((11.0 * s).min(cell_h * 0.45));
        for (r, c, v) in cells {
            if !zc(v).is_finite() {
                continue;
            }
            let text = fmt_sig(v, 3);
            if text_width(root, &text, &ann_font) as f64 + 4.0 > cell_w || cell_h < 12.0 {
                continue;
            }
            let text_color = contrast(color_of(v));
            let style = ann_font.clone().color(&text_color).pos(Pos::new(HPos::Center, VPos::Center));
            let centre = (0.5 * (xe[c] + xe[c + 1]), 0.5 * (ye[r] + ye[r + 1]));
            chart.draw_series(std::iter::once(Text::new(text, centre, style))).dr()?;
        }
    }

    // Colour bar, aligned with the plotting area.
    let (_, yr) = chart.plotting_area().get_pixel_range();
    let (top, bottom) = (yr.start, yr.end - 1);
    let height = (bottom - top).max(1);
    for py in top..=bottom {
        let t = f64::from(bottom - py) / f64::from(height);
        cb.draw(&Rectangle::new([(bar_x, py), (bar_x + bar_w, py + 1)], rgb(viridis(t)).filled())).dr()?;
    }
    cb.draw(&Rectangle::new([(bar_x, top), (bar_x + bar_w, bottom)], RGBColor(0x40, 0x40, 0x40).stroke_width(1)))
        .dr()?;
    let label_style = tick_font.pos(Pos::new(HPos::Left, VPos::Center));
    for (v, l) in zt.major.iter().zip(&zt.labels) {
        let py = bottom - ((v - z0) / (z1 - z0) * f64::from(height)).round() as i32;
        let xr = bar_x + bar_w;
        cb.draw(&PathElement::new(vec![(xr, py), (xr + tick_len, py)], RGBColor(0x40, 0x40, 0x40).stroke_width(1)))
            .dr()?;
        cb.draw(&Text::new(l.clone(), (xr + tick_len + px(4.0 * s) as i32, py), label_style.clone())).dr()?;
    }
    if !map.colorbar_label.is_empty() {
        let style = desc_font.transform(FontTransform::Rotate270).pos(Pos::new(HPos::Center, VPos::Center));
        let x = (cb_w - desc_w / 2 - px(4.0 * s)) as i32;
        cb.draw(&Text::new(map.colorbar_label.clone(), (x, (top + bottom) / 2), style)).dr()?;
    }
    // "no data" / mark legend under the bar.
    let mut ly = bottom + px(16.0 * s) as i32;
    let sw = px(11.0 * s) as i32;
    let small = small_font.pos(Pos::new(HPos::Left, VPos::Center));
    if any_missing {
        cb.draw(&Rectangle::new([(bar_x, ly - sw / 2), (bar_x + sw, ly + sw / 2)], rgb(NO_DATA_COLOR).filled()))
            .dr()?;
        cb.draw(&Text::new("no data", (bar_x + sw + 5, ly), small.clone())).dr()?;
        ly += px(17.0 * s) as i32;
    }
    if has_marks && !map.mark_label.is_empty() {
        let col = BLACK.stroke_width(px(1.4 * s));
        let (a, b) = ((bar_x, ly - sw / 2), (bar_x + sw, ly + sw / 2));
        if mark_frame {
            cb.draw(&Rectangle::new([a, b], col)).dr()?;
        }
        if !map.annotate {
            let (a, b) = ((a.0 + 2, a.1 + 2), (b.0 - 2, b.1 - 2));
            cb.draw(&PathElement::new(vec![a, b], col)).dr()?;
            cb.draw(&PathElement::new(vec![(a.0, b.1), (b.0, a.1)], col)).dr()?;
        }
        cb.draw(&Text::new(map.mark_label.clone(), (bar_x + sw + 5, ly), small)).dr()?;
    }
    let _ = w;
    Ok(())
}

// ---------------------------------------------------------------------------
// Atomic PNG writing.

fn write_atomic(path: &Path, rgb_buf: &[u8], w: u32, h: u32) -> Result<(), PlotError> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let name = path.file_name().ok_or_else(|| PlotError::InvalidInput {
        path: path.to_path_buf(),
        reason: "output path has no file name".to_string(),
    })?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let tmp = dir.join(format!(
        ".{}.{}-{}.tmp",
        name.to_string_lossy(),
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let io =
        |action: &'static str| move |source: std::io::Error| PlotError::Io { path: path.to_path_buf(), action, source };
    let result = (|| {
        let file =
            OpenOptions::new().write(true).create_new(true).open(&tmp).map_err(io("creating the temporary file"))?;
        let mut writer = BufWriter::new(file);
        image::codecs::png::PngEncoder::new(&mut writer)
            .write_image(rgb_buf, w, h, image::ColorType::Rgb8)
            .map_err(|source| PlotError::Encode { path: path.to_path_buf(), source })?;
        writer.flush().map_err(io("writing"))?;
        let file = writer.into_inner().map_err(|e| io("writing")(e.into_error()))?;
        file.sync_all().map_err(io("syncing"))?;
        drop(file);
        fs::rename(&tmp, path).map_err(io("renaming the temporary file into place"))
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    fn test_dir(name: &str) -> PathBuf {
        static N: AtomicU64 = AtomicU64::new(0);
        let d = std::env::temp_dir().join(format!(
            "funnelbot-plot-{}-{}-{}",
            name,
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        fs::create_dir_all(&d).unwrap();
        d
    }

    fn load(path: &Path) -> image::RgbImage {
        image::open(path).unwrap().to_rgb8()
    }

    fn count_color(img: &image::RgbImage, c: (u8, u8, u8)) -> usize {
        img.pixels().filter(|p| p.0 == [c.0, c.1, c.2]).count()
    }

    fn non_white(img: &image::RgbImage) -> usize {
        img.pixels().filter(|p| p.0 != [255, 255, 255]).count()
    }

    fn no_tmp_left(dir: &Path) {
        let left: Vec<_> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".tmp"))
            .collect();
        assert!(left.is_empty(), "temporary files left: {left:?}");
    }

    fn demo_figure() -> Figure {
        let n = 20_000;
        let t: Vec<f64> = (0..n).map(|i| i as f64 * 5e-4).collect();
        let e: Vec<f64> =
            t.iter().map(|&t| 0.2 * (-1.5 * t).exp() * (12.0 * t).cos() + 0.004 * (977.0 * t).sin()).collect();
        let f: Vec<f64> = t.iter().map(|&t| 0.3 * (-t).exp() + 0.02).collect();
        let e2: Vec<f64> = t.iter().map(|&t| -0.1 * (-2.0 * t).exp() * (7.0 * t).sin()).collect();
        let tau: Vec<f64> = t
            .iter()
            .enumerate()
            .map(|(i, &t)| if (5000..5100).contains(&i) { f64::NAN } else { 3.0 * (3.0 * t).sin() })
            .collect();
        let tau2: Vec<f64> = t.iter().map(|&t| -2.0 * (2.0 * t).cos()).collect();
        let cost: Vec<f64> = (0..60).map(|g| 50.0 * (-0.15 * f64::from(g)).exp() + 1e-3).collect();
        let mean: Vec<f64> = cost.iter().map(|c| c * 3.0).collect();
        let volts: Vec<f64> = t.iter().map(|_| 24.0).collect();
        Figure::new(vec![
            Panel::new("Tracking error, joint 1", "time [s]", "error [rad]")
                .with_funnel("e₁", &t, &e, &f, 0)
                .with_series(Series::line("e₂", t.clone(), e2).with_color(2)),
            Panel::new("Joint torques", "time [s]", "torque [N·m]")
                .with_series(Series::line("τ₁", t.clone(), tau))
                .with_series(Series::line("τ₂", t.clone(), tau2)),
            Panel::new("CMA-ES convergence", "generation", "cost [-]")
                .with_series(Series::indexed("best", cost))
                .with_series(Series::points("mean", (0..60).map(f64::from).collect::<Vec<_>>(), mean))
                .with_log_y(),
            Panel::new("Supply voltage (constant)", "time [s]", "voltage [V]").with_series(Series::line(
                "U",
                t.clone(),
                volts,
            )),
        ])
        .with_title("funnelbot report — test figure")
        .with_columns(2)
    }

    #[test]
    fn plot_multi_panel_figure() {
        let dir = test_dir("fig");
        let path = dir.join("figure.png");
        let fig = demo_figure();
        write_png(&path, &fig).unwrap();
        let img = load(&path);
        assert_eq!((img.width(), img.height()), fig.pixel_size());
        assert_eq!(img.width(), 1280);
        assert!(non_white(&img) > 10_000);
        assert!(count_color(&img, palette_color(0)) > 200);
        assert!(count_color(&img, palette_color(1)) > 200);
        no_tmp_left(&dir);
        // Overwriting an existing file works and is atomic.
        write_png(&path, &fig).unwrap();
        no_tmp_left(&dir);
        if let Ok(keep) = std::env::var("FUNNELBOT_PLOT_KEEP") {
            fs::copy(&path, Path::new(&keep).join("figure.png")).unwrap();
        }
        fs::remove_dir_all(&dir).unwrap();
    }

    fn demo_heatmap() -> Heatmap {
        let x: Vec<f64> = (0..8).map(|i| 10f64.powf(f64::from(i) * 0.25)).collect();
        let y: Vec<f64> = (0..6).map(|j| 0.1 * f64::from(j + 1)).collect();
        let z: Vec<Vec<f64>> =
            y.iter()
                .enumerate()
                .map(|(r, &yv)| {
                    x.iter()
                        .enumerate()
                        .map(|(c, &xv)| {
                            if r == 2 && c == 5 { f64::NAN } else { (xv.ln() - 1.0).powi(2) + 3.0 * (yv - 0.3).powi(2) }
                        })
                        .collect()
                })
                .collect();
        let mark = z.iter().map(|row| row.iter().map(|&v| v > 1.5).collect()).collect();
        Heatmap::new("Worst-case cost over gain grid", "k_p [1/s]", "k_d [-]", x, y, z)
            .with_colorbar_label("cost [-]")
            .with_marks(mark, "breach")
            .with_log_x()
            .with_annotations()
    }

    #[test]
    fn plot_heatmap() {
        let dir = test_dir("heat");
        let path = dir.join("heat.png");
        let map = demo_heatmap();
        write_heatmap_png(&path, &map).unwrap();
        let img = load(&path);
        assert_eq!((img.width(), img.height()), DEFAULT_HEATMAP_SIZE);
        assert!(non_white(&img) > 50_000);
        assert!(count_color(&img, NO_DATA_COLOR) > 100);
        // Both ends of the colour map are present (bar and cells).
        assert!(count_color(&img, viridis(0.0)) > 50);
        assert!(count_color(&img, viridis(1.0)) > 50);
        no_tmp_left(&dir);
        if let Ok(keep) = std::env::var("FUNNELBOT_PLOT_KEEP") {
            fs::copy(&path, Path::new(&keep).join("heat.png")).unwrap();
        }

        // A denser grid without annotations (cross marks, ordinary ticks).
        let x: Vec<f64> = (0..40).map(|i| f64::from(i) * 0.5).collect();
        let y: Vec<f64> = (0..25).map(|j| -1.0 + f64::from(j) * 0.1).collect();
        let z: Vec<Vec<f64>> =
            y.iter().map(|&yv| x.iter().map(|&xv| (xv * 0.4).sin() * yv + 0.1 * xv).collect()).collect();
        let mark = z.iter().map(|row| row.iter().map(|&v| v > 2.2).collect()).collect();
        let dense = Heatmap::new("Dense grid", "x [m]", "y [m]", x, y, z)
            .with_colorbar_label("value [-]")
            .with_marks(mark, "breach");
        let path2 = dir.join("dense.png");
        write_heatmap_png(&path2, &dense).unwrap();
        assert!(count_color(&load(&path2), viridis(1.0)) > 10);
        if let Ok(keep) = std::env::var("FUNNELBOT_PLOT_KEEP") {
            fs::copy(&path2, Path::new(&keep).join("heat_dense.png")).unwrap();
        }
        no_tmp_left(&dir);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn plot_degenerate_inputs() {
        let dir = test_dir("degenerate");
        let inf = f64::INFINITY;
        let panels = vec![
            Panel::new("empty", "x [-]", "y [-]").with_series(Series::line("none", vec![], vec![])),
            Panel::new("single point", "x [-]", "y [-]").with_series(Series::line("one", vec![1.0], vec![2.0])),
            Panel::new("constant", "x [-]", "y [-]")
                .with_series(Series::line("c", vec![0.0, 1.0, 2.0], vec![0.0, 0.0, 0.0]))
                .with_series(Series::dashed("d", vec![0.0, 1.0, 2.0], vec![0.0, 0.0, 0.0])),
            Panel::new("non-finite", "x [-]", "y [-]").with_series(Series::line(
                "nan",
                vec![0.0, 1.0, f64::NAN, 3.0, 4.0, 5.0, 6.0],
                vec![1.0, f64::NAN, 2.0, inf, -inf, 3.0, 1.0],
            )),
            Panel::new("log with non-positive", "gen [-]", "cost [-]")
                .with_series(Series::indexed("c", vec![0.0, -1.0, 10.0, 1.0, 0.0, 0.1]))
                .with_series(Series::indexed("all bad", vec![0.0, -1.0]))
                .with_log_y(),
            Panel::new("log all bad", "", "").with_series(Series::indexed("bad", vec![f64::NAN, 0.0])).with_log_y(),
            Panel::new("all nan", "", "").with_series(Series::points("p", vec![f64::NAN], vec![f64::NAN])),
            Panel::new("user ranges clip", "x", "y")
                .with_series(Series::line("big", vec![-2.0, 0.0, 2.0, 2.5], vec![-3.0, 3.0, -3.0, 1e6]))
                .with_x_range(-1.0, 1.0)
                .with_y_range(-1.0, 1.0),
            Panel::new("huge values", "x", "y").with_series(Series::line("big", vec![0.0, 1.0], vec![-1e300, 1e300])),
            Panel::new("", "", ""),
        ];
        let fig = Figure::new(panels).with_columns(3).with_panel_size(320, 200);
        let path = dir.join("degenerate.png");
        write_png(&path, &fig).unwrap();
        let img = load(&path);
        assert_eq!((img.width(), img.height()), (960, 800));
        assert!(non_white(&img) > 1000);
        if let Ok(keep) = std::env::var("FUNNELBOT_PLOT_KEEP") {
            fs::copy(&path, Path::new(&keep).join("degenerate.png")).unwrap();
        }

        // Degenerate heat maps: empty, single cell, all NaN, constant.
        let cases = [
            Heatmap::new("empty", "x", "y", vec![], vec![], vec![]),
            Heatmap::new("one", "x", "y", vec![0.0], vec![5.0], vec![vec![1.0]]),
            Heatmap::new("nan", "x", "y", vec![1.0, 2.0], vec![1.0], vec![vec![f64::NAN, inf]]),
            Heatmap::new("const", "x", "y", vec![1.0, 2.0], vec![1.0], vec![vec![3.0, 3.0]]).with_log_z(),
        ];
        for (i, map) in cases.iter().enumerate() {
            let p = dir.join(format!("heat{i}.png"));
            write_heatmap_png(&p, &map.clone().with_size(300, 200)).unwrap();
            let img = load(&p);
            assert_eq!((img.width(), img.height()), (300, 200));
            assert!(non_white(&img) > 100);
        }
        no_tmp_left(&dir);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn plot_errors() {
        let dir = test_dir("errors");
        let path = dir.join("bad.png");
        let fig = Figure::new(vec![
            Panel::new("ok", "x", "y").with_series(Series::line("a", vec![1.0], vec![1.0])),
            Panel::new("bad", "x", "y")
                .with_series(Series::line("good", vec![1.0], vec![1.0]))
                .with_series(Series::line("torque", vec![1.0, 2.0], vec![1.0])),
        ]);
        let err = write_png(&path, &fig).unwrap_err();
        assert!(matches!(
            &err,
            PlotError::LengthMismatch { series, x_len: 2, y_len: 1, .. } if series.contains("torque")
        ));
        let msg = err.to_string();
        assert!(msg.contains("torque") && msg.contains("bad.png"), "{msg}");

        let bad_range = Figure::new(vec![Panel::new("r", "x", "y").with_y_range(0.0, 1.0).with_log_y()]);
        let err = write_png(&path, &bad_range).unwrap_err();
        assert!(matches!(err, PlotError::InvalidInput { .. }), "{err}");
        assert!(matches!(write_png(&path, &Figure::default()), Err(PlotError::InvalidInput { .. })));
        assert!(matches!(write_png(&path, &demo_figure().with_panel_size(0, 0)), Err(PlotError::InvalidInput { .. })));

        let ragged = Heatmap::new("r", "x", "y", vec![1.0, 2.0], vec![1.0], vec![vec![1.0]]);
        let err = write_heatmap_png(&path, &ragged).unwrap_err();
        assert!(err.to_string().contains("row 0"), "{err}");
        let unsorted = Heatmap::new("u", "x", "y", vec![2.0, 1.0], vec![1.0], vec![vec![1.0, 1.0]]);
        assert!(write_heatmap_png(&path, &unsorted).is_err());

        // Missing directory: an I/O error naming the path, nothing written.
        let missing = dir.join("no/such/dir/x.png");
        let small = Figure::new(vec![Panel::new("p", "x", "y")]).with_panel_size(100, 100);
        let err = write_png(&missing, &small).unwrap_err();
        assert!(matches!(err, PlotError::Io { .. }));
        assert!(err.to_string().contains("x.png"));
        assert!(!path.exists());
        no_tmp_left(&dir);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn plot_decimation_keeps_envelope() {
        let b = Bounds { x0: 0.0, x1: 1.0, y0: -2.0, y1: 2.0 };
        let n = 100_000;
        let pts: Vec<Pt> = (0..n)
            .map(|i| {
                let x = i as f64 / (n - 1) as f64;
                let y = if i == 54_321 { 1.9 } else { (40.0 * x).sin() };
                (x, y)
            })
            .collect();
        let d = decimate_m4(&pts, &b, 500);
        assert!(d.len() <= 4 * 501, "{}", d.len());
        assert!(d.iter().any(|p| (p.1 - 1.9).abs() < 1e-12), "spike lost");
        assert!((d[0].0 - 0.0).abs() < 1e-12 && (d[d.len() - 1].0 - 1.0).abs() < 1e-12);
        assert!(d.windows(2).all(|w| w[0].0 <= w[1].0));
        // Short polylines are untouched.
        assert_eq!(decimate_m4(&pts[..100], &b, 500).len(), 100);
    }

    #[test]
    fn plot_clipping_and_ticks() {
        let b = Bounds { x0: 0.0, x1: 1.0, y0: 0.0, y1: 1.0 };
        let polys = clip_polyline(&[(-1.0, 0.5), (0.5, 0.5), (0.5, 2.0), (0.7, 0.5)], &b);
        assert_eq!(polys.len(), 2);
        assert!(polys.iter().flatten().all(|&p| b.contains(p)));
        assert!(clip_polyline(&[(2.0, 2.0), (3.0, 3.0)], &b).is_empty());

        let t = linear_ticks(0.0, 1.0, 5);
        assert_eq!(t.labels, ["0", "0.2", "0.4", "0.6", "0.8", "1.0"]);
        let t = log_ticks(-6.0, 2.0, 6);
        assert!(t.labels.contains(&"10⁻⁶".to_string()) && t.labels.contains(&"10²".to_string()));
        assert!(log_ticks(0.1, 0.3, 6).major.len() >= 2);
        assert!(log_ticks(-0.5, 0.9, 6).labels.contains(&"1".to_string()));
        assert_eq!(fmt_sig(0.000123456, 3), "1.23×10⁻⁴");
        assert_eq!(fmt_sig(12.5, 3), "12.5");
        assert_eq!(fmt_tick(150_000.0, 50_000.0, true), "1.5×10⁵");
    }
}
