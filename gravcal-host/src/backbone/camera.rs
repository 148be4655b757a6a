//! Camera models: pinhole, radial-tangential (OpenCV / Brown-Conrady `k1, k2, p1, p2, k3`, as
//! in EuRoC) and equidistant fisheye (Kannala-Brandt `k1..k4`, as in TUM-VI).
//!
//! Frame: the optical camera frame, X right, Y down, Z forward (OpenCV, Kalibr). Pixel
//! coordinates put the centre of the top-left pixel at (0, 0); `u` grows right, `v` down.
//! (Gravity vectors use the project's "EuRoC" output frame; see DESIGN.md. The remap only
//! ever maps rays to pixels of the same camera orientation, so that choice does not
//! matter here.)

use std::path::Path;

/// Lens distortion.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "model", rename_all = "kebab-case")]
pub enum Distortion {
    /// A perfect pinhole.
    None,
    /// OpenCV's `k1, k2, p1, p2, k3` (Kalibr `radial-tangential`, EuRoC).
    RadTan {
        k1: f64,
        k2: f64,
        p1: f64,
        p2: f64,
        k3: f64,
    },
    /// Kannala-Brandt / OpenCV fisheye `k1..k4` (Kalibr `equidistant`, TUM-VI):
    /// `θd = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)`, radius in the normalized plane `θd`.
    Equidistant { k1: f64, k2: f64, k3: f64, k4: f64 },
}

/// A camera: image size, pinhole intrinsics and distortion.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Camera {
    pub width: usize,
    pub height: usize,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub distortion: Distortion,
}

