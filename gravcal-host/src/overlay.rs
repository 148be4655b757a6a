//! Gravity arrows drawn on a frame, like the paper's Figure 1: prior (blue), output (green),
//! ground truth (red).
//!
//! A gravity direction `g` (output camera frame) is drawn from the image centre along its
//! projection onto the image plane: CV-frame `(x, y) = (g_x, −g_z)`, with a length
//! proportional to that projection's norm (a gravity along the optical axis is a dot).
use std::path::Path;

use imageproc::drawing::{draw_filled_circle_mut, draw_line_segment_mut};

/// Prior colour.
pub const BLUE: [u8; 3] = [40, 90, 255];
/// Output colour.
pub const GREEN: [u8; 3] = [30, 220, 60];
/// Ground-truth colour.
pub const RED: [u8; 3] = [240, 40, 40];

/// Draws one gravity arrow (3 px wide, with a head).
pub fn draw_gravity(img: &mut image::RgbImage, g: &[f64; 3], colour: [u8; 3]) {
    let (w, h) = (img.width() as f32, img.height() as f32);
    let (cx, cy) = (w / 2.0, h / 2.0);
    let len = 0.42 * w.min(h);
    let (dx, dy) = (g[0] as f32, -g[2] as f32);
    let (ex, ey) = (cx + dx * len, cy + dy * len);
    let c = image::Rgb(colour);
    for o in [-1.0f32, 0.0, 1.0] {
        draw_line_segment_mut(img, (cx + o, cy), (ex + o, ey), c);
        draw_line_segment_mut(img, (cx, cy + o), (ex, ey + o), c);
    }
    let n = (dx * dx + dy * dy).sqrt();
    if n > 1e-3 {
        let (ux, uy) = (dx / n, dy / n);
        let head = 0.08 * w.min(h);
        for s in [-1.0f32, 1.0] {
            let (hx, hy) = (
                ex - head * (ux * 0.87 - s * uy * 0.5),
                ey - head * (uy * 0.87 + s * ux * 0.5),
            );
            for o in [-1.0f32, 0.0, 1.0] {
                draw_line_segment_mut(img, (ex + o, ey), (hx + o, hy), c);
            }
        }
    }
    draw_filled_circle_mut(img, (cx as i32, cy as i32), 4, c);
}

/// Writes `frame` with the arrows as PNG, atomically.
pub fn write_overlay(
    path: &Path,
    frame: &image::RgbImage,
    prior: &[f64; 3],
    output: &[f64; 3],
    gt: Option<&[f64; 3]>,
) -> std::io::Result<()> {
    let mut img = frame.clone();
    if let Some(g) = gt {
        draw_gravity(&mut img, g, RED);
    }
    draw_gravity(&mut img, prior, BLUE);
    draw_gravity(&mut img, output, GREEN);
    crate::atomic::write_atomic(path, |w| {
        img.write_to(w, image::ImageFormat::Png)
            .map_err(std::io::Error::other)
    })
}
