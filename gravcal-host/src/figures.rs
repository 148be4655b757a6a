//! PNG figures of an evaluation: mean error per tilt bin per method (the paper's Figure 4)
//! and the gate τ against the IMU prior error.
//!
//! Shapes are drawn with plotters' bitmap backend. Text is not drawn by plotters (its font
//! path needs TrueType fonts from the system); it comes from the public-domain 8×8 bitmap
//! glyphs of `font8x8` (ASCII), so figures render identically on any machine with no font
//! installed.
use plotters::coord::Shift;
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
const PALETTE: [[u8; 3]; 7] = [
    [150, 150, 150],
    [230, 159, 0],
    [86, 180, 233],
    [0, 158, 115],
    [204, 121, 167],
    [213, 94, 0],
    [0, 114, 178],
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
        let grid = RGBColor(225, 225, 225);
        let yt = ticks(ymax / 1.1);
        for &t in &yt {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(0.0, t), (6.0, t)],
                    grid.stroke_width(1),
                )))
                .map_err(draw_err)?;
            let (px, py) = chart.backend_coord(&(0.0, t));
            labels.push(Label::right(px - 6, py - 4, tick_label(t, &yt), 1));
        }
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
        let grid = RGBColor(225, 225, 225);
        let yt = ticks(1.0);
        for &t in &yt {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(0.0, t), (xmax, t)],
                    grid.stroke_width(1),
                )))
                .map_err(draw_err)?;
            let (px, py) = chart.backend_coord(&(0.0, t));
            labels.push(Label::right(px - 6, py - 4, tick_label(t, &yt), 1));
        }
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
}
