//! PNG figures: of an evaluation, mean error per tilt bin per method (the paper's Figure 4)
//! and the gate τ against the IMU prior error; of a dataset, the distribution of gravity
//! directions on the sphere with tilt and prior-error histograms (the paper's Figure 3).
//!
//! Shapes are drawn with plotters' bitmap backend. Text is not drawn by plotters (its font
//! path needs TrueType fonts from the system); it comes from the public-domain 8×8 bitmap
//! glyphs of `font8x8` (ASCII), so figures render identically on any machine with no font
//! installed.
use plotters::coord::Shift;
use plotters::coord::cartesian::Cartesian2d;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use crate::eval_metrics::{FramePrediction, Method, Metrics};

/// Why a figure could not be drawn.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("cannot draw figure: {0}")]
pub struct FigureError(pub String);

fn draw_err<E: std::fmt::Display>(e: E) -> FigureError {
    FigureError(e.to_string())
}

/// Method colours, in [`Method::ALL`] order.
const PALETTE: [[u8; 3]; 8] = [
    [150, 150, 150],
    [230, 159, 0],
    [86, 180, 233],
    [0, 158, 115],
    [204, 121, 167],
    [213, 94, 0],
    [0, 114, 178],
    [120, 60, 20],
];

fn colour(m: Method) -> RGBColor {
    let i = Method::ALL.iter().position(|&x| x == m).unwrap_or(0);
    let [r, g, b] = PALETTE[i];
    RGBColor(r, g, b)
}

/// Width in pixels of `text` drawn by [`draw_text`] at `scale`.
pub fn text_width(text: &str, scale: u32) -> i32 {
    (text.chars().count() as u32 * 8 * scale) as i32
}

/// Draws ASCII `text` with its top-left corner at `(x, y)`, each glyph pixel a `scale`×`scale`
/// block; characters outside ASCII are drawn as `?`, pixels outside the image are skipped.
pub fn draw_text(img: &mut image::RgbImage, x: i32, y: i32, text: &str, scale: u32, rgb: [u8; 3]) {
    let s = scale.max(1) as i32;
    for (k, ch) in text.chars().enumerate() {
        let code = if ch.is_ascii() {
            ch as usize
        } else {
            b'?' as usize
        };
        let glyph = font8x8::legacy::BASIC_LEGACY[code];
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..8 {
                if bits & (1 << col) == 0 {
                    continue;
                }
                for dy in 0..s {
                    for dx in 0..s {
                        let px = x + (k as i32 * 8 + col) * s + dx;
                        let py = y + row as i32 * s + dy;
                        if px >= 0
                            && py >= 0
                            && (px as u32) < img.width()
                            && (py as u32) < img.height()
                        {
                            img.put_pixel(px as u32, py as u32, image::Rgb(rgb));
                        }
                    }
                }
            }
        }
    }
}

/// A text to draw once plotters has finished with the buffer.
struct Label {
    x: i32,
    y: i32,
    text: String,
    scale: u32,
    rgb: [u8; 3],
}

impl Label {
    fn new(x: i32, y: i32, text: impl Into<String>, scale: u32) -> Self {
        Self {
            x,
            y,
            text: text.into(),
            scale,
            rgb: [0, 0, 0],
        }
    }

    /// Horizontally centred on `x`.
    fn centred(x: i32, y: i32, text: impl Into<String>, scale: u32) -> Self {
        let text = text.into();
        Self::new(x - text_width(&text, scale) / 2, y, text, scale)
    }

    /// Right-aligned to end at `x`.
    fn right(x: i32, y: i32, text: impl Into<String>, scale: u32) -> Self {
        let text = text.into();
        Self::new(x - text_width(&text, scale), y, text, scale)
    }
}

