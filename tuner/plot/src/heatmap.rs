//! Heat maps over a parameter grid: plotters' mesh on linear or `log_scale()` axes with ticks
//! at the grid values, cells coloured by plotters' `ViridisRGB`, a colour bar (a second
//! plotters chart), optional marks on chosen cells and the cell values printed inside.

use std::ops::Range;

use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::{
    AXIS_GREY, Area, OrDraw, R, bold_font, fitting, font, invalid, px, scale_for, short_number, text_width, tick_label,
};

/// Colour of cells without data (NaN / ±inf, or non-positive with `log_z`).
const NO_DATA: RGBColor = RGBColor(0xC8, 0xC8, 0xC8);

/// Most tick labels on a heat map axis; a longer grid labels every second (third, ...) value.
const MAX_TICKS: usize = 12;

/// A colour-coded grid `z[row][col]` at cell centres `(x[col], y[row])`; row 0 at the bottom.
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
    /// Cells to mark (e.g. funnel breaches), the shape of `z`: a contrasting frame, and a
    /// cross unless the values are printed.
    pub mark: Option<Vec<Vec<bool>>>,
    /// What a mark means, shown under the colour bar (empty: nothing shown).
    pub mark_label: String,
    /// Fixed colour range; `None`: the finite data range.
    pub z_range: Option<(f64, f64)>,
    /// Logarithmic x axis (cell edges at geometric midpoints).
    pub log_x: bool,
    /// Logarithmic y axis.
    pub log_y: bool,
    /// Logarithmic colour scale; non-positive cells count as "no data".
    pub log_z: bool,
    /// Print each value into its cell when it fits.
    pub annotate: bool,
    /// Picture size in pixels.
    pub size: (u32, u32),
}

impl Heatmap {
    /// A 720×480 heat map, linear axes, no marks.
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
            size: (720, 480),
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

    /// Logarithmic x axis.
    pub fn with_log_x(mut self) -> Self {
        self.log_x = true;
        self
    }

    /// Logarithmic y axis.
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

    /// `v` on the colour scale (log10 with `log_z`); `None` for "no data".
    fn colour_value(&self, v: f64) -> Option<f64> {
        match (v.is_finite(), self.log_z) {
            (false, _) => None,
            (true, true) => (v > 0.0).then(|| v.log10()),
            (true, false) => Some(v),
        }
    }
}

/// An axis (linear or log) with ticks at given values. Plotters' `with_key_points` keeps the
/// inner axis' formatting option, and its linear f64 axis has none the mesh accepts with a
/// custom label formatter, so this wrapper declares the default one.
struct Ticked<A> {
    axis: A,
    ticks: Vec<f64>,
}

impl<A: Ranged<ValueType = f64>> Ranged for Ticked<A> {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, v: &f64, limit: (i32, i32)) -> i32 {
        self.axis.map(v, limit)
    }

    fn key_points<H: KeyPointHint>(&self, hint: H) -> Vec<f64> {
        // Bold points only: no light mesh lines between the labelled values.
        if hint.weight().allow_light_points() { Vec::new() } else { self.ticks.clone() }
    }

    fn range(&self) -> Range<f64> {
        self.axis.range()
    }
}

/// Checks a centre axis and returns its cell edges: midpoints (geometric on a log axis),
/// the ends half a cell beyond the outer centres.
fn edges(c: &[f64], log: bool, name: &str) -> R<Vec<f64>> {
    let expected = if log { "finite, positive, strictly increasing" } else { "finite, strictly increasing" };
    for (i, &v) in c.iter().enumerate() {
        let bad = !v.is_finite() || (log && v <= 0.0) || (i > 0 && v <= c[i - 1]);
        if bad {
            return Err(invalid(format!("heat map {name}[{i}]"), v, expected));
        }
    }
    if c.is_empty() {
        return Err(invalid(format!("heat map {name}"), "[]", "at least one centre"));
    }
    let a: Vec<f64> = c.iter().map(|&v| if log { v.log10() } else { v }).collect();
    let n = a.len();
    let e: Vec<f64> = if n == 1 {
        let half = if log || a[0] == 0.0 { 0.5 } else { 0.5 * a[0].abs() };
        vec![a[0] - half, a[0] + half]
    } else {
        let mut e = vec![a[0] - 0.5 * (a[1] - a[0])];
        e.extend(a.windows(2).map(|w| 0.5 * (w[0] + w[1])));
        e.push(a[n - 1] + 0.5 * (a[n - 1] - a[n - 2]));
        e
    };
    Ok(e.into_iter().map(|v| if log { 10f64.powf(v) } else { v }).collect())
}