/// Why a camera description is not usable.
/// Largest accepted image side, pixels (far above any camera sensor; a `sensor.yaml`
/// `resolution` of 1e300 would otherwise saturate to `usize::MAX`).
pub const MAX_IMAGE_SIDE: usize = 65_536;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    #[error("camera parameter `{0}` is not finite")]
    NonFinite(&'static str),
    #[error("focal lengths must be positive, got fx = {fx}, fy = {fy}")]
    Focal { fx: f64, fy: f64 },
    #[error("image size {width}×{height} is empty")]
    EmptySize { width: usize, height: usize },
    #[error("image size {width}×{height} is beyond {MAX_IMAGE_SIDE} pixels a side")]
    HugeSize { width: usize, height: usize },
    #[error("camera file: missing key `{0}`")]
    MissingKey(&'static str),
    #[error("camera file, key `{key}`: {message}")]
    Value { key: &'static str, message: String },
    #[error("unsupported camera model `{0}` (supported: pinhole)")]
    Model(String),
    #[error("unsupported distortion model `{0}` (supported: none, radial-tangential, equidistant)")]
    DistortionModel(String),
    #[error("intrinsics matrix: {0}")]
    Matrix(String),
    #[error("cannot read {path}: {message}")]
    Io { path: String, message: String },
    #[error("cannot unproject pixel ({u}, {v}): the distortion does not invert there")]
    Unproject { u: f64, v: f64 },
    #[error("principal point ({cx}, {cy}) is far outside the {width}×{height} image")]
    PrincipalPoint {
        cx: f64,
        cy: f64,
        width: usize,
        height: usize,
    },
    /// What was wrong with the camera read from a file, and which file.
    #[error("{path}: {source}")]
    InFile {
        path: String,
        source: Box<CameraError>,
    },
}

impl CameraError {
    fn in_file(self, path: &Path) -> Self {
        match self {
            e @ (CameraError::Io { .. } | CameraError::InFile { .. }) => e,
            e => CameraError::InFile {
                path: path.display().to_string(),
                source: Box::new(e),
            },
        }
    }
}

impl Camera {
    /// A checked camera.
    pub fn new(
        width: usize,
        height: usize,
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
        distortion: Distortion,
    ) -> Result<Self, CameraError> {
        let c = Camera {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
            distortion,
        };
        c.validate()?;
        Ok(c)
    }

    /// A distortion-free camera for a plain photo: principal point at the centre and a
    /// nominal focal length. With a pinhole target on the same axis the remap is then a
    /// plain crop-and-resize, whatever the focal length.
    pub fn for_photo(width: usize, height: usize) -> Result<Self, CameraError> {
        Self::centred_pinhole(width, height, width.max(height) as f64)
    }

    /// A distortion-free camera with square pixels of focal length `f` (pixels) and the
    /// principal point at the image centre.
    pub fn centred_pinhole(width: usize, height: usize, f: f64) -> Result<Self, CameraError> {
        Self::new(
            width,
            height,
            f,
            f,
            (width as f64 - 1.0) / 2.0,
            (height as f64 - 1.0) / 2.0,
            Distortion::None,
        )
    }

    /// Checks sizes, finiteness and focal signs.
    pub fn validate(&self) -> Result<(), CameraError> {
        if self.width == 0 || self.height == 0 {
            return Err(CameraError::EmptySize {
                width: self.width,
                height: self.height,
            });
        }
        if self.width > MAX_IMAGE_SIDE || self.height > MAX_IMAGE_SIDE {
            return Err(CameraError::HugeSize {
                width: self.width,
                height: self.height,
            });
        }
        for (name, v) in [
            ("fx", self.fx),
            ("fy", self.fy),
            ("cx", self.cx),
            ("cy", self.cy),
        ] {
            if !v.is_finite() {
                return Err(CameraError::NonFinite(name));
            }
        }
        let coeffs: Vec<(&'static str, f64)> = match self.distortion {
            Distortion::None => vec![],
            Distortion::RadTan { k1, k2, p1, p2, k3 } => {
                vec![("k1", k1), ("k2", k2), ("p1", p1), ("p2", p2), ("k3", k3)]
            }
            Distortion::Equidistant { k1, k2, k3, k4 } => {
                vec![("k1", k1), ("k2", k2), ("k3", k3), ("k4", k4)]
            }
        };
        for (name, v) in coeffs {
            if !v.is_finite() {
                return Err(CameraError::NonFinite(name));
            }
        }
        if self.fx <= 0.0 || self.fy <= 0.0 {
            return Err(CameraError::Focal {
                fx: self.fx,
                fy: self.fy,
            });
        }
        // A principal point ten image sizes away from the image is not a camera (found by the
        // `camera` fuzz target: cy = 2.9e80 made every ray (0, 0, 0)).
        let (w, h) = (self.width as f64, self.height as f64);
        if !((-10.0 * w..=11.0 * w).contains(&self.cx) && (-10.0 * h..=11.0 * h).contains(&self.cy))
        {
            return Err(CameraError::PrincipalPoint {
                cx: self.cx,
                cy: self.cy,
                width: self.width,
                height: self.height,
            });
        }
        Ok(())
    }

    /// Projects a ray (any length) to a pixel; `None` when the ray does not reach the
    /// image plane of this model (behind a pinhole camera, or beyond 180° for a fisheye).
    pub fn project(&self, ray: [f64; 3]) -> Option<(f64, f64)> {
        let [x, y, z] = ray;
        let (xd, yd) = match self.distortion {
            Distortion::None | Distortion::RadTan { .. } => {
                if z <= 1e-12 {
                    return None;
                }
                let (xn, yn) = (x / z, y / z);
                distort_radtan(self.distortion, xn, yn)
            }
            Distortion::Equidistant { k1, k2, k3, k4 } => {
                let r = (x * x + y * y).sqrt();
                let theta = r.atan2(z);
                if r < 1e-15 {
                    if z <= 0.0 {
                        return None;
                    }
                    (0.0, 0.0)
                } else {
                    let t2 = theta * theta;
                    let td = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))));
                    (td * x / r, td * y / r)
                }
            }
        };
        Some((self.fx * xd + self.cx, self.fy * yd + self.cy))
    }

    /// The unit ray of a pixel (inverse of [`Camera::project`]), by Newton iterations on the
    /// distortion.
    pub fn unproject(&self, u: f64, v: f64) -> Result<[f64; 3], CameraError> {
        let xd = (u - self.cx) / self.fx;
        let yd = (v - self.cy) / self.fy;
        let fail = CameraError::Unproject { u, v };
        let ray = match self.distortion {
            Distortion::None => [xd, yd, 1.0],
            Distortion::RadTan { .. } => {
                let (mut xn, mut yn) = (xd, yd);
                let mut ok = false;
                for _ in 0..50 {
                    let (fx_, fy_) = distort_radtan(self.distortion, xn, yn);
                    let (ex, ey) = (fx_ - xd, fy_ - yd);
                    if ex.abs() < 1e-13 && ey.abs() < 1e-13 {
                        ok = true;
                        break;
                    }
                    // Numerical Jacobian of the distortion.
                    let h = 1e-7;
                    let (ax, ay) = distort_radtan(self.distortion, xn + h, yn);
                    let (bx, by) = distort_radtan(self.distortion, xn, yn + h);
                    let (j00, j10) = ((ax - fx_) / h, (ay - fy_) / h);
                    let (j01, j11) = ((bx - fx_) / h, (by - fy_) / h);
                    let det = j00 * j11 - j01 * j10;
                    if !det.is_finite() || det.abs() < 1e-12 {
                        return Err(fail);
                    }
                    xn -= (j11 * ex - j01 * ey) / det;
                    yn -= (-j10 * ex + j00 * ey) / det;
                }
                if !ok {
                    let (fx_, fy_) = distort_radtan(self.distortion, xn, yn);
                    if (fx_ - xd).abs() > 1e-9 || (fy_ - yd).abs() > 1e-9 {
                        return Err(fail);
                    }
                }
                // Beyond the radius where a strong barrel folds back, Newton may find a root on
                // the far branch (a ray on the other side of the axis): not the lens's inverse.
                if let Distortion::RadTan { k1, k2, k3, .. } = self.distortion {
                    let slope = |r: f64| {
                        let r2 = r * r;
                        1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3))
                    };
                    if !increasing_up_to(slope, (xn * xn + yn * yn).sqrt()) {
                        return Err(fail);
                    }
                }
                [xn, yn, 1.0]
            }
            Distortion::Equidistant { k1, k2, k3, k4 } => {
                let td = (xd * xd + yd * yd).sqrt();
                if td < 1e-15 {
                    [0.0, 0.0, 1.0]
                } else {
                    let mut theta = td;
                    for _ in 0..50 {
                        let t2 = theta * theta;
                        let f = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - td;
                        let df = 1.0
                            + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)));
                        if df.abs() < 1e-12 {
                            return Err(fail);
                        }
                        let step = f / df;
                        theta -= step;
                        if step.abs() < 1e-14 {
                            break;
                        }
                    }
                    let slope = |t: f64| {
                        let t2 = t * t;
                        1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
                    };
                    if !(0.0..std::f64::consts::PI).contains(&theta)
                        || !increasing_up_to(slope, theta)
                    {
                        return Err(fail);
                    }
                    let s = theta.sin() / td;
                    [xd * s, yd * s, theta.cos()]
                }
            }
        };
        if ray.iter().any(|c| !c.is_finite()) {
            return Err(fail);
        }
        // Scaled by the largest component first, so huge components cannot overflow the norm.
        let m = ray.iter().fold(0.0f64, |m, c| m.max(c.abs()));
        if !(m.is_finite() && m > 0.0) {
            return Err(fail);
        }
        let r = [ray[0] / m, ray[1] / m, ray[2] / m];
        let n = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
        Ok([r[0] / n, r[1] / n, r[2] / n])
    }

    /// Parses an EuRoC / TUM-VI (Kalibr) `sensor.yaml`: `camera_model: pinhole`,
    /// `intrinsics: [fu, fv, cu, cv]`, `distortion_model: radial-tangential | equidistant |
    /// none`, `distortion_coefficients: [...]`, `resolution: [width, height]`.
    pub fn from_sensor_yaml(text: &str) -> Result<Self, CameraError> {
        let model = yaml_scalar(text, "camera_model")?;
        if model != "pinhole" {
            return Err(CameraError::Model(model));
        }
        let intr = yaml_list(text, "intrinsics")?;
        if intr.len() != 4 {
            return Err(CameraError::Value {
                key: "intrinsics",
                message: format!("expected 4 values [fu, fv, cu, cv], got {}", intr.len()),
            });
        }
        let res = yaml_list(text, "resolution")?;
        if res.len() != 2
            || res
                .iter()
                .any(|r| !(1.0..=MAX_IMAGE_SIDE as f64).contains(r) || r.fract() != 0.0)
        {
            return Err(CameraError::Value {
                key: "resolution",
                message: format!(
                    "expected [width, height] as integers in 1..={MAX_IMAGE_SIDE}, got {res:?}"
                ),
            });
        }
        let dist_model = yaml_scalar(text, "distortion_model").unwrap_or_else(|_| "none".into());
        let coeffs = if dist_model == "none" {
            Vec::new()
        } else {
            yaml_list(text, "distortion_coefficients")?
        };
        let count = |n: &[usize]| -> Result<(), CameraError> {
            if n.contains(&coeffs.len()) {
                Ok(())
            } else {
                Err(CameraError::Value {
                    key: "distortion_coefficients",
                    message: format!(
                        "{dist_model} takes {n:?} coefficients, got {}",
                        coeffs.len()
                    ),
                })
            }
        };
        let distortion = match dist_model.as_str() {
            "none" => Distortion::None,
            "radial-tangential" | "radtan" | "plumb_bob" => {
                count(&[4, 5])?;
                Distortion::RadTan {
                    k1: coeffs[0],
                    k2: coeffs[1],
                    p1: coeffs[2],
                    p2: coeffs[3],
                    k3: coeffs.get(4).copied().unwrap_or(0.0),
                }
            }
            "equidistant" | "equi" | "fisheye" | "kannala-brandt" => {
                count(&[4])?;
                Distortion::Equidistant {
                    k1: coeffs[0],
                    k2: coeffs[1],
                    k3: coeffs[2],
                    k4: coeffs[3],
                }
            }
            other => return Err(CameraError::DistortionModel(other.to_string())),
        };
        Camera::new(
            res[0] as usize,
            res[1] as usize,
            intr[0],
            intr[1],
            intr[2],
            intr[3],
            distortion,
        )
    }

    /// Parses a 3×3 intrinsics matrix as comma-separated rows (Stray Scanner's
    /// `camera_matrix.csv`: `fx,0,cx` / `0,fy,cy` / `0,0,1`) for an image of the given size,
    /// without distortion.
    pub fn from_intrinsics_csv(
        text: &str,
        width: usize,
        height: usize,
    ) -> Result<Self, CameraError> {
        let rows: Vec<Vec<f64>> = text
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .map(|l| {
                l.split([',', ' ', '\t'])
                    .filter(|s| !s.is_empty())
                    .map(|s| {
                        s.parse::<f64>()
                            .map_err(|e| CameraError::Matrix(format!("`{s}`: {e}")))
                    })
                    .collect::<Result<Vec<f64>, _>>()
            })
            .collect::<Result<_, _>>()?;
        if rows.len() != 3 || rows.iter().any(|r| r.len() != 3) {
            return Err(CameraError::Matrix(format!(
                "expected 3 rows of 3 values, got rows of {:?}",
                rows.iter().map(Vec::len).collect::<Vec<_>>()
            )));
        }
        if rows.iter().flatten().any(|v| !v.is_finite()) {
            return Err(CameraError::Matrix("non-finite entry".into()));
        }
        let (r0, r1, r2) = (&rows[0], &rows[1], &rows[2]);
        if r0[1].abs() > 1e-9 * r0[0].abs().max(1.0)
            || r1[0] != 0.0
            || r2[0] != 0.0
            || r2[1] != 0.0
            || (r2[2] - 1.0).abs() > 1e-9
        {
            return Err(CameraError::Matrix(
                "expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)".into(),
            ));
        }
        Camera::new(width, height, r0[0], r1[1], r0[2], r1[2], Distortion::None)
    }

    /// Reads [`Camera::from_sensor_yaml`] from a file.
    pub fn from_sensor_yaml_file(path: &Path) -> Result<Self, CameraError> {
        Self::from_sensor_yaml(&read(path)?).map_err(|e| e.in_file(path))
    }

    /// Reads [`Camera::from_intrinsics_csv`] from a file.
    pub fn from_intrinsics_csv_file(
        path: &Path,
        width: usize,
        height: usize,
    ) -> Result<Self, CameraError> {
        Self::from_intrinsics_csv(&read(path)?, width, height).map_err(|e| e.in_file(path))
    }
}

