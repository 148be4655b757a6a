//! Rendering a camera frame from a panorama: what a real camera at a known orientation would
//! have recorded, so the gravity label of the frame is exact.
//!
//! Per output pixel, `supersample²` jittered sub-pixel rays (antialiasing) are unprojected
//! through the camera model, including its lens distortion (so that undistortion is exercised
//! downstream), rotated into the world at `blur_steps` instants across the exposure (motion
//! blur from the angular velocity) and looked up in the panorama. The linear radiance is then
//! exposed (a factor that maps the panorama's median luminance to mid-grey, times a random EV),
//! passed through a camera response curve (a filmic shoulder, then the sRGB curve), given
//! shot and read noise, and quantised to 8 bits; JPEG compression happens when the frame is
//! written ([`write_jpeg`]).
use std::path::Path;

use gravcal_nostd::nalgebra::{UnitQuaternion, Vector3};
use gravcal_nostd::sim::SimRng;

use crate::backbone::camera::Camera;
use crate::panorama::{Panorama, linear_to_srgb};

/// How a frame is rendered.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderSettings {
    /// Sub-pixel rays per axis (2 → 4 rays per pixel).
    pub supersample: u32,
    /// Instants sampled across the exposure for motion blur (1 = none).
    pub blur_steps: u32,
    /// Exposure time, s.
    pub exposure_s: f64,
    /// Exposure relative to "median luminance → 0.18", as a factor (1 = nominal).
    pub exposure_gain: f32,
    /// Shot-noise gain: variance of a value `v` ∈ [0, 1] is `shot_gain·v + read_noise²`.
    pub shot_gain: f32,
    /// Read noise, standard deviation in [0, 1] units.
    pub read_noise: f32,
    /// Per-channel gain on the linear radiance before tone mapping (white balance / colour
    /// cast; `[1, 1, 1]` renders the panorama's colours).
    pub colour_gain: [f32; 3],
}

impl Default for RenderSettings {
    fn default() -> Self {
        Self {
            supersample: 2,
            blur_steps: 4,
            exposure_s: 1.0 / 120.0,
            exposure_gain: 1.0,
            shot_gain: 2e-4,
            read_noise: 2e-3,
            colour_gain: [1.0; 3],
        }
    }
}

/// Rays of each sub-pixel in the CV camera frame, computed once per camera.
#[derive(Clone, Debug)]
pub struct RayTable {
    camera: Camera,
    supersample: u32,
    /// `width × height × supersample²` unit rays (`None` where the lens model does not invert).
    rays: Vec<Option<Vector3<f64>>>,
}

impl RayTable {
    /// Precomputes the rays of `camera` with `supersample²` stratified, jittered sub-pixels.
    pub fn new(camera: &Camera, supersample: u32, rng: &mut SimRng) -> Self {
        let s = supersample.max(1);
        let mut rays = Vec::with_capacity(camera.width * camera.height * (s * s) as usize);
        for v in 0..camera.height {
            for u in 0..camera.width {
                for j in 0..s {
                    for i in 0..s {
                        let du = (i as f64 + rng.uniform()) / s as f64 - 0.5;
                        let dv = (j as f64 + rng.uniform()) / s as f64 - 0.5;
                        let ray = camera
                            .unproject(u as f64 + du, v as f64 + dv)
                            .ok()
                            .and_then(|r| Vector3::from(r).try_normalize(1e-12));
                        rays.push(ray);
                    }
                }
            }
        }
        Self {
            camera: *camera,
            supersample: s,
            rays,
        }
    }
}

