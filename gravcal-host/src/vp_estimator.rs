//! The paper's "VP estimator" baseline (section 5): gravity from the vertical vanishing point of
//! the image's line segments, with no IMU prior.
//!
//! Pipeline: LSD line segments ([`lsdetect`]) → each segment's interpretation plane (the plane
//! through the camera centre and the segment) → sequential RANSAC for up to
//! [`VpSettings::max_vanishing_points`] vanishing directions → least-squares refinement on each
//! one's inliers → the vertical one → gravity.
//!
//! Frames: pixels put the centre of the top-left pixel at (0, 0), `u` right, `v` down; rays and
//! vanishing directions are in the CV camera frame (X right, Y down, Z forward) through the
//! pinhole `fx, fy, cx, cy` (the image must be undistorted). The answer [`VpEstimate::g_cam`]
//! is in the project's output frame (X right, Y forward, Z up), reached by
//! `(gx, gy, gz) → (gx, gz, −gy)`, as [`crate::labels::gravity_label`].
//!
//! Two choices that an image alone cannot settle, made here as the paper's image-only setting
//! allows:
//! - **Which vanishing point is vertical.** Of the vanishing directions found, the one closest
//!   to the image's vertical axis (largest `|d_y|` in the CV frame) is taken as vertical. This
//!   is right while the camera's pitch and roll stay below 45°; beyond that a horizontal
//!   direction can be closer to the image's vertical axis than the true vertical is.
//! - **The sign.** A vanishing point gives gravity up to sign; the sign whose gravity points
//!   down the image (positive CV `y`) is chosen, i.e. the photo is assumed not upside down.
//!
//! Deterministic: RANSAC draws from a [`SimRng`] seeded by the caller, and LSD is deterministic.
use gravcal_nostd::nalgebra::{Matrix3, SymmetricEigen, Vector2, Vector3};
use gravcal_nostd::sim::SimRng;

/// Pinhole intrinsics in pixels (no distortion).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pinhole {
    /// Focal length along `u`, pixels.
    pub fx: f64,
    /// Focal length along `v`, pixels.
    pub fy: f64,
    /// Principal point `u`, pixels.
    pub cx: f64,
    /// Principal point `v`, pixels.
    pub cy: f64,
}

impl Pinhole {
    /// Checked intrinsics: all finite, focal lengths positive.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64) -> Result<Self, VpError> {
        let ok = [fx, fy, cx, cy].iter().all(|v| v.is_finite()) && fx > 0.0 && fy > 0.0;
        if !ok {
            return Err(VpError::Intrinsics { fx, fy, cx, cy });
        }
        Ok(Self { fx, fy, cx, cy })
    }

    /// The ray (CV camera frame, not normalized) through pixel `(u, v)`.
    pub fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        Vector3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }
}

/// Settings of the VP estimator; the defaults are documented per field.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VpSettings {
    /// LSD working scale (the image is shrunk by this first). Default: LSD's 0.8.
    pub lsd_scale: f64,
    /// Segments shorter than this (pixels) are dropped. Default 20.
    pub min_segment_px: f64,
    /// Only the longest this many segments are used. Default 500.
    pub max_segments: usize,
    /// RANSAC hypotheses per vanishing point. Default 1000.
    pub ransac_iterations: usize,
    /// A segment supports a vanishing point when the angle, in the normalized image plane,
    /// between the segment and the line from its midpoint to the vanishing point is below
    /// this. Default 1.5°.
    pub inlier_threshold_deg: f64,
    /// A vanishing point needs at least this many inlier segments. Default 8.
    pub min_inliers: usize,
    /// At most this many vanishing points are extracted. Default 3 (a Manhattan scene).
    pub max_vanishing_points: usize,
}

impl Default for VpSettings {
    fn default() -> Self {
        Self {
            lsd_scale: lsdetect::SCALE,
            min_segment_px: 20.0,
            max_segments: 500,
            ransac_iterations: 1000,
            inlier_threshold_deg: 1.5,
            min_inliers: 8,
            max_vanishing_points: 3,
        }
    }
}