/// Runs `draw` on a white `w`×`h` canvas, then draws the labels it returns.
fn canvas<F>(w: u32, h: u32, draw: F) -> Result<image::RgbImage, FigureError>
where
    F: FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>) -> Result<Vec<Label>, FigureError>,
{
    let mut buf = vec![255u8; (w * h * 3) as usize];
    let labels = {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let labels = draw(&root)?;
        root.present().map_err(draw_err)?;
        labels
    };
    let mut img = image::RgbImage::from_raw(w, h, buf)
        .ok_or_else(|| FigureError("canvas buffer has the wrong size".into()))?;
    for l in &labels {
        draw_text(&mut img, l.x, l.y, &l.text, l.scale, l.rgb);
    }
    Ok(img)
}

/// About five round tick values from 0 to `max`.
fn ticks(max: f64) -> Vec<f64> {
    let raw = (max / 5.0).max(1e-9);
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    (0..)
        .map(|i| i as f64 * step)
        .take_while(|v| *v <= max + 1e-9)
        .collect()
}

/// A tick value with as many decimals as the tick step needs (all ticks of an axis alike).
fn tick_label(v: f64, ticks: &[f64]) -> String {
    let step = ticks.get(1).map_or(1.0, |t| t - ticks[0]);
    let decimals = if step >= 1.0 {
        0
    } else {
        // 0.2 → 1, 0.25 → 2, 0.05 → 2.
        (1..=6)
            .find(|&d| ((step * 10f64.powi(d)).round() - step * 10f64.powi(d)).abs() < 1e-6)
            .unwrap_or(6) as usize
    };
    format!("{v:.decimals$}")
}

/// A chart with `f64` axes on the bitmap backend.
type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Horizontal grid lines at round values from 0 to `top` across `x`, labelled at the left.
fn y_grid(
    chart: &mut Chart<'_, '_>,
    x: (f64, f64),
    top: f64,
    labels: &mut Vec<Label>,
) -> Result<(), FigureError> {
    let grid = RGBColor(225, 225, 225);
    let yt = ticks(top);
    for &t in &yt {
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(x.0, t), (x.1, t)],
                grid.stroke_width(1),
            )))
            .map_err(draw_err)?;
        let (px, py) = chart.backend_coord(&(x.0, t));
        labels.push(Label::right(px - 6, py - 4, tick_label(t, &yt), 1));
    }
    Ok(())
}

/// Grouped bars: mean error (degrees) of every method with answers, per 30° tilt bin.
pub fn tilt_bin_chart(metrics: &Metrics) -> Result<image::RgbImage, FigureError> {
    let methods: Vec<Method> = Method::ALL
        .into_iter()
        .filter(|m| metrics.methods.get(*m).n > 0)
        .collect();
    let ymax = metrics
        .tilt_bins
        .iter()
        .flat_map(|b| methods.iter().filter_map(|m| b.methods.get(*m).mean))
        .fold(0.0f64, f64::max)
        .max(1.0)
        * 1.1;
    let (w, h) = (960u32, 540u32);
    canvas(w, h, |root| {
        let mut labels = vec![Label::centred(
            w as i32 / 2,
            10,
            "Mean angular error (deg) by camera tilt (deg)",
            2,
        )];
        let mut chart = ChartBuilder::on(root)
            .margin_top(80)
            .margin_bottom(50)
            .margin_left(70)
            .margin_right(20)
            .build_cartesian_2d(0f64..6f64, 0f64..ymax)
            .map_err(draw_err)?;
        y_grid(&mut chart, (0.0, 6.0), ymax / 1.1, &mut labels)?;
        let k = methods.len().max(1) as f64;
        let bar = 0.8 / k;
        for (b, bin) in metrics.tilt_bins.iter().enumerate() {
            for (i, m) in methods.iter().enumerate() {
                if let Some(v) = bin.methods.get(*m).mean {
                    let x0 = b as f64 + 0.1 + i as f64 * bar;
                    chart
                        .draw_series(std::iter::once(Rectangle::new(
                            [(x0, 0.0), (x0 + bar * 0.9, v)],
                            colour(*m).filled(),
                        )))
                        .map_err(draw_err)?;
                }
            }
            let (px, py) = chart.backend_coord(&(b as f64 + 0.5, 0.0));
            let text = format!("{:.0}-{:.0} (n={})", bin.lo_deg, bin.hi_deg, bin.count);
            labels.push(Label::centred(px, py + 8, text, 1));
        }
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(0.0, ymax), (0.0, 0.0), (6.0, 0.0)],
                BLACK.stroke_width(1),
            )))
            .map_err(draw_err)?;
        // Legend: a swatch and a name per method, in two rows.
        for (i, m) in methods.iter().enumerate() {
            let (x, y) = (70 + (i as i32 % 4) * 220, 36 + (i as i32 / 4) * 18);
            root.draw(&Rectangle::new(
                [(x, y), (x + 12, y + 10)],
                colour(*m).filled(),
            ))
            .map_err(draw_err)?;
            labels.push(Label::new(x + 18, y + 1, m.label(), 1));
        }
        labels.push(Label::centred(
            w as i32 / 2,
            h as i32 - 20,
            "tilt bin (deg)",
            1,
        ));
        Ok(labels)
    })
}