fn read(path: &Path) -> Result<String, CameraError> {
    std::fs::read_to_string(path).map_err(|e| CameraError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

/// Whether a radial distortion whose derivative is `slope` is still increasing everywhere from
/// the axis out to radius `r` (sampled at 32 radii): the pixel lies on the lens's own branch.
fn increasing_up_to(slope: impl Fn(f64) -> f64, r: f64) -> bool {
    (1..=32).all(|i| slope(r * i as f64 / 32.0) > 0.0)
}

fn distort_radtan(d: Distortion, xn: f64, yn: f64) -> (f64, f64) {
    match d {
        Distortion::RadTan { k1, k2, p1, p2, k3 } => {
            let r2 = xn * xn + yn * yn;
            let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
            (
                xn * radial + 2.0 * p1 * xn * yn + p2 * (r2 + 2.0 * xn * xn),
                yn * radial + p1 * (r2 + 2.0 * yn * yn) + 2.0 * p2 * xn * yn,
            )
        }
        _ => (xn, yn),
    }
}

/// The value of a top-level `key: value` line, comments and quotes stripped.
fn yaml_value<'a>(text: &'a str, key: &'static str) -> Option<&'a str> {
    text.lines().find_map(|line| {
        let line = line.split('#').next().unwrap_or("");
        let rest = line.strip_prefix(key)?.trim_start();
        rest.strip_prefix(':').map(str::trim)
    })
}

fn yaml_scalar(text: &str, key: &'static str) -> Result<String, CameraError> {
    let v = yaml_value(text, key).ok_or(CameraError::MissingKey(key))?;
    Ok(v.trim_matches(['"', '\'']).to_string())
}

fn yaml_list(text: &str, key: &'static str) -> Result<Vec<f64>, CameraError> {
    let v = yaml_value(text, key).ok_or(CameraError::MissingKey(key))?;
    let inner = v
        .strip_prefix('[')
        .and_then(|s| s.strip_suffix(']'))
        .ok_or_else(|| CameraError::Value {
            key,
            message: format!("expected a one-line list [a, b, ...], got `{v}`"),
        })?;
    let vals = inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<f64>().map_err(|e| CameraError::Value {
                key,
                message: format!("`{s}`: {e}"),
            })
        })
        .collect::<Result<Vec<f64>, _>>()?;
    if vals.iter().any(|v| !v.is_finite()) {
        return Err(CameraError::NonFinite(key));
    }
    Ok(vals)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn far_principal_points_are_refused_and_rays_stay_unit() {
        // Regression (fuzz target `camera`): cy = 2.9e80 gave the ray (−0, −0, 0).
        let err = Camera::new(71, 480, 456.6, 457.0, 926367.2, 2.9e80, Distortion::None);
        assert!(
            matches!(err, Err(CameraError::PrincipalPoint { .. })),
            "{err:?}"
        );
        // Within range but a tiny focal length: huge normalized coordinates, still a unit ray.
        let cam = Camera::new(640, 480, 1e-300, 1e-300, 320.0, 240.0, Distortion::None).unwrap();
        let r = cam.unproject(0.0, 0.0).unwrap();
        let n = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
        assert!((n - 1.0).abs() < 1e-12, "{r:?}");
    }

    const EUROC: &str = "sensor_type: camera\ncomment: VI-Sensor cam0 (MT9M034)\n\
T_BS:\n  cols: 4\n  rows: 4\n  data: [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975,\n         0.0, 0.0, 0.0, 1.0]\n\
rate_hz: 20\nresolution: [752, 480]\ncamera_model: pinhole\n\
intrinsics: [458.654, 457.296, 367.215, 248.375] #fu, fv, cu, cv\n\
distortion_model: radial-tangential\n\
distortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]\n";

    const TUMVI: &str = "camera_model: pinhole\nintrinsics: [190.97847715128717, 190.9733070521226, 254.93170605935475, 256.8974428996504]\n\
distortion_model: equidistant\ndistortion_coefficients: [0.0034823894022493434, 0.0007150348452162257, -0.0020532361418706202, 0.00020293673591811182]\nresolution: [512, 512]\n";

    /// A resolution of 1e300 (an integer to f64) saturated to `usize::MAX` before.
    #[test]
    fn absurd_resolutions_are_refused() {
        for res in ["[1e300, 480]", "[752, 65537]", "[0, 480]", "[752.5, 480]"] {
            let yaml = EUROC.replace("[752, 480]", res);
            let e = Camera::from_sensor_yaml(&yaml).unwrap_err();
            assert!(
                matches!(
                    e,
                    CameraError::Value {
                        key: "resolution",
                        ..
                    }
                ),
                "{res}: {e}"
            );
        }
        assert!(Camera::from_sensor_yaml(&EUROC.replace("[752, 480]", "[65536, 480]")).is_ok());
        let e = Camera::new(65_537, 10, 1.0, 1.0, 5.0, 5.0, Distortion::None).unwrap_err();
        assert!(matches!(e, CameraError::HugeSize { .. }), "{e}");
    }

    #[test]
    fn parses_euroc_sensor_yaml() {
        let c = Camera::from_sensor_yaml(EUROC).unwrap();
        assert_eq!((c.width, c.height), (752, 480));
        assert_eq!(c.fx, 458.654);
        assert!(
            matches!(c.distortion, Distortion::RadTan { k1, k3, .. } if k1 == -0.28340811 && k3 == 0.0)
        );
    }

    #[test]
    fn parses_tumvi_sensor_yaml() {
        let c = Camera::from_sensor_yaml(TUMVI).unwrap();
        assert_eq!((c.width, c.height), (512, 512));
        assert!(matches!(c.distortion, Distortion::Equidistant { .. }));
    }

    #[test]
    fn parses_stray_camera_matrix() {
        let c = Camera::from_intrinsics_csv(
            "1597.6,0.0,959.2\n0.0,1597.6,719.4\n0.0,0.0,1.0\n",
            1920,
            1440,
        )
        .unwrap();
        assert_eq!((c.fx, c.cx, c.cy), (1597.6, 959.2, 719.4));
    }

    #[test]
    fn bad_camera_files_are_errors() {
        assert!(matches!(
            Camera::from_sensor_yaml(&EUROC.replace("458.654", "nan")),
            Err(CameraError::NonFinite(_))
        ));
        assert!(matches!(
            Camera::from_sensor_yaml(&EUROC.replace("radial-tangential", "fov")),
            Err(CameraError::DistortionModel(_))
        ));
        assert!(matches!(
            Camera::from_sensor_yaml(&EUROC.replace("pinhole", "omni")),
            Err(CameraError::Model(_))
        ));
        assert!(matches!(
            Camera::from_sensor_yaml(&EUROC.replace("intrinsics", "intr")),
            Err(CameraError::MissingKey("intrinsics"))
        ));
        assert!(Camera::from_intrinsics_csv("1,0,1\n0,1,1\n", 10, 10).is_err());
        assert!(Camera::from_intrinsics_csv("1,0,1\n0,inf,1\n0,0,1", 10, 10).is_err());
        assert!(Camera::from_intrinsics_csv("-1,0,1\n0,1,1\n0,0,1", 10, 10).is_err());
        assert!(Camera::new(0, 10, 1.0, 1.0, 0.0, 0.0, Distortion::None).is_err());
    }

    #[test]
    fn a_pixel_beyond_the_fold_of_a_strong_barrel_does_not_unproject() {
        // r (1 − 0.4 r²) folds back at r = 0.91 (distorted radius 0.61): Newton from the pixel
        // at the image edge (distorted radius 1) used to land on the far branch (r ≈ 1.95, on
        // the other side of the axis) and call it the ray.
        let radtan = Distortion::RadTan {
            k1: -0.4,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        };
        let c = Camera::new(320, 240, 160.0, 160.0, 160.0, 120.0, radtan).unwrap();
        assert!(matches!(
            c.unproject(0.0, 120.0),
            Err(CameraError::Unproject { .. })
        ));
        // Inside the fold it still inverts.
        let ray = c.unproject(100.0, 120.0).unwrap();
        let (u, v) = c.project(ray).unwrap();
        assert!((u - 100.0).abs() < 1e-6 && (v - 120.0).abs() < 1e-6);
        assert!(ray[0] < 0.0);
        // The same for a fisheye whose θ(1 − 0.5 θ²) folds back at θ = 0.82 rad.
        let fisheye = Distortion::Equidistant {
            k1: -0.5,
            k2: 0.0,
            k3: 0.0,
            k4: 0.0,
        };
        let c = Camera::new(320, 240, 160.0, 160.0, 160.0, 120.0, fisheye).unwrap();
        assert!(c.unproject(0.0, 120.0).is_err());
        assert!(c.unproject(120.0, 120.0).is_ok());
    }

    #[test]
    fn unproject_inverts_project() {
        for text in [EUROC, TUMVI] {
            let c = Camera::from_sensor_yaml(text).unwrap();
            for &(u, v) in &[(0.0, 0.0), (100.0, 400.0), (c.cx, c.cy), (500.0, 20.0)] {
                let ray = c.unproject(u, v).unwrap();
                let (pu, pv) = c.project(ray).unwrap();
                assert!(
                    (pu - u).abs() < 1e-6 && (pv - v).abs() < 1e-6,
                    "{u},{v} → {pu},{pv}"
                );
            }
        }
    }
}