/// A line segment in pixel coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LineSegment {
    /// First endpoint `u`.
    pub x1: f64,
    /// First endpoint `v`.
    pub y1: f64,
    /// Second endpoint `u`.
    pub x2: f64,
    /// Second endpoint `v`.
    pub y2: f64,
}

impl LineSegment {
    /// Length in pixels.
    pub fn length(&self) -> f64 {
        (self.x2 - self.x1).hypot(self.y2 - self.y1)
    }
}

/// The estimator's answer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VpEstimate {
    /// Gravity direction (unit) in the output camera frame (X right, Y forward, Z up).
    pub g_cam: Vector3<f64>,
    /// The vertical vanishing direction (unit) in the CV camera frame, pointing down the image.
    pub vp_dir_cv: Vector3<f64>,
    /// Segments supporting the vertical vanishing point.
    pub inliers: usize,
    /// Segments used (after the length filter).
    pub segments: usize,
    /// Vanishing points found (the vertical one among them).
    pub candidates: usize,
}

/// Why the estimator gives no answer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum VpError {
    /// Intrinsics not finite or a focal length not positive.
    #[error("pinhole intrinsics fx = {fx}, fy = {fy}, cx = {cx}, cy = {cy} are not usable")]
    Intrinsics { fx: f64, fy: f64, cx: f64, cy: f64 },
    /// Settings out of range.
    #[error("VP settings: {0}")]
    Settings(&'static str),
    /// Too few line segments to look for a vanishing point.
    #[error("not enough lines: {segments} segments, {needed} needed")]
    NotEnoughLines { segments: usize, needed: usize },
    /// Segments, but no vanishing point that enough of them agree on.
    #[error("no vanishing point with {needed} inliers among {segments} segments")]
    NoVanishingPoint { segments: usize, needed: usize },
}

impl VpSettings {
    fn validate(&self) -> Result<(), VpError> {
        if !(self.lsd_scale.is_finite() && self.lsd_scale > 0.0 && self.lsd_scale <= 1.0) {
            return Err(VpError::Settings("lsd_scale must be in (0, 1]"));
        }
        if !(self.min_segment_px.is_finite() && self.min_segment_px >= 0.0) {
            return Err(VpError::Settings("min_segment_px must be finite and ≥ 0"));
        }
        if !(self.inlier_threshold_deg.is_finite()
            && self.inlier_threshold_deg > 0.0
            && self.inlier_threshold_deg < 45.0)
        {
            return Err(VpError::Settings("inlier_threshold_deg must be in (0, 45)"));
        }
        if self.min_inliers < 2 || self.ransac_iterations == 0 || self.max_vanishing_points == 0 {
            return Err(VpError::Settings(
                "min_inliers ≥ 2, ransac_iterations ≥ 1 and max_vanishing_points ≥ 1 are needed",
            ));
        }
        Ok(())
    }
}

/// The grey levels [`detect_segments`] reads from a colour image: the mean of R, G and B,
/// rounded down.
pub fn grey_of(img: &image::RgbImage) -> image::GrayImage {
    image::GrayImage::from_fn(img.width(), img.height(), |x, y| {
        let [r, g, b] = img.get_pixel(x, y).0;
        image::Luma([((u16::from(r) + u16::from(g) + u16::from(b)) / 3) as u8])
    })
}

/// LSD segments of `img`, at least [`VpSettings::min_segment_px`] long, the longest
/// [`VpSettings::max_segments`] of them, longest first.
pub fn detect_segments(img: &image::GrayImage, settings: &VpSettings) -> Vec<LineSegment> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    // The buffer has exactly w·h samples, so the only error of `detect` cannot occur.
    let raw = lsdetect::detect(img.as_raw(), w, h, settings.lsd_scale).unwrap_or_default();
    let mut segs: Vec<LineSegment> = raw
        .iter()
        .map(|s| LineSegment {
            x1: s.x1,
            y1: s.y1,
            x2: s.x2,
            y2: s.y2,
        })
        .filter(|s| {
            [s.x1, s.y1, s.x2, s.y2].iter().all(|v| v.is_finite())
                && s.length() >= settings.min_segment_px
        })
        .collect();
    segs.sort_by(|a, b| b.length().total_cmp(&a.length()));
    segs.truncate(settings.max_segments);
    segs
}

