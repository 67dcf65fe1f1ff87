//! Line figures: a grid of [`Panel`]s, each a plotters chart with its mesh, ticks, optional
//! `log_scale()` y axis and series legend.

use plotters::coord::ranged1d::ValueFormatter;
use plotters::coord::types::RangedCoordf64;
use plotters::element::DashedPathElement;
use plotters::prelude::*;

use super::{
    AXIS_GREY, Area, OrDraw, PALETTE, PlotError, R, bold_font, decades, fitting, font, invalid, px, rgb, scale_for,
    text_width, tick_label,
};

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LineStyle {
    /// Solid line.
    #[default]
    Solid,
    /// Dashed line (reference signals, funnel bounds).
    Dashed,
    /// Unconnected dots.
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
    /// Index into [`super::PALETTE`]; `None` takes the panel's next colour.
    pub color: Option<usize>,
}

impl Series {
    fn new(label: impl Into<String>, x: impl Into<Vec<f64>>, y: impl Into<Vec<f64>>, style: LineStyle) -> Self {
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

    /// Sets the palette index.
    pub fn with_color(mut self, palette_index: usize) -> Self {
        self.color = Some(palette_index);
        self
    }
}

/// Where a panel's legend goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Legend {
    /// Shown when the panel has more than one labelled series, in the corner that covers
    /// the fewest data points.
    #[default]
    Auto,
    /// Never shown.
    Hidden,
    UpperLeft,
    UpperRight,
    LowerLeft,
    LowerRight,
}

/// One chart: axes, series, legend.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Panel {
    /// Title above the chart (empty: none).
    pub title: String,
    /// X axis label with unit, e.g. `"time [s]"`.
    pub x_label: String,
    /// Y axis label with unit.
    pub y_label: String,
    pub series: Vec<Series>,
    /// Logarithmic y axis (plotters' `log_scale()`); non-positive values are skipped.
    pub log_y: bool,
    /// Fixed x range; `None`: the data range.
    pub x_range: Option<(f64, f64)>,
    /// Fixed y range; `None`: the data range plus 5 % (whole decades with `log_y`).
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

    /// Adds a funnel band: `+upper` dashed and labelled `label`, `−lower` dashed without a
    /// label, both in palette colour `color` (a symmetric funnel passes the same bound twice).
    pub fn with_funnel(mut self, label: &str, x: &[f64], upper: &[f64], lower: &[f64], color: usize) -> Self {
        let neg: Vec<f64> = lower.iter().map(|b| -b).collect();
        self.series.push(Series::dashed(label, x, upper).with_color(color));
        self.series.push(Series::dashed("", x, neg).with_color(color));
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
    /// Panels per row (at least 1, at most the number of panels).
    pub columns: usize,
    /// Size of one panel in pixels; fonts and lines scale with it.
    pub panel_size: (u32, u32),
}