/// The grid values to label: all of them, or every k-th when there are more than [`MAX_TICKS`].
fn grid_ticks(c: &[f64]) -> Vec<f64> {
    let step = c.len().div_ceil(MAX_TICKS).max(1);
    c.iter().step_by(step).copied().collect()
}

/// Colour-bar ticks on a log scale: the powers of ten inside `lo..hi`, or 1-2-5 steps when
/// fewer than two fit. Plotters' log axis ticks only powers of ten, and none on a range
/// narrower than a decade.
fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let within = |mantissas: &[f64]| -> Vec<f64> {
        let (a, b) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
        (a..=b)
            .flat_map(|k| mantissas.iter().map(move |m| m * 10f64.powi(k)))
            .filter(|v| *v >= lo * (1.0 - 1e-9) && *v <= hi * (1.0 + 1e-9))
            .collect()
    };
    for m in [&[1.0][..], &[1.0, 2.0, 5.0], &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]] {
        let t = within(m);
        if t.len() >= 2 {
            return t;
        }
    }
    vec![lo, hi]
}

fn validate(map: &Heatmap) -> R<(Vec<f64>, Vec<f64>)> {
    let xe = edges(&map.x, map.log_x, "x")?;
    let ye = edges(&map.y, map.log_y, "y")?;
    if map.z.len() != map.y.len() {
        return Err(invalid("heat map z rows", map.z.len(), format!("{} (one per y centre)", map.y.len())));
    }
    if let Some((r, row)) = map.z.iter().enumerate().find(|(_, row)| row.len() != map.x.len()) {
        return Err(invalid(
            format!("heat map z[{r}] length"),
            row.len(),
            format!("{} (one per x centre)", map.x.len()),
        ));
    }
    if let Some(mark) = &map.mark
        && (mark.len() != map.z.len() || mark.iter().any(|row| row.len() != map.x.len()))
    {
        let shape = format!("{} rows of {}", mark.len(), mark.first().map_or(0, Vec::len));
        return Err(invalid(
            "heat map mark shape",
            shape,
            format!("the shape of z, {} x {}", map.y.len(), map.x.len()),
        ));
    }
    if let Some((lo, hi)) = map.z_range
        && (!(lo.is_finite() && hi.is_finite() && lo < hi) || (map.log_z && lo <= 0.0))
    {
        let expected = if map.log_z { "0 < lo < hi, finite" } else { "lo < hi, finite" };
        return Err(invalid("heat map z_range", format!("({lo}, {hi})"), expected));
    }
    Ok((xe, ye))
}

/// The colour range in colour space (log10 with `log_z`).
fn colour_range(map: &Heatmap) -> (f64, f64) {
    if let Some((lo, hi)) = map.z_range {
        return if map.log_z { (lo.log10(), hi.log10()) } else { (lo, hi) };
    }
    let (lo, hi) = map
        .z
        .iter()
        .flatten()
        .filter_map(|&v| map.colour_value(v))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    match (lo.is_finite(), hi > lo) {
        (false, _) => (0.0, 1.0),
        (true, false) => {
            let half = if map.log_z || lo == 0.0 { 0.5 } else { 0.1 * lo.abs() };
            (lo - half, hi + half)
        }
        (true, true) => (lo, hi),
    }
}

/// Black or white, whichever reads better on `c`.
fn contrast(c: RGBColor) -> RGBColor {
    let luma = 0.299 * f64::from(c.0) + 0.587 * f64::from(c.1) + 0.114 * f64::from(c.2);
    if luma > 140.0 { BLACK } else { WHITE }
}

