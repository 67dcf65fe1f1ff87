//! Figures rendered end to end: size, colours present, errors that name the field.
//! `FUNNELBOT_PLOT_KEEP=<dir>` keeps the pictures for a look.

use std::path::Path;

use super::*;

fn keep(name: &str, png: &[u8]) {
    if let Ok(dir) = std::env::var("FUNNELBOT_PLOT_KEEP") {
        std::fs::write(Path::new(&dir).join(name), png).unwrap();
    }
}

fn load(png: &[u8]) -> image::RgbImage {
    image::load_from_memory_with_format(png, image::ImageFormat::Png).unwrap().to_rgb8()
}

fn count(img: &image::RgbImage, (r, g, b): (u8, u8, u8)) -> usize {
    img.pixels().filter(|p| p.0 == [r, g, b]).count()
}

fn demo_figure() -> Figure {
    let t: Vec<f64> = (0..20_000).map(|i| f64::from(i) * 5e-4).collect();
    let e: Vec<f64> = t.iter().map(|&t| 0.2 * (-1.5 * t).exp() * (12.0 * t).cos()).collect();
    let f: Vec<f64> = t.iter().map(|&t| 0.3 * (-t).exp() + 0.02).collect();
    let tau: Vec<f64> = t
        .iter()
        .enumerate()
        .map(|(i, &t)| if (5000..5100).contains(&i) { f64::NAN } else { 3.0 * (3.0 * t).sin() })
        .collect();
    let cost: Vec<f64> = (0..60).map(|g| 50.0 * (-0.15 * f64::from(g)).exp() + 1e-3).collect();
    let gens: Vec<f64> = (0..60).map(f64::from).collect();
    Figure::new(vec![
        Panel::new("Tracking error, joint 1", "time [s]", "error [rad]")
            .with_series(Series::line("e₁", t.clone(), e).with_color(0))
            .with_funnel("±F", &t, &f, &f, 6),
        Panel::new("Joint torque (zoom, clipped)", "time [s]", "torque [N·m]")
            .with_series(Series::line("τ₁", t.clone(), tau))
            .with_series(Series::dashed("τ₁/2", t.clone(), vec![1.0; t.len()]))
            .with_x_range(2.0, 6.0)
            .with_y_range(-1.0, 1.0),
        Panel::new("CMA-ES convergence", "generation", "cost [-]")
            .with_series(Series::line("best", gens.clone(), cost.clone()))
            .with_series(Series::points("mean", gens, cost.iter().map(|c| 3.0 * c).collect::<Vec<_>>()))
            .with_log_y(),
        Panel::new("Nothing to draw", "time [s]", "voltage [V]").with_series(Series::line(
            "V",
            vec![0.0, 1.0],
            vec![f64::NAN, f64::NAN],
        )),
    ])
    .with_title("funnelbot — test figure")
    .with_columns(2)
}

#[test]
fn a_figure_has_its_grid_size_and_draws_every_palette_colour_it_uses() {
    let fig = demo_figure();
    let png = render_png(&fig).unwrap();
    let img = load(&png);
    assert_eq!((img.width(), img.height()), fig.pixel_size());
    assert_eq!(img.width(), 1280);
    for c in [PALETTE[0], PALETTE[1], PALETTE[6]] {
        assert!(count(&img, c) > 200, "colour {c:?} drawn on {} pixels", count(&img, c));
    }
    // The same figure renders to the same bytes.
    assert!(render_png(&fig).unwrap() == png, "rendering is deterministic");
    keep("figure.png", &png);
}

