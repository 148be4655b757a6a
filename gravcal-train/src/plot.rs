//! Training curves as a PNG, drawn with plotters' bitmap backend and no text (text would need
//! system fonts): the numbers are in `train_log.csv`.
//!
//! Left panel: training loss (blue) and validation loss (red). Right panel: validation mean
//! error of fused (black), IMU-only (green), image-only (magenta) and the prior (grey, flat).
//! Each panel's y axis runs from 0 to its largest value, with a light grid line every 10% of it;
//! x runs over the epochs.

use crate::error::TrainError;
use crate::train::EpochLog;
use plotters::prelude::*;

const W: u32 = 1000;
const H: u32 = 400;

fn panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    series: &[(Vec<f64>, RGBColor)],
) -> Result<(), String> {
    let (w, h) = area.dim_in_pixel();
    let (x0, y0, x1, y1) = (20i32, 20i32, w as i32 - 20, h as i32 - 20);
    let ymax = series
        .iter()
        .flat_map(|(v, _)| v.iter().copied())
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max)
        .max(1e-9);
    let n = series.iter().map(|(v, _)| v.len()).max().unwrap_or(0);
    let grid = RGBColor(225, 225, 225);
    for k in 0..=10 {
        let y = y1 - (y1 - y0) * k / 10;
        area.draw(&PathElement::new(vec![(x0, y), (x1, y)], grid))
            .map_err(|e| e.to_string())?;
    }
    area.draw(&PathElement::new(vec![(x0, y0), (x0, y1), (x1, y1)], BLACK))
        .map_err(|e| e.to_string())?;
    let px = |i: usize| x0 + ((x1 - x0) as f64 * i as f64 / (n.max(2) - 1) as f64) as i32;
    let py = |v: f64| y1 - ((y1 - y0) as f64 * (v / ymax).clamp(0.0, 1.0)) as i32;
    for (v, color) in series {
        let pts: Vec<(i32, i32)> = v
            .iter()
            .enumerate()
            .filter(|(_, v)| v.is_finite())
            .map(|(i, &v)| (px(i), py(v)))
            .collect();
        area.draw(&PathElement::new(pts.clone(), color.stroke_width(2)))
            .map_err(|e| e.to_string())?;
        for p in pts {
            area.draw(&Circle::new(p, 3, color.filled()))
                .map_err(|e| e.to_string())?;
        }
    }
    Ok(())
}

/// The curves of `history` as PNG bytes; `prior_mean` is the prior's validation mean error.
pub fn curves_png(history: &[EpochLog], prior_mean: f64) -> Result<Vec<u8>, TrainError> {
    let mut buf = vec![255u8; (W * H * 3) as usize];
    let col = |f: fn(&EpochLog) -> f64| history.iter().map(f).collect::<Vec<f64>>();
    {
        let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
        let (left, right) = root.split_horizontally(W / 2);
        let draw = || -> Result<(), String> {
            panel(
                &left,
                &[(col(|h| h.train_loss), BLUE), (col(|h| h.val_loss), RED)],
            )?;
            panel(
                &right,
                &[
                    (vec![prior_mean; history.len()], RGBColor(150, 150, 150)),
                    (col(|h| h.val_imu_only_deg), GREEN),
                    (col(|h| h.val_image_only_deg), MAGENTA),
                    (col(|h| h.val_fused_deg), BLACK),
                ],
            )?;
            root.present().map_err(|e| e.to_string())
        };
        draw().map_err(|e| TrainError::Config(format!("plot: {e}")))?;
    }
    let img = image::RgbImage::from_raw(W, H, buf)
        .ok_or_else(|| TrainError::Config("plot buffer size".into()))?;
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)
        .map_err(|e| TrainError::Config(format!("png: {e}")))?;
    Ok(out.into_inner())
}
