//! Prior-guided vertical vanishing point: refine a gravity estimate (the IMU prior, or the
//! model's fused answer) from the image's line segments, looking for the vertical vanishing
//! point only inside a cone around it.
//!
//! The image-only VP estimator ([`crate::vp_estimator`]) has to guess which vanishing point is
//! vertical and which way is down; a guide removes both guesses: the vertical vanishing
//! direction is the one within [`RefineSettings::cone_deg`] of the guide, and its sign is the
//! guide's. Where the guide is already good, the lines of a man-made scene pin gravity down to
//! a fraction of a degree, which is the regime in which a learned image branch can only lose
//! against a good prior. Where there are too few supporting segments (natural scenes, blur,
//! texture-less walls) the refinement gives no answer and the caller keeps the guide.
//!
//! Frames as in [`crate::vp_estimator`]: segments in pixels of the undistorted pinhole image,
//! vanishing directions in the CV camera frame (X right, Y down, Z forward); gravity in the
//! output frame (X right, Y forward, Z up), `(gx, gy, gz) = (dx, dz, −dy)`.
//!
//! Deterministic: RANSAC draws from a [`SimRng`] seeded by the caller.
use gravcal_nostd::nalgebra::Vector3;
use gravcal_nostd::sim::SimRng;

use crate::labels::{cv_to_output, output_to_cv};
use crate::vp_estimator::{
    LineSegment, Pinhole, VpError, best_plane_intersection, prepare, refine, supports,
};

/// Settings of the refinement; the defaults are documented per field.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RefineSettings {
    /// The vertical vanishing direction is searched within this angle of the guide, degrees.
    /// Default 15°.
    pub cone_deg: f64,
    /// A segment supports a vanishing point when the angle, in the normalized image plane,
    /// between the segment and the line from its midpoint to the vanishing point is below
    /// this, degrees. Default 1.5° (as the VP estimator).
    pub inlier_threshold_deg: f64,
    /// An answer needs at least this many supporting segments. Default 5.
    pub min_inliers: usize,
    /// RANSAC hypotheses (pairs of candidate segments). Default 500.
    pub ransac_iterations: usize,
    /// Standard deviation of the guide's direction, degrees: the weight of the guide in the
    /// final maximum-a-posteriori fit. Default 5°.
    pub guide_sigma_deg: f64,
    /// Standard deviation of a segment's endpoints, pixels: a segment of length `L` constrains
    /// the vanishing direction to its interpretation plane to within `√2 σ / L` radians.
    /// Default 1 px.
    pub segment_sigma_px: f64,
}

impl Default for RefineSettings {
    fn default() -> Self {
        Self {
            cone_deg: 15.0,
            inlier_threshold_deg: 1.5,
            min_inliers: 5,
            ransac_iterations: 500,
            guide_sigma_deg: 5.0,
            segment_sigma_px: 1.0,
        }
    }
}

impl RefineSettings {
    fn validate(&self) -> Result<(), VpError> {
        if !(self.cone_deg.is_finite() && self.cone_deg > 0.0 && self.cone_deg < 90.0) {
            return Err(VpError::Settings("cone_deg must be in (0, 90)"));
        }
        if !(self.inlier_threshold_deg.is_finite()
            && self.inlier_threshold_deg > 0.0
            && self.inlier_threshold_deg < 45.0)
        {
            return Err(VpError::Settings("inlier_threshold_deg must be in (0, 45)"));
        }
        if !(self.guide_sigma_deg.is_finite() && self.guide_sigma_deg > 0.0) {
            return Err(VpError::Settings("guide_sigma_deg must be finite and > 0"));
        }
        if !(self.segment_sigma_px.is_finite() && self.segment_sigma_px > 0.0) {
            return Err(VpError::Settings("segment_sigma_px must be finite and > 0"));
        }
        if self.min_inliers < 2 || self.ransac_iterations == 0 {
            return Err(VpError::Settings(
                "min_inliers ≥ 2 and ransac_iterations ≥ 1 are needed",
            ));
        }
        Ok(())
    }
}

