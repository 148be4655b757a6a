//! Equirectangular 360° panoramas: loading and sampling in linear light.
//!
//! Convention (that of `../shared/data/README.md`): longitude across the width, latitude down
//! the height, the top row is the zenith, the middle row the horizon, captured level. In the
//! Z-up world frame a direction `d` maps to longitude `atan2(d.y, d.x)` (column 0 at −π,
//! increasing to the right) and colatitude `acos(d.z)` (row 0 at the zenith).
//!
//! Formats: Radiance `.hdr` (linear), and 8-bit `.jpg` / `.png` 360° photos, which are sRGB and
//! converted to linear light on load so that every panorama is sampled the same way. OpenEXR is
//! not read yet (the registry panoramas use DWAB compression, which needs a decoder that
//! supports it).
use std::path::{Path, PathBuf};

use gravcal_nostd::nalgebra::Vector3;

/// Why a panorama could not be used.
#[derive(Debug, thiserror::Error)]
pub enum PanoramaError {
    /// The file could not be decoded.
    #[error("{path}: cannot decode image: {message}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// Decoder message.
        message: String,
    },
    /// Not 2:1, or too small.
    #[error(
        "{path}: {width}×{height} is not a 2:1 (±3 %) equirectangular panorama of at least 64×32"
    )]
    Shape {
        /// The file.
        path: PathBuf,
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
    /// Pixels that are NaN, infinite or negative.
    #[error("{path}: {count} pixels are not finite non-negative radiance")]
    BadPixels {
        /// The file.
        path: PathBuf,
        /// How many.
        count: usize,
    },
    /// An unsupported extension.
    #[error("{path}: unsupported panorama format (expected .hdr, .jpg, .jpeg or .png)")]
    Format {
        /// The file.
        path: PathBuf,
    },
}

/// A panorama in linear RGB.
#[derive(Clone, Debug)]
pub struct Panorama {
    /// Scene name (file stem), used to split by scene.
    pub name: String,
    /// Width in pixels (2 × height).
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Row-major linear RGB.
    pub rgb: Vec<[f32; 3]>,
    /// Whether the source was HDR (else sRGB 8-bit, already tone-mapped by its camera).
    pub hdr: bool,
}