/// Gravity from the vertical vanishing point of `img` (grayscale, undistorted, pinhole `cam`).
/// `seed` seeds RANSAC. See the module docs for the frames and the two image-only choices.
pub fn estimate_gravity(
    img: &image::GrayImage,
    cam: &Pinhole,
    settings: &VpSettings,
    seed: u64,
) -> Result<VpEstimate, VpError> {
    settings.validate()?;
    let segs = detect_segments(img, settings);
    estimate_from_segments(&segs, cam, settings, seed)
}

/// A segment prepared for RANSAC: its interpretation plane and its direction, both in the
/// normalized image plane.
pub(crate) struct Prepared {
    /// Unit normal of the plane through the camera centre and the segment (CV frame).
    pub(crate) normal: Vector3<f64>,
    /// Midpoint in normalized image coordinates.
    pub(crate) mid: Vector2<f64>,
    /// Unit direction in normalized image coordinates.
    pub(crate) dir: Vector2<f64>,
    /// Length in pixels (the weight).
    pub(crate) weight: f64,
}

pub(crate) fn prepare(segs: &[LineSegment], cam: &Pinhole) -> Vec<Prepared> {
    segs.iter()
        .filter(|s| [s.x1, s.y1, s.x2, s.y2].iter().all(|v| v.is_finite()))
        .filter_map(|s| {
            let a = cam.ray(s.x1, s.y1);
            let b = cam.ray(s.x2, s.y2);
            let normal = a.cross(&b).try_normalize(1e-15)?;
            let dir = Vector2::new(b.x - a.x, b.y - a.y).try_normalize(1e-15)?;
            let mid = Vector2::new(0.5 * (a.x + b.x), 0.5 * (a.y + b.y));
            Some(Prepared {
                normal,
                mid,
                dir,
                weight: s.length(),
            })
        })
        .collect()
}

/// Whether segment `p` points at the vanishing direction `d` within `sin_thr`.
pub(crate) fn supports(p: &Prepared, d: &Vector3<f64>, sin_thr: f64) -> bool {
    // Image of the vanishing point in homogeneous normalized coordinates is `d` itself; the
    // direction from the midpoint towards it is `d.xy − d.z · mid` (valid also at infinity).
    let t = Vector2::new(d.x - d.z * p.mid.x, d.y - d.z * p.mid.y);
    let tn = t.norm();
    if tn < 1e-12 {
        return false;
    }
    (p.dir.perp(&t) / tn).abs() < sin_thr
}

/// Least-squares vanishing direction of `inliers`: the unit `d` minimizing
/// `Σ wᵢ (nᵢ·d)²`, the eigenvector of the smallest eigenvalue of `Σ wᵢ nᵢ nᵢᵀ`.
pub(crate) fn refine(prep: &[Prepared], inliers: &[usize]) -> Option<Vector3<f64>> {
    let mut m = Matrix3::zeros();
    for &i in inliers {
        let n = &prep[i].normal;
        m += n * n.transpose() * prep[i].weight;
    }
    let eig = SymmetricEigen::try_new(m, 1e-14, 200)?;
    let k = eig.eigenvalues.imin();
    let d = eig.eigenvectors.column(k).into_owned();
    d.try_normalize(1e-12)
}