/// The refinement's answer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Refinement {
    /// Gravity direction (unit) in the output camera frame (X right, Y forward, Z up).
    pub g_cam: Vector3<f64>,
    /// Angle between the answer and the guide, degrees.
    pub moved_deg: f64,
    /// The posterior's largest standard deviation, degrees (from the segments' and the guide's
    /// assumed noise).
    pub sigma_deg: f64,
    /// Segments supporting the vertical vanishing point.
    pub inliers: usize,
    /// Segments that could support a direction inside the cone.
    pub candidates: usize,
}

/// The vertical vanishing direction of `segs` within the cone around `guide` (gravity, output
/// frame, any length > 0), refined by least squares on its inliers. `seed` seeds RANSAC.
///
/// Errors: unusable settings, intrinsics or guide ([`VpError::Settings`],
/// [`VpError::Intrinsics`]); fewer than [`RefineSettings::min_inliers`] segments that could
/// support a direction in the cone ([`VpError::NotEnoughLines`]); no direction in the cone with
/// that many inliers ([`VpError::NoVanishingPoint`]).
pub fn refine_with_guide(
    segs: &[LineSegment],
    cam: &Pinhole,
    guide: &Vector3<f64>,
    settings: &RefineSettings,
    seed: u64,
) -> Result<Refinement, VpError> {
    settings.validate()?;
    Pinhole::new(cam.fx, cam.fy, cam.cx, cam.cy)?;
    let Some(d0) = output_to_cv(guide).try_normalize(1e-12) else {
        return Err(VpError::Settings(
            "the guide must be a finite, non-zero vector",
        ));
    };
    if !d0.iter().all(|v| v.is_finite()) {
        return Err(VpError::Settings(
            "the guide must be a finite, non-zero vector",
        ));
    }
    let prep = prepare(segs, cam);
    let (sin_cone, cos_cone) = settings.cone_deg.to_radians().sin_cos();
    // A segment can support some direction in the cone iff its interpretation plane passes
    // within the cone's half-angle of the guide.
    let cand: Vec<usize> = (0..prep.len())
        .filter(|&i| prep[i].normal.dot(&d0).abs() <= sin_cone)
        .collect();
    let needed = settings.min_inliers;
    if cand.len() < needed {
        return Err(VpError::NotEnoughLines {
            segments: cand.len(),
            needed,
        });
    }
    let sin_thr = settings.inlier_threshold_deg.to_radians().sin();
    let inliers_of = |d: &Vector3<f64>| -> Vec<usize> {
        cand.iter()
            .copied()
            .filter(|&i| supports(&prep[i], d, sin_thr))
            .collect()
    };
    let score = |idx: &[usize]| idx.iter().map(|&i| prep[i].weight).sum::<f64>();
    let in_cone = |d: &Vector3<f64>| d.dot(&d0) >= cos_cone;
    let oriented = |d: Vector3<f64>| if d.dot(&d0) < 0.0 { -d } else { d };
    let mut rng = SimRng::new(seed, 0x5652);
    let no_vp = VpError::NoVanishingPoint {
        segments: cand.len(),
        needed,
    };
    let mut dir = best_plane_intersection(
        |i| prep[i].normal,
        &cand,
        settings.ransac_iterations,
        &mut rng,
        |d| Some(oriented(d)).filter(in_cone),
        |d| score(&inliers_of(d)),
    )
    .ok_or(no_vp.clone())?;
    let mut inliers = inliers_of(&dir);
    for _ in 0..3 {
        if inliers.len() < 2 {
            break;
        }
        let Some(d) = refine(&prep, &inliers).map(oriented) else {
            break;
        };
        let next = inliers_of(&d);
        if next.len() < 2 || !in_cone(&d) {
            break;
        }
        dir = d;
        inliers = next;
    }
    if inliers.len() < needed {
        return Err(no_vp);
    }
    let (dir, sigma_deg) = map_fit(&prep, &inliers, dir, &d0, settings).ok_or(no_vp.clone())?;
    if !in_cone(&dir) {
        return Err(no_vp);
    }
    let g_cam = cv_to_output(&dir);
    let moved_deg = dir.dot(&d0).clamp(-1.0, 1.0).acos().to_degrees();
    Ok(Refinement {
        g_cam,
        moved_deg,
        sigma_deg,
        inliers: inliers.len(),
        candidates: cand.len(),
    })
}