/// sRGB transfer function, decoded to linear light.
pub fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Linear light to the sRGB transfer function.
pub fn linear_to_srgb(c: f32) -> f32 {
    if c <= 0.003_130_8 {
        c * 12.92
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

impl Panorama {
    /// Loads a panorama file.
    pub fn load(path: &Path) -> Result<Self, PanoramaError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        let hdr = match ext.as_deref() {
            Some("hdr") => true,
            Some("jpg" | "jpeg" | "png") => false,
            _ => {
                return Err(PanoramaError::Format {
                    path: path.to_path_buf(),
                });
            }
        };
        let img = image::ImageReader::open(path)
            .map_err(|e| PanoramaError::Decode {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?
            .with_guessed_format()
            .map_err(|e| PanoramaError::Decode {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?
            .decode()
            .map_err(|e| PanoramaError::Decode {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?;
        let (w, h) = (img.width(), img.height());
        // 2:1 within 3 % (some 360° photos are a row or a few short of it).
        if (w as f64 / h.max(1) as f64 - 2.0).abs() > 0.06 || h < 32 {
            return Err(PanoramaError::Shape {
                path: path.to_path_buf(),
                width: w,
                height: h,
            });
        }
        let rgb: Vec<[f32; 3]> = if hdr {
            img.into_rgb32f().pixels().map(|p| p.0).collect()
        } else {
            img.into_rgb8()
                .pixels()
                .map(|p| p.0.map(|c| srgb_to_linear(c as f32 / 255.0)))
                .collect()
        };
        let bad = rgb
            .iter()
            .filter(|p| p.iter().any(|c| !c.is_finite() || *c < 0.0))
            .count();
        if bad > 0 {
            return Err(PanoramaError::BadPixels {
                path: path.to_path_buf(),
                count: bad,
            });
        }
        Ok(Self {
            name: path
                .file_stem()
                .map_or_else(String::new, |s| s.to_string_lossy().into_owned()),
            width: w as usize,
            height: h as usize,
            rgb,
            hdr,
        })
    }

    /// Bilinear radiance in world direction `d` (unit, Z up); wraps in longitude.
    pub fn sample(&self, d: &Vector3<f64>) -> [f32; 3] {
        let lon = d.y.atan2(d.x);
        let colat = d.z.clamp(-1.0, 1.0).acos();
        let u = (lon / std::f64::consts::TAU + 0.5) * self.width as f64 - 0.5;
        let v = (colat / std::f64::consts::PI) * self.height as f64 - 0.5;
        let (u0, v0) = (u.floor(), v.floor());
        let (fu, fv) = ((u - u0) as f32, (v - v0) as f32);
        let w = self.width as i64;
        let h = self.height as i64;
        let px = |x: i64, y: i64| {
            let x = x.rem_euclid(w) as usize;
            let y = y.clamp(0, h - 1) as usize;
            self.rgb[y * self.width + x]
        };
        let (x0, y0) = (u0 as i64, v0 as i64);
        let (a, b, c, e) = (
            px(x0, y0),
            px(x0 + 1, y0),
            px(x0, y0 + 1),
            px(x0 + 1, y0 + 1),
        );
        let mut out = [0f32; 3];
        for k in 0..3 {
            let top = a[k] + (b[k] - a[k]) * fu;
            let bot = c[k] + (e[k] - c[k]) * fu;
            out[k] = top + (bot - top) * fv;
        }
        out
    }

    /// Median luminance (Rec. 709 weights), for choosing an exposure.
    pub fn median_luminance(&self) -> f32 {
        let mut l: Vec<f32> = self
            .rgb
            .iter()
            .step_by(7)
            .map(|p| 0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2])
            .collect();
        l.sort_by(f32::total_cmp);
        l.get(l.len() / 2).copied().unwrap_or(0.0)
    }
}

/// All panorama files in `dir` (not recursive), sorted.
pub fn list_panoramas(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                matches!(
                    e.to_ascii_lowercase().as_str(),
                    "hdr" | "jpg" | "jpeg" | "png"
                )
            })
        })
        .collect();
    v.sort();
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn synthetic(width: usize) -> Panorama {
        // Sky bright above the horizon, ground dark below: the zenith row is row 0.
        let height = width / 2;
        let rgb = (0..width * height)
            .map(|i| {
                if (i / width) < height / 2 {
                    [2.0, 2.0, 2.0]
                } else {
                    [0.1, 0.1, 0.1]
                }
            })
            .collect();
        Panorama {
            name: "t".into(),
            width,
            height,
            rgb,
            hdr: true,
        }
    }

    #[test]
    fn zenith_is_the_top_row_and_nadir_the_bottom() {
        let p = synthetic(256);
        assert_eq!(p.sample(&Vector3::new(0.0, 0.0, 1.0)), [2.0; 3]);
        assert_eq!(p.sample(&Vector3::new(0.0, 0.0, -1.0)), [0.1; 3]);
        let up30 = Vector3::new(0.8f64, 0.0, 0.5).normalize();
        assert_eq!(p.sample(&up30)[0], 2.0);
        let down30 = Vector3::new(0.0, -0.8f64, -0.5).normalize();
        assert_eq!(p.sample(&down30)[0], 0.1);
    }

    #[test]
    fn srgb_round_trips() {
        for c in [0.0f32, 0.01, 0.2, 0.5, 1.0] {
            assert!((linear_to_srgb(srgb_to_linear(c)) - c).abs() < 1e-5);
        }
    }

    #[test]
    fn shared_panoramas_load_when_present() {
        let Some(dir) = std::env::var_os("GRAVCAL_SHARED").map(PathBuf::from) else {
            eprintln!("SKIPPED: GRAVCAL_SHARED not set");
            return;
        };
        let hdr = dir.join("data/panoramas/venice_sunset_1k.hdr");
        let p = Panorama::load(&hdr).unwrap();
        assert_eq!((p.width, p.height), (1024, 512));
        // Level capture: the sky (upper half) is brighter than the ground on average.
        let mean = |rows: std::ops::Range<usize>| {
            let v: Vec<f32> = rows
                .flat_map(|y| (0..p.width).map(move |x| (x, y)))
                .map(|(x, y)| p.rgb[y * p.width + x][1])
                .collect();
            v.iter().sum::<f32>() / v.len() as f32
        };
        assert!(mean(0..200) > mean(312..512));
        let bad = tempfile::NamedTempFile::with_suffix(".hdr").unwrap();
        assert!(matches!(
            Panorama::load(bad.path()),
            Err(PanoramaError::Decode { .. })
        ));
    }
}