pub(super) fn draw(root: &Area<'_>, map: &Heatmap) -> R<()> {
    let (xe, ye) = validate(map)?;
    root.fill(&WHITE).dr()?;
    let s = scale_for(map.size) * 0.95;
    let (z0, z1) = colour_range(map);
    let colour = |v: f64| match map.colour_value(v) {
        Some(c) => ViridisRGB::get_color(((c - z0) / (z1 - z0)).clamp(0.0, 1.0)),
        None => NO_DATA,
    };
    let (w, _) = root.dim_in_pixel();

    // The colour bar's column: bar, tick labels, label, and the key under it.
    let tick_font = font(13.0 * s);
    let (bar_lo, bar_hi) = if map.log_z { (10f64.powf(z0), 10f64.powf(z1)) } else { (z0, z1) };
    let z_ticks =
        if map.log_z { log_ticks(bar_lo, bar_hi) } else { RangedCoordf64::from(bar_lo..bar_hi).key_points(7) };
    let label_w = z_ticks
        .iter()
        .map(|v| text_width(root, &tick_label(*v, if map.log_z { 0.0 } else { z1 - z0 }), &tick_font))
        .max()
        .unwrap_or(0);
    let key_w =
        ["no data", map.mark_label.as_str()].iter().map(|t| text_width(root, t, &font(12.0 * s))).max().unwrap_or(0);
    let desc_w = if map.colorbar_label.is_empty() { 0 } else { px(26.0, s) };
    let bar_w = px(20.0, s);
    let cb_w = (px(14.0, s) + bar_w + px(10.0, s) + label_w + desc_w + px(10.0, s)).max(key_w + px(36.0, s)).min(w / 2);
    let (main, bar) = root.split_horizontally(w - cb_w);

    let x_ticks = grid_ticks(&map.x);
    let y_ticks = grid_ticks(&map.y);
    let (x0, x1) = (xe[0], xe[xe.len() - 1]);
    let (y0, y1) = (ye[0], ye[ye.len() - 1]);
    let lin = |a: f64, b: f64, ticks: Vec<f64>| Ticked { axis: RangedCoordf64::from(a..b), ticks };
    let log = |a: f64, b: f64, ticks: Vec<f64>| Ticked { axis: LogCoord::<f64>::from((a..b).log_scale()), ticks };
    let plot = match (map.log_x, map.log_y) {
        (false, false) => cells(&main, map, s, &xe, &ye, lin(x0, x1, x_ticks), lin(y0, y1, y_ticks), &colour)?,
        (true, false) => cells(&main, map, s, &xe, &ye, log(x0, x1, x_ticks), lin(y0, y1, y_ticks), &colour)?,
        (false, true) => cells(&main, map, s, &xe, &ye, lin(x0, x1, x_ticks), log(y0, y1, y_ticks), &colour)?,
        (true, true) => cells(&main, map, s, &xe, &ye, log(x0, x1, x_ticks), log(y0, y1, y_ticks), &colour)?,
    };

    // The colour bar: a second plotters chart, aligned with the map's plotting area.
    let (top, bottom) = (plot.start, plot.end);
    let (_, h) = root.dim_in_pixel();
    let bar_area = bar.margin(top.max(0) as u32, (h as i32 - bottom).max(0) as u32, px(14.0, s), 0);
    let bar_area = bar_area.split_horizontally(bar_w + px(10.0, s) + label_w + desc_w).0;
    if map.log_z {
        let y = Ticked { axis: LogCoord::<f64>::from((bar_lo..bar_hi).log_scale()), ticks: z_ticks };
        colour_bar(&bar_area, map, s, bar_w, (z0, z1), y)?;
    } else {
        let y = Ticked { axis: RangedCoordf64::from(bar_lo..bar_hi), ticks: z_ticks };
        colour_bar(&bar_area, map, s, bar_w, (z0, z1), y)?;
    }

    // The key under the bar: what grey and what a mark mean.
    let key_font = font(12.0 * s).pos(Pos::new(HPos::Left, VPos::Center));
    let sw = px(11.0, s) as i32;
    let x = px(14.0, s) as i32;
    let mut y = bottom + px(18.0, s) as i32;
    let any_missing = map.z.iter().flatten().any(|&v| map.colour_value(v).is_none());
    if any_missing {
        bar.draw(&Rectangle::new([(x, y - sw / 2), (x + sw, y + sw / 2)], NO_DATA.filled())).dr()?;
        bar.draw(&Text::new("no data", (x + sw + 5, y), key_font.clone())).dr()?;
        y += px(17.0, s) as i32;
    }
    let any_mark = map.mark.as_ref().is_some_and(|m| m.iter().flatten().any(|&b| b));
    if any_mark && !map.mark_label.is_empty() {
        mark(&bar, (x, y - sw / 2), (x + sw, y + sw / 2), BLACK, px(1.4, s), map.annotate, 2)?;
        bar.draw(&Text::new(map.mark_label.as_str(), (x + sw + 5, y), key_font)).dr()?;
    }
    Ok(())
}