/// RANSAC over pairs of planes: each of `iterations` hypotheses is the intersection
/// `nₐ × n_b` (unit) of the planes of two indices drawn from `cand` (`normal(i)` is plane `i`'s
/// unit normal), passed through `accept` (which may orient it, or reject it with `None`) and
/// scored by `score`; returns the best-scoring hypothesis (the first of equal scores). The
/// draws come from `rng` in a fixed order, so a seed gives one answer.
pub(crate) fn best_plane_intersection(
    normal: impl Fn(usize) -> Vector3<f64>,
    cand: &[usize],
    iterations: usize,
    rng: &mut SimRng,
    accept: impl Fn(Vector3<f64>) -> Option<Vector3<f64>>,
    score: impl Fn(&Vector3<f64>) -> f64,
) -> Option<Vector3<f64>> {
    if cand.is_empty() {
        return None;
    }
    let n = cand.len() as u64;
    let mut best: Option<(f64, Vector3<f64>)> = None;
    for _ in 0..iterations {
        let a = cand[(rng.next_u64() % n) as usize];
        let b = cand[(rng.next_u64() % n) as usize];
        if a == b {
            continue;
        }
        let Some(d) = normal(a)
            .cross(&normal(b))
            .try_normalize(1e-9)
            .and_then(&accept)
        else {
            continue;
        };
        let s = score(&d);
        if best.is_none_or(|(bs, _)| s > bs) {
            best = Some((s, d));
        }
    }
    best.map(|(_, d)| d)
}

/// One vanishing point: direction (CV frame, unit) and its inlier indices.
struct Vp {
    dir: Vector3<f64>,
    inliers: Vec<usize>,
}

fn ransac(
    prep: &[Prepared],
    active: &[usize],
    settings: &VpSettings,
    rng: &mut SimRng,
) -> Option<Vp> {
    if active.len() < settings.min_inliers.max(2) {
        return None;
    }
    let sin_thr = settings.inlier_threshold_deg.to_radians().sin();
    let inliers_of = |d: &Vector3<f64>| -> Vec<usize> {
        active
            .iter()
            .copied()
            .filter(|&i| supports(&prep[i], d, sin_thr))
            .collect()
    };
    let score = |idx: &[usize]| idx.iter().map(|&i| prep[i].weight).sum::<f64>();
    let mut dir = best_plane_intersection(
        |i| prep[i].normal,
        active,
        settings.ransac_iterations,
        rng,
        Some,
        |d| score(&inliers_of(d)),
    )?;
    let mut inliers = inliers_of(&dir);
    // Refine on the inliers, re-select them, twice more.
    for _ in 0..3 {
        if inliers.len() < 2 {
            break;
        }
        let Some(d) = refine(prep, &inliers) else {
            break;
        };
        let next = inliers_of(&d);
        if next.len() < 2 {
            break;
        }
        dir = d;
        inliers = next;
    }
    (inliers.len() >= settings.min_inliers).then_some(Vp { dir, inliers })
}