/// Gate τ of every frame against its IMU prior error (points), with the mean τ of each
/// prior-error bin (line).
pub fn tau_vs_prior_error_chart(
    frames: &[FramePrediction],
    metrics: &Metrics,
) -> Result<image::RgbImage, FigureError> {
    let pts: Vec<(f64, f64)> = frames
        .iter()
        .filter_map(|f| f.tau.map(|t| (f.prior_err_deg, t)))
        .collect();
    let xmax = (pts.iter().map(|p| p.0).fold(60.0f64, f64::max) / 10.0).ceil() * 10.0 + 10.0;
    let xmax = xmax.min(180.0);
    let (w, h) = (800u32, 540u32);
    canvas(w, h, |root| {
        let mut labels = vec![Label::centred(
            w as i32 / 2,
            10,
            "Gate tau vs IMU prior error",
            2,
        )];
        let mut chart = ChartBuilder::on(root)
            .margin_top(60)
            .margin_bottom(50)
            .margin_left(60)
            .margin_right(30)
            .build_cartesian_2d(0f64..xmax, 0f64..1.05f64)
            .map_err(draw_err)?;
        y_grid(&mut chart, (0.0, xmax), 1.0, &mut labels)?;
        let xt = ticks(xmax);
        for &t in &xt {
            let (px, py) = chart.backend_coord(&(t, 0.0));
            labels.push(Label::centred(px, py + 8, tick_label(t, &xt), 1));
        }
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(0.0, 1.05), (0.0, 0.0), (xmax, 0.0)],
                BLACK.stroke_width(1),
            )))
            .map_err(draw_err)?;
        // Mean τ per prior-error bin, at the bin's centre (the open last bin: halfway to xmax).
        let means: Vec<(f64, f64)> = metrics
            .gate_by_prior_error
            .iter()
            .filter_map(|b| {
                let lo = b.lo.unwrap_or(0.0);
                let hi = b.hi.unwrap_or(xmax.max(lo));
                Some((0.5 * (lo + hi), b.mean_tau?))
            })
            .collect();
        let red = RGBColor(213, 94, 0);
        chart
            .draw_series(std::iter::once(PathElement::new(
                means.clone(),
                red.stroke_width(2),
            )))
            .map_err(draw_err)?;
        chart
            .draw_series(means.iter().map(|&p| Circle::new(p, 4, red.filled())))
            .map_err(draw_err)?;
        // Frames on top of the line.
        let dot = RGBColor(0, 114, 178).mix(0.6);
        chart
            .draw_series(pts.iter().map(|&p| Circle::new(p, 3, dot.filled())))
            .map_err(draw_err)?;
        if pts.is_empty() {
            let (px, py) = chart.backend_coord(&(xmax / 2.0, 0.5));
            labels.push(Label::centred(px, py, "no frame has a tau", 2));
        }
        labels.push(Label::centred(
            w as i32 / 2,
            h as i32 - 20,
            "IMU prior error (deg); dots: frames, line: mean tau per bin",
            1,
        ));
        labels.push(Label::new(8, 40, "tau", 1));
        Ok(labels)
    })
}

/// PNG bytes of `img`.
pub fn encode_png(img: &image::RgbImage) -> Result<Vec<u8>, FigureError> {
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .map_err(draw_err)?;
    Ok(out)
}