/// Draws the mesh, the cells, their marks and values; returns the plotting area's pixel
/// rows (top..bottom) for the colour bar.
#[allow(clippy::too_many_arguments)]
fn cells<X, Y>(
    area: &Area<'_>,
    map: &Heatmap,
    s: f64,
    xe: &[f64],
    ye: &[f64],
    xc: X,
    yc: Y,
    colour: &dyn Fn(f64) -> RGBColor,
) -> R<Range<i32>>
where
    X: Ranged<ValueType = f64> + ValueFormatter<f64>,
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let (w, _) = area.dim_in_pixel();
    let tick_font = font(13.0 * s);
    let y_tick_w = map.y.iter().map(|v| text_width(area, &tick_label(*v, 0.0), &tick_font)).max().unwrap_or(0);
    let mut builder = ChartBuilder::on(area);
    builder
        .margin(px(8.0, s))
        .margin_right(px(4.0, s))
        .x_label_area_size(px(26.0, s) + if map.x_label.is_empty() { 0 } else { px(22.0, s) })
        .y_label_area_size(y_tick_w + px(14.0, s) + if map.y_label.is_empty() { 0 } else { px(24.0, s) });
    if !map.title.is_empty() {
        builder.caption(&map.title, bold_font(fitting(area, &map.title, 16.0 * s, f64::from(w) - 16.0 * s)));
    }
    let mut chart = builder.build_cartesian_2d(xc, yc).dr()?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_label_formatter(&|v| tick_label(*v, 0.0))
        .y_label_formatter(&|v| tick_label(*v, 0.0))
        .x_desc(map.x_label.as_str())
        .y_desc(map.y_label.as_str())
        .label_style(tick_font)
        .axis_desc_style(font(15.0 * s))
        .axis_style(AXIS_GREY.stroke_width(1))
        .draw()
        .dr()?;
    let grid = || map.z.iter().enumerate().flat_map(|(r, row)| row.iter().enumerate().map(move |(c, &v)| (r, c, v)));
    chart
        .draw_series(
            grid().map(|(r, c, v)| Rectangle::new([(xe[c], ye[r]), (xe[c + 1], ye[r + 1])], colour(v).filled())),
        )
        .dr()?;

    // Marks and values in pixel space: insets and text sizes are in pixels, not data units.
    let corner =
        |r: usize, c: usize| (chart.backend_coord(&(xe[c], ye[r + 1])), chart.backend_coord(&(xe[c + 1], ye[r])));
    let (cell_w, cell_h) = {
        let ((ax, ay), (bx, by)) = corner(0, 0);
        ((bx - ax).abs(), (by - ay).abs())
    };
    let big = f64::from(cell_w.min(cell_h)) >= 24.0 * s;
    for (r, c, v) in grid() {
        let ((ax, ay), (bx, by)) = corner(r, c);
        let ink = contrast(colour(v));
        if map.mark.as_ref().is_some_and(|m| m[r][c]) {
            let (lw, inset) = if big { (px(1.6, s), 3) } else { (1, 1) };
            mark(area, (ax, ay), (bx, by), ink, lw, map.annotate, inset)?;
        }
        if map.annotate && map.colour_value(v).is_some() {
            let style =
                font((11.0 * s).min(f64::from(cell_h) * 0.45)).color(&ink).pos(Pos::new(HPos::Center, VPos::Center));
            let text = short_number(v, 3);
            if i64::from(text_width(area, &text, &style)) + 4 <= i64::from(bx - ax) && cell_h >= 12 {
                area.draw(&Text::new(text, ((ax + bx) / 2, (ay + by) / 2), style)).dr()?;
            }
        }
    }
    let (_, rows) = chart.plotting_area().get_pixel_range();
    let (_, top) = area.get_base_pixel();
    Ok(rows.start - top..rows.end - top)
}