/// Renders one 8-bit RGB frame.
///
/// `r_world_cam` is the camera orientation (CV camera → Z-up world) at the middle of the
/// exposure; `omega_cam_rad_s` its angular velocity in the camera frame.
pub fn render(
    pano: &Panorama,
    table: &RayTable,
    r_world_cam: &UnitQuaternion<f64>,
    omega_cam_rad_s: &Vector3<f64>,
    settings: &RenderSettings,
    rng: &mut SimRng,
) -> image::RgbImage {
    let cam = &table.camera;
    let steps = settings.blur_steps.max(1);
    let orientations: Vec<UnitQuaternion<f64>> = (0..steps)
        .map(|k| {
            let dt = if steps == 1 {
                0.0
            } else {
                (k as f64 / (steps - 1) as f64 - 0.5) * settings.exposure_s
            };
            r_world_cam * UnitQuaternion::from_scaled_axis(omega_cam_rad_s * dt)
        })
        .collect();
    let exposure = 0.18 / pano.median_luminance().max(1e-6) * settings.exposure_gain;
    let per_pixel = (table.supersample * table.supersample) as usize;
    let mut img = image::RgbImage::new(cam.width as u32, cam.height as u32);
    for (idx, px) in img.pixels_mut().enumerate() {
        let mut acc = [0f32; 3];
        let mut n = 0u32;
        for ray in table.rays[idx * per_pixel..(idx + 1) * per_pixel]
            .iter()
            .flatten()
        {
            for q in &orientations {
                let c = pano.sample(&(q * ray));
                for k in 0..3 {
                    acc[k] += c[k];
                }
                n += 1;
            }
        }
        let inv = if n > 0 { 1.0 / n as f32 } else { 0.0 };
        let mut k = 0;
        px.0 = acc.map(|c| {
            let x = c * inv * exposure * settings.colour_gain[k];
            k += 1;
            // Filmic shoulder (keeps highlights from clipping hard), then the sRGB curve.
            let toned = linear_to_srgb((x * (1.0 + x / 16.0)) / (1.0 + x));
            let sigma = (settings.shot_gain * toned.max(0.0)
                + settings.read_noise * settings.read_noise)
                .sqrt();
            let noisy = toned + sigma * rng.gaussian() as f32;
            (noisy.clamp(0.0, 1.0) * 255.0).round() as u8
        });
    }
    img
}

/// Writes a frame as JPEG of the given quality (1-100), atomically.
pub fn write_jpeg(path: &Path, img: &image::RgbImage, quality: u8) -> std::io::Result<()> {
    crate::atomic::write_atomic(path, |w| {
        let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(w, quality.clamp(1, 100));
        img.write_with_encoder(enc).map_err(std::io::Error::other)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backbone::camera::Distortion;

    /// Sky above the horizon, ground below: a level camera sees the horizon on its middle row,
    /// and a camera rolled by 90° sees it on its middle column.
    #[test]
    fn horizon_lands_where_the_orientation_says() {
        let (w, h) = (512usize, 256usize);
        let rgb = (0..w * h)
            .map(|i| {
                if (i / w) < h / 2 {
                    [1.0f32; 3]
                } else {
                    [0.02f32; 3]
                }
            })
            .collect();
        let pano = Panorama {
            name: "t".into(),
            width: w,
            height: h,
            rgb,
            hdr: true,
        };
        let cam = Camera::new(
            64,
            48,
            40.0,
            40.0,
            31.5,
            23.5,
            Distortion::RadTan {
                k1: -0.2,
                k2: 0.05,
                p1: 0.0,
                p2: 0.0,
                k3: 0.0,
            },
        )
        .unwrap();
        let mut rng = SimRng::new(1, 1);
        let table = RayTable::new(&cam, 2, &mut rng);
        // Level, looking along world +Y: CV x = world x, CV y = world −z, CV z = world y.
        let m = gravcal_nostd::nalgebra::Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0);
        let level = UnitQuaternion::from_matrix(&m);
        let s = RenderSettings {
            blur_steps: 1,
            read_noise: 0.0,
            shot_gain: 0.0,
            ..Default::default()
        };
        let img = render(&pano, &table, &level, &Vector3::zeros(), &s, &mut rng);
        assert!(
            img.get_pixel(32, 5).0[0] > img.get_pixel(32, 42).0[0] + 50,
            "sky on top"
        );
        // Rolled 90° about the optical axis: sky on one side.
        let rolled = level
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
        let img = render(&pano, &table, &rolled, &Vector3::zeros(), &s, &mut rng);
        let (l, r) = (
            img.get_pixel(5, 24).0[0] as i32,
            img.get_pixel(58, 24).0[0] as i32,
        );
        assert!(
            (l - r).abs() > 50,
            "rolled horizon should be vertical: {l} vs {r}"
        );
    }
}