/// Five-stop approximation of the viridis colour map, `t` in [0, 1].
fn viridis(t: f64) -> RGBColor {
    const STOPS: [[f64; 3]; 5] = [
        [68.0, 1.0, 84.0],
        [59.0, 82.0, 139.0],
        [33.0, 145.0, 140.0],
        [94.0, 201.0, 98.0],
        [253.0, 231.0, 37.0],
    ];
    let x = t.clamp(0.0, 1.0) * 4.0;
    let i = (x.floor() as usize).min(3);
    let f = x - i as f64;
    let c = |k: usize| (STOPS[i][k] + f * (STOPS[i + 1][k] - STOPS[i][k])).round() as u8;
    RGBColor(c(0), c(1), c(2))
}

/// Position on the Lambert azimuthal equal-area disc of radius 1 centred on the upright
/// gravity `+Y` (the camera convention of DESIGN.md): radius `sin(tilt/2)`, so equal areas
/// of the sphere get equal areas of the disc and cell counts read as densities. Camera `+X`
/// points right, camera `+Z` (forward) points up. `None` for a non-finite or zero vector.
pub fn equal_area_disc(g: [f64; 3]) -> Option<(f64, f64)> {
    let n = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
    if !(n.is_finite() && n > 0.0) {
        return None;
    }
    let tilt = (g[1] / n).clamp(-1.0, 1.0).acos();
    let rho = (0.5 * tilt).sin();
    let h = (g[0] * g[0] + g[2] * g[2]).sqrt();
    if h <= 1e-12 * n {
        // Straight up or straight down: the centre, or (any point of) the rim.
        return Some(if g[1] > 0.0 { (0.0, 0.0) } else { (rho, 0.0) });
    }
    Some((rho * g[0] / h, rho * g[2] / h))
}

/// Counts of `values` in the bins between consecutive `edges`; values past the last edge
/// fall into the last bin, non-finite values are skipped.
fn bin_counts(values: &[f64], edges: &[f64]) -> Vec<usize> {
    let mut counts = vec![0usize; edges.len().saturating_sub(1)];
    if counts.is_empty() {
        return counts;
    }
    for &v in values.iter().filter(|v| v.is_finite()) {
        let k = edges[1..]
            .iter()
            .position(|&hi| v < hi)
            .unwrap_or(counts.len() - 1);
        counts[k] += 1;
    }
    counts
}

/// One histogram panel on `area`; returns its labels.
fn histogram_panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    values: &[f64],
    edges: &[f64],
    title: &str,
    last_open: bool,
) -> Result<Vec<Label>, FigureError> {
    let counts = bin_counts(values, edges);
    let n = values.iter().filter(|v| v.is_finite()).count().max(1) as f64;
    let fractions: Vec<f64> = counts.iter().map(|&c| 100.0 * c as f64 / n).collect();
    let ymax = fractions.iter().copied().fold(1.0f64, f64::max) * 1.1;
    let (x0, x1) = (edges[0], edges[edges.len() - 1]);
    let mut chart = ChartBuilder::on(area)
        .margin_top(50)
        .margin_bottom(50)
        .margin_left(55)
        .margin_right(20)
        .build_cartesian_2d(x0..x1, 0f64..ymax)
        .map_err(draw_err)?;
    let mut labels = Vec::new();
    let (ax, _) = area.get_base_pixel();
    let (aw, _) = area.dim_in_pixel();
    labels.push(Label::centred(ax + aw as i32 / 2, 14, title, 1));
    y_grid(&mut chart, (x0, x1), ymax / 1.1, &mut labels)?;
    let bar = RGBColor(0, 114, 178);
    for (k, &f) in fractions.iter().enumerate() {
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(edges[k], 0.0), (edges[k + 1], f)],
                bar.filled(),
            )))
            .map_err(draw_err)?;
    }
    let xt = ticks(x1 - x0);
    for &t in &xt {
        let v = x0 + t;
        let (px, py) = chart.backend_coord(&(v, 0.0));
        let mut text = tick_label(v, &xt);
        if last_open && (v - x1).abs() < 1e-9 {
            text.push('+');
        }
        labels.push(Label::centred(px, py + 8, text, 1));
    }
    chart
        .draw_series(std::iter::once(PathElement::new(
            vec![(x0, ymax), (x0, 0.0), (x1, 0.0)],
            BLACK.stroke_width(1),
        )))
        .map_err(draw_err)?;
    let (px, py) = chart.backend_coord(&(x0, ymax));
    labels.push(Label::new(px - 40, py - 16, "% of frames", 1));
    Ok(labels)
}