/// Two unit vectors completing the unit `d` to a right-handed orthonormal basis.
fn tangent_basis(d: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if d.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = d.cross(&helper).normalize();
    (e1, d.cross(&e1))
}

/// The maximum-a-posteriori vanishing direction: Gauss-Newton on the tangent plane of
/// `Σ (nᵢ·d)² / σᵢ² + ‖d − d0‖²_tangent / σ_g²` over the inliers, from `start`; each segment's
/// `σᵢ = √2 σ_px / Lᵢ` ([`RefineSettings::segment_sigma_px`]), the guide's `σ_g`
/// ([`RefineSettings::guide_sigma_deg`]). The lines fix what they observe (the roll of a
/// vertical vanishing point far outside a level camera's image) and the guide what they do not
/// (its pitch). Returns the direction and the posterior's largest standard deviation, degrees;
/// `None` when the fit does not stay finite.
fn map_fit(
    prep: &[crate::vp_estimator::Prepared],
    inliers: &[usize],
    start: Vector3<f64>,
    d0: &Vector3<f64>,
    settings: &RefineSettings,
) -> Option<(Vector3<f64>, f64)> {
    use gravcal_nostd::nalgebra::{Matrix2, Vector2};
    let inv_var_guide = settings.guide_sigma_deg.to_radians().powi(-2);
    let weight = |i: usize| {
        let s = std::f64::consts::SQRT_2 * settings.segment_sigma_px / prep[i].weight.max(1e-9);
        s.powi(-2)
    };
    let mut d = start;
    let mut cov = Matrix2::identity();
    for _ in 0..6 {
        let (e1, e2) = tangent_basis(&d);
        let mut h = Matrix2::identity() * inv_var_guide;
        let off = d - d0;
        let mut g = Vector2::new(e1.dot(&off), e2.dot(&off)) * inv_var_guide;
        for &i in inliers {
            let n = &prep[i].normal;
            let j = Vector2::new(n.dot(&e1), n.dot(&e2));
            let w = weight(i);
            h += j * j.transpose() * w;
            g += j * (n.dot(&d) * w);
        }
        cov = h.try_inverse()?;
        let step = -(cov * g);
        d = (d + e1 * step.x + e2 * step.y).try_normalize(1e-12)?;
        if !d.iter().all(|v| v.is_finite()) {
            return None;
        }
        if step.norm() < 1e-9 {
            break;
        }
    }
    let var = cov.symmetric_eigenvalues().max();
    (var.is_finite() && var >= 0.0).then(|| (d, var.sqrt().to_degrees()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vp_estimator::VpError;
    use crate::vp_estimator::tests::{cam, segments_towards};

    use crate::labels::cv_to_output as g_of;

    /// Camera rolled by `roll` and pitched by `pitch` (degrees): the CV-frame direction of
    /// gravity (down the image when level).
    fn down(roll: f64, pitch: f64) -> Vector3<f64> {
        let (sr, cr) = roll.to_radians().sin_cos();
        let (sp, cp) = pitch.to_radians().sin_cos();
        Vector3::new(sr * cp, cr * cp, sp).normalize()
    }

    #[test]
    fn recovers_the_vertical_near_an_off_guide_among_horizontal_lines() {
        let c = cam();
        let mut rng = SimRng::new(7, 0);
        let truth = down(12.0, 20.0);
        // Lines of a horizontal direction outnumber the vertical ones.
        let horiz = Vector3::new(1.0, -0.2, 0.4).normalize();
        let mut segs = segments_towards(&truth, &c, 20, &mut rng);
        segs.extend(segments_towards(&horiz, &c, 60, &mut rng));
        // The guide is 6° off in roll and 4° in pitch.
        let guide = g_of(&down(6.0, 16.0));
        let s = RefineSettings::default();
        let r = refine_with_guide(&segs, &c, &guide, &s, 3).unwrap();
        // Noise-free 30-px lines pin the roll; the pitch keeps a little of the guide's pull.
        let err = r.g_cam.angle(&g_of(&truth)).to_degrees();
        let guide_err = guide.angle(&g_of(&truth)).to_degrees();
        assert!(
            err < 1.0 && err < 0.15 * guide_err,
            "{r:?}: {err}° (guide {guide_err}°)"
        );
        assert!(r.inliers >= 20 && r.candidates >= r.inliers);
        assert!((r.moved_deg - guide.angle(&r.g_cam).to_degrees()).abs() < 1e-9);
        assert!(r.sigma_deg > 0.0 && r.sigma_deg < s.guide_sigma_deg);
        // Same seed, same answer.
        assert_eq!(r, refine_with_guide(&segs, &c, &guide, &s, 3).unwrap());
    }

    #[test]
    fn the_guide_fixes_what_the_lines_do_not_observe() {
        // A level camera: the vertical vanishing point is at infinity, and vertical lines fix
        // the roll exactly but the pitch only through their slight convergence. Segments in a
        // narrow band carry no convergence: the pitch must stay the guide's.
        let c = cam();
        let truth = down(10.0, 0.0);
        let mut segs = Vec::new();
        for k in 0..12 {
            let u = 150.0 + k as f64;
            let v = 100.0;
            let t = gravcal_nostd::nalgebra::Vector2::new(truth.x, truth.y).normalize() * 30.0;
            segs.push(LineSegment {
                x1: u,
                y1: v,
                x2: u + t.x,
                y2: v + t.y,
            });
        }
        let guide_cv = down(4.0, 5.0);
        let r =
            refine_with_guide(&segs, &c, &g_of(&guide_cv), &RefineSettings::default(), 1).unwrap();
        let d = output_to_cv(&r.g_cam);
        let roll = d.x.atan2(d.y).to_degrees();
        let pitch = d.z.asin().to_degrees();
        assert!((roll - 10.0).abs() < 0.5, "roll {roll}");
        assert!((pitch - 5.0).abs() < 1.5, "pitch {pitch}");
        // The posterior is wide along the unobserved pitch.
        assert!(r.sigma_deg > 1.0, "{r:?}");
    }

    #[test]
    fn no_answer_outside_the_cone_and_bad_input_is_an_error() {
        let c = cam();
        let mut rng = SimRng::new(9, 0);
        let truth = down(0.0, 0.0);
        let segs = segments_towards(&truth, &c, 30, &mut rng);
        // The guide 40° away in roll: nothing in its 15° cone.
        let far = g_of(&down(40.0, 0.0));
        assert!(matches!(
            refine_with_guide(&segs, &c, &far, &RefineSettings::default(), 0),
            Err(VpError::NotEnoughLines { .. } | VpError::NoVanishingPoint { .. })
        ));
        // Too few lines.
        assert!(matches!(
            refine_with_guide(&segs[..3], &c, &g_of(&truth), &RefineSettings::default(), 0),
            Err(VpError::NotEnoughLines { .. })
        ));
        for bad in [Vector3::zeros(), Vector3::new(f64::NAN, 0.0, -1.0)] {
            assert!(matches!(
                refine_with_guide(&segs, &c, &bad, &RefineSettings::default(), 0),
                Err(VpError::Settings(_))
            ));
        }
        let s = RefineSettings {
            guide_sigma_deg: 0.0,
            ..RefineSettings::default()
        };
        assert!(matches!(
            refine_with_guide(&segs, &c, &g_of(&truth), &s, 0),
            Err(VpError::Settings(_))
        ));
        let s = RefineSettings {
            cone_deg: 95.0,
            ..RefineSettings::default()
        };
        assert!(matches!(
            refine_with_guide(&segs, &c, &g_of(&truth), &s, 0),
            Err(VpError::Settings(_))
        ));
    }
}