/// A mark on the pixel box `a`–`b`: a frame `inset` pixels inside, and a cross unless the
/// cell shows its value.
fn mark(area: &Area<'_>, a: (i32, i32), b: (i32, i32), ink: RGBColor, lw: u32, annotated: bool, inset: i32) -> R<()> {
    let style = ink.stroke_width(lw);
    let (a, b) = ((a.0 + inset, a.1 + inset), (b.0 - inset, b.1 - inset));
    area.draw(&Rectangle::new([a, b], style)).dr()?;
    if !annotated {
        let (dx, dy) = ((b.0 - a.0) / 4, (b.1 - a.1) / 4);
        area.draw(&PathElement::new(vec![(a.0 + dx, a.1 + dy), (b.0 - dx, b.1 - dy)], style)).dr()?;
        area.draw(&PathElement::new(vec![(a.0 + dx, b.1 - dy), (b.0 - dx, a.1 + dy)], style)).dr()?;
    }
    Ok(())
}

/// The colour bar: viridis strips over the colour range `z` (colour space), ticks and label
/// on the right by plotters' mesh on the `y` axis (data units).
fn colour_bar<Y>(area: &Area<'_>, map: &Heatmap, s: f64, bar_w: u32, z: (f64, f64), y: Y) -> R<()>
where
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let (w, h) = area.dim_in_pixel();
    let z_span = if map.log_z { 0.0 } else { z.1 - z.0 };
    let mut chart = ChartBuilder::on(area)
        .set_label_area_size(LabelAreaPosition::Right, w.saturating_sub(bar_w))
        .build_cartesian_2d(0.0..1.0, y)
        .dr()?;
    chart
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_label_formatter(&|v| tick_label(*v, z_span))
        .y_desc(map.colorbar_label.as_str())
        .label_style(font(13.0 * s))
        .axis_desc_style(font(15.0 * s))
        .axis_style(AXIS_GREY.stroke_width(1))
        .draw()
        .dr()?;
    let strips = h.max(1);
    let from_colour = |c: f64| if map.log_z { 10f64.powf(c) } else { c };
    chart
        .draw_series((0..strips).map(|i| {
            let t = |i: u32| z.0 + (z.1 - z.0) * f64::from(i) / f64::from(strips);
            let col = ViridisRGB::get_color((f64::from(i) + 0.5) / f64::from(strips));
            Rectangle::new([(0.0, from_colour(t(i))), (1.0, from_colour(t(i + 1)))], col.filled())
        }))
        .dr()?;
    chart.plotting_area().draw(&Rectangle::new([(0.0, from_colour(z.0)), (1.0, from_colour(z.1))], AXIS_GREY)).dr()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_cell_edges_are_geometric_midpoints() {
        let e = edges(&[1.0, 100.0], true, "x").unwrap_or_else(|_| panic!("valid axis"));
        let want = [0.1, 10.0, 1000.0];
        assert!(e.iter().zip(want).all(|(a, b)| (a / b - 1.0).abs() < 1e-12), "{e:?}");
    }

    #[test]
    fn colour_bar_ticks_fall_back_to_1_2_5_inside_one_decade() {
        assert_eq!(log_ticks(0.01, 3.0), vec![0.01, 0.1, 1.0]);
        assert_eq!(log_ticks(1.5, 6.0), vec![2.0, 5.0]);
        let t = log_ticks(2.1, 2.9);
        assert_eq!(t, vec![2.1, 2.9]);
    }

    #[test]
    fn long_grids_label_every_kth_value() {
        let c: Vec<f64> = (0..30).map(f64::from).collect();
        assert_eq!(grid_ticks(&c).len(), 10);
        assert_eq!(grid_ticks(&c[..5]).len(), 5);
    }
}