#[test]
fn a_heat_map_shows_both_ends_of_viridis_and_its_missing_cells_in_grey() {
    let x: Vec<f64> = (0..8).map(|i| 10f64.powf(f64::from(i) * 0.25)).collect();
    let y: Vec<f64> = (0..6).map(|j| 0.1 * f64::from(j + 1)).collect();
    let z: Vec<Vec<f64>> = y
        .iter()
        .enumerate()
        .map(|(r, &yv)| {
            let z = |(c, &xv): (usize, &f64)| {
                if r == 2 && c == 5 { f64::NAN } else { (xv.ln() - 1.0).powi(2) + 3.0 * (yv - 0.3).powi(2) }
            };
            x.iter().enumerate().map(z).collect()
        })
        .collect();
    let mark: Vec<Vec<bool>> = z.iter().map(|row| row.iter().map(|&v| v > 1.5).collect()).collect();
    for (name, map) in [
        ("heat.png", Heatmap::new("Cost over a gain grid", "k_p [1/s]", "k_d [-]", x.clone(), y.clone(), z.clone())),
        (
            "heat_log.png",
            Heatmap::new("Log colours", "k_p [1/s]", "k_d [-]", x.clone(), y.clone(), z.clone())
                .with_log_z()
                .with_log_y(),
        ),
    ] {
        let map =
            map.with_colorbar_label("cost [-]").with_marks(mark.clone(), "breach").with_log_x().with_annotations();
        let png = render_heatmap_png(&map).unwrap();
        let img = load(&png);
        assert_eq!((img.width(), img.height()), map.size);
        let (lo, hi) = (ViridisRGB::get_color(0.0), ViridisRGB::get_color(1.0));
        assert!(count(&img, (lo.0, lo.1, lo.2)) > 50, "{name}: darkest viridis missing");
        assert!(count(&img, (hi.0, hi.1, hi.2)) > 50, "{name}: brightest viridis missing");
        assert!(count(&img, (0xC8, 0xC8, 0xC8)) > 100, "{name}: no-data grey missing");
        keep(name, &png);
    }
}

#[test]
fn bad_input_names_the_field_and_what_is_allowed() {
    let fig = Figure::new(vec![Panel::new("p", "x", "y").with_series(Series::line("s", vec![1.0, 2.0], vec![1.0]))]);
    let e = render_png(&fig).unwrap_err().to_string();
    assert!(e.contains("series `s`") && e.contains("2 x values but 1 y values"), "{e}");

    let fig = Figure::new(vec![Panel::new("p", "x", "y").with_y_range(0.0, 1.0).with_log_y()]);
    let e = render_png(&fig).unwrap_err().to_string();
    assert!(e.contains("y_range = (0, 1)") && e.contains("0 < lo < hi"), "{e}");

    let fig = Figure::new(vec![Panel::new("p", "x", "y")]).with_panel_size(10, 400);
    let e = render_png(&fig).unwrap_err().to_string();
    assert!(e.contains("picture size = 10x400 pixels"), "{e}");

    let map = Heatmap::new("h", "x", "y", vec![1.0, 1.0], vec![1.0], vec![vec![0.0, 0.0]]);
    let e = render_heatmap_png(&map).unwrap_err().to_string();
    assert!(e.contains("x[1] = 1") && e.contains("strictly increasing"), "{e}");

    let map = Heatmap::new("h", "x", "y", vec![1.0, 2.0], vec![1.0], vec![vec![0.0]]);
    let e = render_heatmap_png(&map).unwrap_err().to_string();
    assert!(e.contains("z[0] length = 1") && e.contains("2 (one per x centre)"), "{e}");
}

#[test]
fn tick_labels_are_short_and_free_of_float_noise() {
    assert_eq!(tick_label(0.1 + 0.2, 0.0), "0.3");
    assert_eq!(tick_label(-2.5, 0.0), "-2.5");
    assert_eq!(tick_label(1e-5, 0.0), "1e-5");
    assert_eq!(tick_label(2.5e-4, 0.0), "2.5e-4");
    assert_eq!(tick_label(100_000.0, 0.0), "1e5");
    assert_eq!(tick_label(1234.5678, 0.0), "1235");
    assert_eq!(tick_label(0.0, 0.0), "0");
    assert_eq!(tick_label(-2.776e-17, 0.5), "0");
    assert_eq!(short_number(0.45012, 3), "0.45");
}

#[test]
fn log_ranges_widen_to_whole_decades() {
    let near = |(a, b): (f64, f64), (c, d): (f64, f64)| (a / c - 1.0).abs() < 1e-6 && (b / d - 1.0).abs() < 1e-6;
    assert!(near(decades(0.003, 0.4), (1e-3, 1.0)));
    assert!(near(decades(2.0, 3.0), (1.0, 10.0)));
    assert!(near(decades(1.0, 1.0), (1.0, 10.0)));
    let (lo, hi) = decades(0.003, 0.4);
    assert!(lo <= 1e-3 && hi >= 1.0, "both decades inside ({lo}, {hi})");
}