impl Figure {
    /// One column of 640×400 panels.
    pub fn new(panels: Vec<Panel>) -> Self {
        Self { title: None, panels, columns: 1, panel_size: (640, 400) }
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
    fn grid(&self) -> (usize, usize) {
        let n = self.panels.len().max(1);
        let cols = self.columns.clamp(1, n);
        (cols, n.div_ceil(cols))
    }

    fn title_height(&self) -> u32 {
        match &self.title {
            Some(t) if !t.is_empty() => px(36.0, scale_for(self.panel_size)),
            _ => 0,
        }
    }

    /// Size of the whole picture in pixels (saturating).
    pub(super) fn pixel_size(&self) -> (u32, u32) {
        let (cols, rows) = self.grid();
        let (pw, ph) = self.panel_size;
        let w = u64::from(pw) * cols as u64;
        let h = u64::from(ph) * rows as u64 + u64::from(self.title_height());
        (u32::try_from(w).unwrap_or(u32::MAX), u32::try_from(h).unwrap_or(u32::MAX))
    }
}

pub(super) fn draw_figure(root: &Area<'_>, fig: &Figure) -> R<()> {
    validate(fig)?;
    let s = scale_for(fig.panel_size);
    root.fill(&WHITE).dr()?;
    let body = match &fig.title {
        Some(t) if !t.is_empty() => {
            let (w, _) = root.dim_in_pixel();
            let size = fitting(root, t, 20.0 * s, f64::from(w) - 20.0 * s);
            let (head, body) = root.split_vertically(fig.title_height());
            head.draw(&Text::new(
                t.as_str(),
                ((w / 2) as i32, (fig.title_height() / 2) as i32),
                bold_font(size).pos(plotters::style::text_anchor::Pos::new(
                    plotters::style::text_anchor::HPos::Center,
                    plotters::style::text_anchor::VPos::Center,
                )),
            ))
            .dr()?;
            body
        }
        _ => root.clone(),
    };
    let (cols, rows) = fig.grid();
    for (area, panel) in body.split_evenly((rows, cols)).iter().zip(&fig.panels) {
        draw_panel(area, panel, s)?;
    }
    Ok(())
}

fn validate(fig: &Figure) -> R<()> {
    for (pi, p) in fig.panels.iter().enumerate() {
        let panel = if p.title.is_empty() { format!("#{pi}") } else { p.title.clone() };
        for (si, s) in p.series.iter().enumerate() {
            if s.x.len() != s.y.len() {
                let series = if s.label.is_empty() { format!("#{si}") } else { s.label.clone() };
                return Err(PlotError::LengthMismatch { panel, series, x_len: s.x.len(), y_len: s.y.len() });
            }
        }
        for (name, r) in [("x_range", p.x_range), ("y_range", p.y_range)] {
            let Some((lo, hi)) = r else { continue };
            let positive = p.log_y && name == "y_range";
            if !(lo.is_finite() && hi.is_finite() && lo < hi) || (positive && lo <= 0.0) {
                let expected = if positive { "0 < lo < hi, finite" } else { "lo < hi, finite" };
                return Err(invalid(format!("panel `{panel}` {name}"), format!("({lo}, {hi})"), expected));
            }
        }
    }
    Ok(())
}

/// A point in axis space: y is log10(y) on a log axis.
type Pt = (f64, f64);

/// The axis box in axis space.
#[derive(Clone, Copy)]
struct Bounds {
    x: (f64, f64),
    y: (f64, f64),
}

/// Runs of consecutive usable points in axis space; an unusable point (non-finite, or
/// non-positive on a log axis) ends a run.
fn runs(s: &Series, log_y: bool) -> Vec<Vec<Pt>> {
    let (mut out, mut cur) = (Vec::new(), Vec::new());
    for (&x, &y) in s.x.iter().zip(&s.y) {
        let y = if !log_y {
            y
        } else if y > 0.0 {
            y.log10()
        } else {
            f64::NAN
        };
        if x.is_finite() && y.is_finite() {
            cur.push((x, y));
        } else if !cur.is_empty() {
            out.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// The data range `lo..hi` of the usable values with a 5 % margin (linear) or widened to
/// whole decades (log, `lo`, `hi` in log10); a degenerate range is widened to a visible one.
fn auto_range(lo: f64, hi: f64, log: bool) -> (f64, f64) {
    if !(lo.is_finite() && hi.is_finite()) {
        return if log { (1.0, 10.0) } else { (0.0, 1.0) };
    }
    if log {
        return decades(10f64.powf(lo), 10f64.powf(hi));
    }
    if hi - lo <= f64::EPSILON * hi.abs().max(lo.abs()).max(1e-300) {
        let half = if lo == 0.0 { 1.0 } else { 0.1 * lo.abs() };
        return (lo - half, hi + half);
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

fn min_max(v: impl Iterator<Item = f64>) -> (f64, f64) {
    v.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)))
}

fn draw_panel(area: &Area<'_>, panel: &Panel, s: f64) -> R<()> {
    let runs: Vec<Vec<Vec<Pt>>> = panel.series.iter().map(|ser| runs(ser, panel.log_y)).collect();
    let all = || runs.iter().flatten().flatten();
    // Time axes start and end with the data: no margin on x, unless the range is degenerate.
    let x = panel.x_range.unwrap_or_else(|| match min_max(all().map(|p| p.0)) {
        (lo, hi) if hi > lo => (lo, hi),
        (lo, hi) => auto_range(lo, hi, false),
    });
    // The y range of the points inside the x range.
    let inside = |p: &&Pt| p.0 >= x.0 && p.0 <= x.1;
    let y = match panel.y_range {
        Some(r) => r,
        None => {
            let (lo, hi) = min_max(all().filter(inside).map(|p| p.1));
            auto_range(lo, hi, panel.log_y)
        }
    };
    let to_axis = |v: f64| if panel.log_y { v.log10() } else { v };
    let b = Bounds { x, y: (to_axis(y.0), to_axis(y.1)) };
    if panel.log_y {
        let coord: LogCoord<f64> = (y.0..y.1).log_scale().into();
        chart(area, panel, s, b, coord, 6, &runs)
    } else {
        let coord: RangedCoordf64 = (y.0..y.1).into();
        chart(area, panel, s, b, coord, 8, &runs)
    }
}

/// Draws a panel on the y axis `ycoord` (linear or logarithmic); `b` is the axis box in
/// axis space, `runs` the usable points of each series.
fn chart<Y>(
    area: &Area<'_>,
    panel: &Panel,
    s: f64,
    b: Bounds,
    ycoord: Y,
    max_y_labels: usize,
    runs: &[Vec<Vec<Pt>>],
) -> R<()>
where
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let (w, h) = area.dim_in_pixel();
    let tick_font = font(13.0 * s);
    let n_x = ((f64::from(w) * 0.8) / (90.0 * s)).clamp(2.0, 10.0) as usize;
    let n_y = ((f64::from(h) * 0.65) / (40.0 * s)).clamp(2.0, max_y_labels as f64) as usize;
    // Plotters does not size the label areas to their labels: measure the labels it will draw.
    let (x_span, y_span) = (b.x.1 - b.x.0, if panel.log_y { 0.0 } else { b.y.1 - b.y.0 });
    let y_tick_w =
        ycoord.key_points(n_y).iter().map(|v| text_width(area, &tick_label(*v, y_span), &tick_font)).max().unwrap_or(0);
    let y_area = y_tick_w + px(12.0, s) + if panel.y_label.is_empty() { 0 } else { px(24.0, s) };
    let x_area = px(22.0, s) + if panel.x_label.is_empty() { 0 } else { px(22.0, s) };

    let mut builder = ChartBuilder::on(area);
    builder.margin(px(6.0, s)).margin_right(px(18.0, s)).x_label_area_size(x_area).y_label_area_size(y_area);
    if !panel.title.is_empty() {
        let size = fitting(area, &panel.title, 15.0 * s, f64::from(w) - 12.0 * s);
        builder.caption(&panel.title, bold_font(size));
    }
    let from_axis = |y: f64| if panel.log_y { 10f64.powf(y) } else { y };
    let mut chart = builder.build_cartesian_2d(b.x.0..b.x.1, ycoord).dr()?;
    chart
        .configure_mesh()
        .x_labels(n_x)
        .y_labels(n_y)
        .x_label_formatter(&|v| tick_label(*v, x_span))
        .y_label_formatter(&|v| tick_label(*v, y_span))
        .x_desc(panel.x_label.as_str())
        .y_desc(panel.y_label.as_str())
        .label_style(tick_font)
        .axis_desc_style(font(14.0 * s))
        .axis_style(AXIS_GREY.stroke_width(1))
        .bold_line_style(BLACK.mix(0.12))
        .light_line_style(BLACK.mix(0.04))
        .draw()
        .dr()?;

    let lw = px(1.6, s);
    let mut taken = [false; PALETTE.len()];
    for ser in &panel.series {
        if let Some(c) = ser.color {
            taken[c % PALETTE.len()] = true;
        }
    }
    let mut drawn = Vec::new();
    let mut labels = 0;
    for (ser, runs) in panel.series.iter().zip(runs) {
        let idx = ser.color.unwrap_or_else(|| {
            let free = taken.iter().position(|t| !t).unwrap_or(0);
            taken[free] = true;
            free
        });
        let color = rgb(PALETTE[idx % PALETTE.len()]);
        let style = color.stroke_width(lw);
        let to_data = |p: &Pt| (p.0, from_axis(p.1));
        let pieces: Vec<Vec<Pt>> = match ser.style {
            LineStyle::Points => vec![runs.iter().flatten().copied().filter(|p| b.contains(*p)).collect()],
            _ => runs.iter().flat_map(|r| clip_polyline(r, &b)).collect(),
        };
        let mut has_data = false;
        for piece in pieces.iter().filter(|p| !p.is_empty()) {
            has_data = true;
            let pts: Vec<(f64, f64)> = piece.iter().map(to_data).collect();
            drawn.extend(pts.iter().map(|p| chart.backend_coord(p)));
            match (ser.style, pts.len()) {
                (LineStyle::Points, _) | (_, 1) => {
                    let r = px(2.5, s);
                    chart.draw_series(pts.iter().map(|&p| Circle::new(p, r, color.filled()))).dr()?;
                }
                (LineStyle::Solid, _) => {
                    // Segment by segment: plotters joins a wide polyline with unbounded miters,
                    // and a chattering signal's sharp turns become spikes across the figure.
                    chart.draw_series(pts.windows(2).map(|w| PathElement::new(vec![w[0], w[1]], style))).dr()?;
                }
                (LineStyle::Dashed, _) => {
                    chart.draw_series(DashedLineSeries::new(pts, px(7.0, s), px(5.0, s), style)).dr()?;
                }
            }
        }
        if ser.label.is_empty() {
            continue;
        }
        // The legend entry hangs on an empty series: a series drawn in pieces (or not at
        // all) still has exactly one entry.
        let a = chart.draw_series(std::iter::empty::<Circle<(f64, f64), u32>>()).dr()?;
        labels += 1;
        let label = match (has_data, runs.is_empty()) {
            (true, _) => ser.label.clone(),
            (false, true) => format!("{} (no data)", ser.label),
            (false, false) => format!("{} (off scale)", ser.label),
        };
        let (len, gap) = (px(22.0, s) as i32, px(4.0, s));
        match ser.style {
            LineStyle::Solid => {
                a.label(label).legend(move |(x, y)| PathElement::new(vec![(x, y), (x + len, y)], style))
            }
            LineStyle::Dashed => a
                .label(label)
                .legend(move |(x, y)| DashedPathElement::new(vec![(x, y), (x + len, y)], px(7.0, s), gap, style)),
            LineStyle::Points => {
                a.label(label).legend(move |(x, y)| Circle::new((x + len / 2, y), px(2.5, s), color.filled()))
            }
        };
    }

    let position = match panel.legend {
        Legend::Hidden => return Ok(()),
        Legend::Auto if labels < 2 => return Ok(()),
        Legend::Auto => {
            let rows = labels as u32;
            let widest = panel.series.iter().map(|ser| text_width(area, &ser.label, &font(12.0 * s)) + px(60.0, s));
            let size = (widest.max().unwrap_or(0), rows * px(17.0, s) + px(10.0, s));
            least_covered_corner(&drawn, chart.plotting_area().get_pixel_range(), size, px(10.0, s) as i32)
        }
        Legend::UpperLeft => SeriesLabelPosition::UpperLeft,
        Legend::UpperRight => SeriesLabelPosition::UpperRight,
        Legend::LowerLeft => SeriesLabelPosition::LowerLeft,
        Legend::LowerRight => SeriesLabelPosition::LowerRight,
    };
    chart
        .configure_series_labels()
        .position(position)
        .margin(px(10.0, s))
        .label_font(font(12.0 * s))
        .background_style(WHITE.mix(0.85))
        .border_style(AXIS_GREY.mix(0.6))
        .draw()
        .dr()
}

impl Bounds {
    fn contains(&self, p: Pt) -> bool {
        p.0 >= self.x.0 && p.0 <= self.x.1 && p.1 >= self.y.0 && p.1 <= self.y.1
    }
}

/// The parts of a polyline inside the box. Plotters does not clip: a point outside the
/// axis range is drawn outside the plotting area, over the tick labels and the next panel.
fn clip_polyline(run: &[Pt], b: &Bounds) -> Vec<Vec<Pt>> {
    if let [p] = run {
        return if b.contains(*p) { vec![vec![*p]] } else { vec![] };
    }
    let mut out: Vec<Vec<Pt>> = Vec::new();
    let mut cur: Vec<Pt> = Vec::new();
    for w in run.windows(2) {
        let Some((t0, t1)) = clip_segment(w[0], w[1], b) else {
            if !cur.is_empty() {
                out.push(std::mem::take(&mut cur));
            }
            continue;
        };
        let (a, c) = (lerp(w[0], w[1], t0), lerp(w[0], w[1], t1));
        if cur.is_empty() || t0 > 0.0 {
            if !cur.is_empty() {
                out.push(std::mem::take(&mut cur));
            }
            cur.push(a);
        }
        cur.push(c);
        if t1 < 1.0 {
            out.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// Liang-Barsky: the parameter interval `[t0, t1]` of segment `p → q` inside the box.
fn clip_segment(p: Pt, q: Pt, b: &Bounds) -> Option<(f64, f64)> {
    let (dx, dy) = (q.0 - p.0, q.1 - p.1);
    let (mut t0, mut t1) = (0.0_f64, 1.0_f64);
    for (den, num) in [(-dx, p.0 - b.x.0), (dx, b.x.1 - p.0), (-dy, p.1 - b.y.0), (dy, b.y.1 - p.1)] {
        if den == 0.0 {
            if num < 0.0 {
                return None;
            }
        } else {
            let t = num / den;
            if den < 0.0 { t0 = t0.max(t) } else { t1 = t1.min(t) }
        }
    }
    (t0 <= t1).then_some((t0, t1))
}

fn lerp(p: Pt, q: Pt, t: f64) -> Pt {
    (p.0 + t * (q.0 - p.0), p.1 + t * (q.1 - p.1))
}

/// The corner whose legend box (`size`, `margin` from the axes) covers the fewest drawn
/// points: plotters places a legend where it is told, over the data or not.
fn least_covered_corner(
    drawn: &[(i32, i32)],
    (xr, yr): (std::ops::Range<i32>, std::ops::Range<i32>),
    (w, h): (u32, u32),
    margin: i32,
) -> SeriesLabelPosition {
    let (w, h) = (w as i32, h as i32);
    let corners = [
        (SeriesLabelPosition::UpperRight, xr.end - margin - w, yr.start + margin),
        (SeriesLabelPosition::UpperLeft, xr.start + margin, yr.start + margin),
        (SeriesLabelPosition::LowerRight, xr.end - margin - w, yr.end - margin - h),
        (SeriesLabelPosition::LowerLeft, xr.start + margin, yr.end - margin - h),
    ];
    let covered = |&(_, x, y): &(SeriesLabelPosition, i32, i32)| {
        drawn.iter().filter(|p| p.0 >= x && p.0 <= x + w && p.1 >= y && p.1 <= y + h).count()
    };
    // The first corner wins ties: upper right when nothing is covered.
    corners.iter().min_by_key(|c| covered(c)).map_or(SeriesLabelPosition::UpperRight, |c| c.0.clone())
}

#[cfg(test)]
mod tests {
    use super::*;

    const UNIT: Bounds = Bounds { x: (0.0, 1.0), y: (0.0, 1.0) };

    #[test]
    fn a_line_leaving_and_reentering_the_box_is_cut_at_its_edges() {
        let run = [(0.5, 0.5), (0.5, 1.5), (0.5, 2.0), (0.7, 0.5)];
        let parts = clip_polyline(&run, &UNIT);
        assert_eq!(parts.len(), 2, "{parts:?}");
        assert_eq!(parts[0], vec![(0.5, 0.5), (0.5, 1.0)]);
        let [a, b] = parts[1][..] else { panic!("{parts:?}") };
        assert!((a.1 - 1.0).abs() < 1e-12 && (a.0 - (0.5 + 0.2 / 1.5)).abs() < 1e-12, "{a:?}");
        assert_eq!(b, (0.7, 0.5));
    }

    #[test]
    fn a_segment_outside_the_box_is_dropped_and_one_crossing_it_is_kept() {
        assert_eq!(clip_segment((2.0, 0.0), (3.0, 1.0), &UNIT), None);
        assert_eq!(clip_segment((-1.0, 0.5), (2.0, 0.5), &UNIT), Some((1.0 / 3.0, 2.0 / 3.0)));
    }

    #[test]
    fn nan_and_nonpositive_log_values_break_the_line() {
        let s = Series::line("", vec![1.0, 2.0, 3.0, 4.0, 5.0], vec![1.0, f64::NAN, 10.0, -1.0, 100.0]);
        assert_eq!(runs(&s, true), vec![vec![(1.0, 0.0)], vec![(3.0, 1.0)], vec![(5.0, 2.0)]]);
        assert_eq!(runs(&s, false).len(), 2);
    }

    #[test]
    fn the_legend_goes_to_the_emptiest_corner() {
        let area = (0..100, 0..100);
        let upper_right: Vec<(i32, i32)> = (0..50).map(|i| (80 + i % 10, 5 + i % 10)).collect();
        let pos = least_covered_corner(&upper_right, area.clone(), (30, 20), 5);
        assert!(matches!(pos, SeriesLabelPosition::UpperLeft), "{pos:?}");
        assert!(matches!(least_covered_corner(&[], area, (30, 20), 5), SeriesLabelPosition::UpperRight));
    }
}