/// Gravity from already detected segments (pixel coordinates of the pinhole `cam`).
pub fn estimate_from_segments(
    segs: &[LineSegment],
    cam: &Pinhole,
    settings: &VpSettings,
    seed: u64,
) -> Result<VpEstimate, VpError> {
    settings.validate()?;
    Pinhole::new(cam.fx, cam.fy, cam.cx, cam.cy)?;
    let prep = prepare(segs, cam);
    let needed = settings.min_inliers;
    if prep.len() < needed {
        return Err(VpError::NotEnoughLines {
            segments: prep.len(),
            needed,
        });
    }
    let mut rng = SimRng::new(seed, 0x5650);
    let mut active: Vec<usize> = (0..prep.len()).collect();
    let mut vps: Vec<Vp> = Vec::new();
    while vps.len() < settings.max_vanishing_points {
        let Some(vp) = ransac(&prep, &active, settings, &mut rng) else {
            break;
        };
        active.retain(|i| !vp.inliers.contains(i));
        vps.push(vp);
    }
    let candidates = vps.len();
    let vertical = vps
        .into_iter()
        .max_by(|a, b| a.dir.y.abs().total_cmp(&b.dir.y.abs()))
        .ok_or(VpError::NoVanishingPoint {
            segments: prep.len(),
            needed,
        })?;
    let d = if vertical.dir.y < 0.0 {
        -vertical.dir
    } else {
        vertical.dir
    };
    Ok(VpEstimate {
        g_cam: crate::labels::cv_to_output(&d),
        vp_dir_cv: d,
        inliers: vertical.inliers.len(),
        segments: prep.len(),
        candidates,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A 320×240 pinhole, f = 300 px.
    pub(crate) fn cam() -> Pinhole {
        Pinhole::new(300.0, 300.0, 159.5, 119.5).unwrap()
    }

    /// Segments 0.1 (normalized) long that all point at the image of `d` (CV frame), spread
    /// over the image.
    pub(crate) fn segments_towards(
        d: &Vector3<f64>,
        cam: &Pinhole,
        n: usize,
        rng: &mut SimRng,
    ) -> Vec<LineSegment> {
        (0..n)
            .map(|_| {
                let (u, v) = (rng.range(20.0, 300.0), rng.range(20.0, 220.0));
                let p = cam.ray(u, v);
                // Move along the line from p towards the vanishing point in normalized coords.
                let t = Vector2::new(d.x - d.z * p.x, d.y - d.z * p.y).normalize() * 0.1;
                LineSegment {
                    x1: u,
                    y1: v,
                    x2: u + t.x * cam.fx,
                    y2: v + t.y * cam.fy,
                }
            })
            .collect()
    }

    #[test]
    fn picks_the_vanishing_point_closest_to_the_image_vertical() {
        let c = cam();
        let mut rng = SimRng::new(3, 0);
        // Vertical tilted by 20° about the optical axis, and a horizontal direction with many
        // more segments: the vertical one must still win.
        let (s, co) = 20f64.to_radians().sin_cos();
        let vert = Vector3::new(s, co, 0.0);
        let horiz = Vector3::new(co, -s, 0.3).normalize();
        let mut segs = segments_towards(&vert, &c, 15, &mut rng);
        segs.extend(segments_towards(&horiz, &c, 40, &mut rng));
        let est = estimate_from_segments(&segs, &c, &VpSettings::default(), 1).unwrap();
        assert_eq!(est.candidates, 2);
        assert!(est.inliers >= 15);
        let angle = gravcal_nostd::geometry::angle_rad_f64(&est.vp_dir_cv, &vert).to_degrees();
        assert!(angle < 0.1, "{angle}");
        // Output frame: (gx, gz, −gy), pointing down the image.
        assert!((est.g_cam - Vector3::new(s, 0.0, -co)).norm() < 1e-3);
        // Same seed, same answer.
        assert_eq!(
            est,
            estimate_from_segments(&segs, &c, &VpSettings::default(), 1).unwrap()
        );
    }

    #[test]
    fn too_few_segments_and_bad_input_are_errors() {
        let c = cam();
        assert!(matches!(
            estimate_from_segments(&[], &c, &VpSettings::default(), 0),
            Err(VpError::NotEnoughLines { segments: 0, .. })
        ));
        assert!(Pinhole::new(f64::NAN, 1.0, 0.0, 0.0).is_err());
        assert!(Pinhole::new(-1.0, 1.0, 0.0, 0.0).is_err());
        let bad = VpSettings {
            lsd_scale: 0.0,
            ..Default::default()
        };
        assert!(matches!(
            estimate_from_segments(&[], &c, &bad, 0),
            Err(VpError::Settings(_))
        ));
        // Degenerate (zero-length, non-finite) segments are dropped, not fatal.
        let degenerate = vec![
            LineSegment {
                x1: 1.0,
                y1: 1.0,
                x2: 1.0,
                y2: 1.0
            };
            20
        ];
        assert!(matches!(
            estimate_from_segments(&degenerate, &c, &VpSettings::default(), 0),
            Err(VpError::NotEnoughLines { segments: 0, .. })
        ));
    }
}