/// The paper's Figure 3 for a dataset: ground-truth gravity directions in the camera frame as
/// a density on an equal-area disc of the sphere (centre: upright camera; rings every 30° of
/// tilt; rim: upside down), beside histograms of the tilt and of the IMU prior error.
/// `gravity` are camera-frame gravity vectors, `prior_err_deg` one error per frame.
pub fn gravity_distribution_chart(
    gravity: &[[f64; 3]],
    prior_err_deg: &[f64],
) -> Result<image::RgbImage, FigureError> {
    let (w, h) = (1280u32, 470u32);
    let tilts: Vec<f64> = gravity
        .iter()
        .filter_map(|g| {
            let n = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
            (n.is_finite() && n > 0.0).then(|| (g[1] / n).clamp(-1.0, 1.0).acos().to_degrees())
        })
        .collect();
    canvas(w, h, |root| {
        let (disc_area, rest) = root.split_horizontally(460);
        let (tilt_area, err_area) = rest.split_horizontally(410);
        let mut labels = vec![Label::centred(
            230,
            14,
            format!("Gravity directions ({} frames)", gravity.len()),
            1,
        )];
        // Density of the disc in square cells.
        const CELLS: usize = 48;
        let (cx, cy, r) = (230i32, 240i32, 180i32);
        let mut counts = vec![0u32; CELLS * CELLS];
        for p in gravity.iter().filter_map(|g| equal_area_disc(*g)) {
            let i = (((p.0 + 1.0) * 0.5 * CELLS as f64) as usize).min(CELLS - 1);
            let j = (((1.0 - p.1) * 0.5 * CELLS as f64) as usize).min(CELLS - 1);
            counts[j * CELLS + i] += 1;
        }
        let max = counts.iter().copied().max().unwrap_or(0).max(1) as f64;
        let cell = 2.0 * r as f64 / CELLS as f64;
        for j in 0..CELLS {
            for i in 0..CELLS {
                // Cells whose centre lies on the disc.
                let u = (i as f64 + 0.5) / CELLS as f64 * 2.0 - 1.0;
                let v = 1.0 - (j as f64 + 0.5) / CELLS as f64 * 2.0;
                if u * u + v * v > 1.0 {
                    continue;
                }
                let c = counts[j * CELLS + i];
                let colour = if c == 0 {
                    RGBColor(240, 240, 245)
                } else {
                    viridis((c as f64 / max).sqrt())
                };
                let x0 = cx - r + (i as f64 * cell).round() as i32;
                let y0 = cy - r + (j as f64 * cell).round() as i32;
                let x1 = cx - r + ((i + 1) as f64 * cell).round() as i32;
                let y1 = cy - r + ((j + 1) as f64 * cell).round() as i32;
                disc_area
                    .draw(&Rectangle::new([(x0, y0), (x1, y1)], colour.filled()))
                    .map_err(draw_err)?;
            }
        }
        // Tilt rings.
        for tilt in [30.0f64, 60.0, 90.0, 120.0, 150.0, 180.0] {
            let rr = (r as f64 * (0.5 * tilt.to_radians()).sin()).round() as i32;
            disc_area
                .draw(&Circle::new(
                    (cx, cy),
                    rr,
                    RGBColor(120, 120, 120).stroke_width(1),
                ))
                .map_err(draw_err)?;
            // Labels along the upper-right diagonal, where rings are farthest apart.
            let d = (rr as f64 * std::f64::consts::FRAC_1_SQRT_2).round() as i32;
            labels.push(Label::new(cx + d + 2, cy - d - 9, format!("{tilt:.0}"), 1));
        }
        labels.push(Label::centred(
            cx,
            cy + r + 14,
            "+X right, +Z (forward) up",
            1,
        ));
        labels.push(Label::centred(
            cx,
            cy + r + 28,
            "centre: upright; rings: tilt (deg), equal area",
            1,
        ));
        labels.push(Label::centred(cx, 32, "density, sqrt scale", 1));
        let edges_tilt: Vec<f64> = (0..=18).map(|k| 10.0 * k as f64).collect();
        labels.extend(histogram_panel(
            &tilt_area,
            &tilts,
            &edges_tilt,
            "Tilt (deg)",
            false,
        )?);
        let edges_err: Vec<f64> = (0..=18).map(|k| 5.0 * k as f64).collect();
        labels.extend(histogram_panel(
            &err_area,
            prior_err_deg,
            &edges_err,
            "IMU prior error (deg)",
            true,
        )?);
        Ok(labels)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_is_drawn_without_any_font_installed() {
        let mut img = image::RgbImage::from_pixel(40, 12, image::Rgb([255, 255, 255]));
        draw_text(&mut img, 2, 2, "A1", 1, [0, 0, 0]);
        let dark = img.pixels().filter(|p| p.0[0] == 0).count();
        assert!(dark > 10, "{dark}");
        // Off-canvas and non-ASCII text: no panic.
        draw_text(&mut img, -100, 500, "é", 3, [0, 0, 0]);
        assert_eq!(text_width("abc", 2), 48);
    }

    #[test]
    fn ticks_are_round() {
        let t = ticks(1.0);
        assert_eq!(t.len(), 6);
        assert!((t[3] - 0.6).abs() < 1e-12 && (t[5] - 1.0).abs() < 1e-12);
        assert_eq!(tick_label(t[3], &t), "0.6");
        assert_eq!(tick_label(1.0, &t), "1.0");
        assert_eq!(tick_label(20.0, &[0.0, 10.0]), "20");
        assert_eq!(tick_label(0.5, &[0.0, 0.25]), "0.50");
        assert_eq!(ticks(47.0), [0.0, 10.0, 20.0, 30.0, 40.0]);
    }

    #[test]
    fn equal_area_disc_maps_tilt_to_radius() {
        let (x, y) = equal_area_disc([0.0, 1.0, 0.0]).unwrap();
        assert!(x.abs() < 1e-12 && y.abs() < 1e-12);
        let (x, y) = equal_area_disc([1.0, 0.0, 0.0]).unwrap();
        assert!((x - (45f64.to_radians()).sin()).abs() < 1e-12 && y.abs() < 1e-12);
        let (x, y) = equal_area_disc([0.0, -2.0, 0.0]).unwrap();
        assert!(((x * x + y * y).sqrt() - 1.0).abs() < 1e-12);
        let (_, y) = equal_area_disc([0.0, 0.0, 3.0]).unwrap();
        assert!(y > 0.7);
        assert_eq!(equal_area_disc([f64::NAN, 0.0, 1.0]), None);
        assert_eq!(equal_area_disc([0.0; 3]), None);
    }

    #[test]
    fn gravity_figure_has_density_where_the_frames_are() {
        // All frames upright: the centre cell is the brightest; the rim stays empty.
        let g = vec![[0.01, 1.0, 0.0]; 50];
        let img = gravity_distribution_chart(&g, &[3.0; 50]).unwrap();
        assert_eq!(img.dimensions(), (1280, 470));
        let centre = img.get_pixel(233, 243).0;
        assert_eq!(centre, [253, 231, 37], "brightest colour at the centre");
        let rim = img.get_pixel(230 + 175, 240).0;
        assert_eq!(rim, [240, 240, 245], "no frame upside down");
        // Empty input and NaN vectors draw too.
        gravity_distribution_chart(&[], &[]).unwrap();
        gravity_distribution_chart(&[[f64::NAN; 3]], &[f64::NAN]).unwrap();
        assert!(encode_png(&img).unwrap().starts_with(b"\x89PNG"));
    }
}
