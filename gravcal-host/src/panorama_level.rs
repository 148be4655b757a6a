//! How level is a panorama? Every gravity label rendered from a panorama assumes that its
//! zenith is straight up; a 360° photo taken without a tripod or without the camera's zenith
//! correction is tilted by several degrees, and then every label of every view of it is wrong
//! by that angle (an image-only estimator that is exactly right scores the tilt as its error).
//!
//! The check: render [`LevelSettings::views`] perspective views of the panorama at known
//! orientations (twelve yaws at three pitches by default, no noise, no blur), detect their line
//! segments (LSD, as [`crate::vp_estimator`]), turn each segment's interpretation plane into the
//! panorama's world frame, and find the world direction that the most segments' planes contain
//! within [`LevelSettings::cone_deg`] of the zenith (RANSAC over pairs, then least squares on
//! the inliers): the vertical vanishing direction of the whole sphere. Pooling views at every
//! yaw makes it well conditioned, which a single view's vertical vanishing point is not (its
//! pitch hinges on the slight convergence of near-parallel lines). Its angle to the panorama's
//! `+Z` is the tilt; the same fit on the even and the odd yaws separately says how repeatable it
//! is.
//!
//! Frames: the panorama's world is Z up ([`Panorama::sample`]); camera rays in the CV frame
//! (X right, Y down, Z forward). Deterministic given [`LevelSettings::seed`].
use gravcal_nostd::nalgebra::{Matrix3, Rotation3, SymmetricEigen, UnitQuaternion, Vector3};
use gravcal_nostd::sim::SimRng;

use crate::backbone::camera::{Camera, Distortion};
use crate::panorama::Panorama;
use crate::render::{RayTable, RenderSettings, render};
use crate::vp_estimator::{Pinhole, VpSettings, best_plane_intersection, detect_segments, grey_of};

/// Settings of the levelness check; the defaults are documented per field.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LevelSettings {
    /// Side of the square views, pixels. Default 448.
    pub view_px: usize,
    /// Horizontal (= vertical) field of view of the views, degrees. Default 70°.
    pub fov_deg: f64,
    /// Yaws per pitch (evenly spaced over 360°). Default 12.
    pub views: usize,
    /// Pitches of the views, degrees (positive looks up). Default −30°, 0°, +30°.
    pub pitches_deg: [f64; 3],
    /// The vertical is searched within this angle of `+Z`, degrees. Default 20°.
    pub cone_deg: f64,
    /// A segment supports a direction when its interpretation plane passes within this angle of
    /// it, degrees. Default 0.5°.
    pub inlier_deg: f64,
    /// RANSAC hypotheses. Default 4000.
    pub ransac_iterations: usize,
    /// Seed of the RANSAC draws and the renderer's sub-pixel jitter.
    pub seed: u64,
}

impl Default for LevelSettings {
    fn default() -> Self {
        Self {
            view_px: 448,
            fov_deg: 70.0,
            views: 12,
            pitches_deg: [-30.0, 0.0, 30.0],
            cone_deg: 20.0,
            inlier_deg: 0.5,
            ransac_iterations: 4000,
            seed: 1,
        }
    }
}

/// The result for one panorama.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Levelness {
    /// The scene's vertical (unit, up) in the panorama's world frame.
    pub vertical: [f64; 3],
    /// Its angle to the panorama's `+Z`, degrees: the tilt every label of the panorama carries.
    pub tilt_deg: f64,
    /// Azimuth of the tilt (the longitude the vertical leans towards), degrees in (−180, 180].
    pub azimuth_deg: f64,
    /// Segments supporting the vertical, over all views.
    pub inliers: usize,
    /// Segments that could support a direction in the cone.
    pub candidates: usize,
    /// Angle between the fits on the even and on the odd yaws, degrees (`None` where one of
    /// them found no vertical): how repeatable the answer is.
    pub split_half_deg: Option<f64>,
}

/// Why a panorama's levelness could not be measured.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LevelError {
    /// Settings out of range.
    #[error("levelness settings: {0}")]
    Settings(&'static str),
    /// Not enough lines near the vertical in any view (a forest, a sky, a blurry panorama).
    #[error("{name}: {inliers} segments support a vertical, {needed} needed")]
    TooFewLines {
        /// The panorama.
        name: String,
        /// Segments found supporting the best vertical.
        inliers: usize,
        /// The minimum.
        needed: usize,
    },
}

/// Fewest supporting segments for an answer.
pub const MIN_INLIERS: usize = 20;

impl LevelSettings {
    fn validate(&self) -> Result<(), LevelError> {
        if !(32..=4096).contains(&self.view_px) {
            return Err(LevelError::Settings("view_px must be in 32..=4096"));
        }
        if !(self.fov_deg.is_finite() && self.fov_deg > 10.0 && self.fov_deg < 150.0) {
            return Err(LevelError::Settings("fov_deg must be in (10, 150)"));
        }
        if self.views < 2 || self.ransac_iterations == 0 {
            return Err(LevelError::Settings(
                "views ≥ 2 and ransac_iterations ≥ 1 are needed",
            ));
        }
        if !self
            .pitches_deg
            .iter()
            .all(|p| p.is_finite() && p.abs() < 80.0)
        {
            return Err(LevelError::Settings("pitches must be within ±80°"));
        }
        if !(self.cone_deg.is_finite() && self.cone_deg > 0.0 && self.cone_deg < 60.0) {
            return Err(LevelError::Settings("cone_deg must be in (0, 60)"));
        }
        if !(self.inlier_deg.is_finite() && self.inlier_deg > 0.0 && self.inlier_deg < 10.0) {
            return Err(LevelError::Settings("inlier_deg must be in (0, 10)"));
        }
        Ok(())
    }
}

/// Orientation (CV camera → Z-up world) of a view looking at yaw `yaw_deg` and pitch
/// `pitch_deg` (positive up), with no roll.
pub fn view_orientation(yaw_deg: f64, pitch_deg: f64) -> UnitQuaternion<f64> {
    let (sy, cy) = yaw_deg.to_radians().sin_cos();
    let (sp, cp) = pitch_deg.to_radians().sin_cos();
    let forward = Vector3::new(cp * cy, cp * sy, sp);
    let right = Vector3::new(sy, -cy, 0.0);
    let down = forward.cross(&right);
    let m = Matrix3::from_columns(&[right, down, forward]);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
}

/// A segment's interpretation plane in the world frame, with its weight (length, pixels) and
/// the yaw index of its view.
struct WorldSegment {
    normal: Vector3<f64>,
    weight: f64,
    yaw: usize,
}

/// The segments of every view of `pano`, their planes in the world frame.
fn world_segments(pano: &Panorama, s: &LevelSettings) -> Vec<WorldSegment> {
    let n = s.view_px;
    let f = (n as f64 / 2.0) / (s.fov_deg.to_radians() / 2.0).tan();
    let c = (n as f64 - 1.0) / 2.0;
    // `validate` bounds the size and the field of view, so the camera is valid.
    let Ok(camera) = Camera::new(n, n, f, f, c, c, Distortion::None) else {
        return Vec::new();
    };
    let Ok(pin) = Pinhole::new(f, f, c, c) else {
        return Vec::new();
    };
    let mut rng = SimRng::new(s.seed, 0x4c56);
    let table = RayTable::new(&camera, 2, &mut rng);
    let render_settings = RenderSettings {
        blur_steps: 1,
        shot_gain: 0.0,
        read_noise: 0.0,
        ..RenderSettings::default()
    };
    let vp = VpSettings {
        max_segments: 2000,
        ..VpSettings::default()
    };
    let mut out = Vec::new();
    for yaw in 0..s.views {
        for pitch in s.pitches_deg {
            let q = view_orientation(yaw as f64 * 360.0 / s.views as f64, pitch);
            let img = render(
                pano,
                &table,
                &q,
                &Vector3::zeros(),
                &render_settings,
                &mut rng,
            );
            for seg in detect_segments(&grey_of(&img), &vp) {
                let a = pin.ray(seg.x1, seg.y1);
                let b = pin.ray(seg.x2, seg.y2);
                if let Some(nc) = a.cross(&b).try_normalize(1e-15) {
                    out.push(WorldSegment {
                        normal: q * nc,
                        weight: seg.length(),
                        yaw,
                    });
                }
            }
        }
    }
    out
}

/// The vertical supported by the most segment length among `segs` (those with `keep`).
fn fit_vertical(
    segs: &[WorldSegment],
    keep: impl Fn(&WorldSegment) -> bool,
    s: &LevelSettings,
    rng: &mut SimRng,
) -> Option<(Vector3<f64>, usize, usize)> {
    let (sin_cone, cos_cone) = s.cone_deg.to_radians().sin_cos();
    let sin_in = s.inlier_deg.to_radians().sin();
    let z = Vector3::z();
    let cand: Vec<usize> = (0..segs.len())
        .filter(|&i| keep(&segs[i]) && segs[i].normal.dot(&z).abs() <= sin_cone)
        .collect();
    if cand.len() < 2 {
        return None;
    }
    let inliers = |v: &Vector3<f64>| -> Vec<usize> {
        cand.iter()
            .copied()
            .filter(|&i| segs[i].normal.dot(v).abs() < sin_in)
            .collect()
    };
    let score = |idx: &[usize]| idx.iter().map(|&i| segs[i].weight).sum::<f64>();
    let up = |v: Vector3<f64>| if v.z < 0.0 { -v } else { v };
    let mut v = best_plane_intersection(
        |i| segs[i].normal,
        &cand,
        s.ransac_iterations,
        rng,
        |v| Some(up(v)).filter(|v| v.z >= cos_cone),
        |v| score(&inliers(v)),
    )?;
    let mut inl = inliers(&v);
    for _ in 0..5 {
        let mut m = Matrix3::zeros();
        for &i in &inl {
            m += segs[i].normal * segs[i].normal.transpose() * segs[i].weight;
        }
        let eig = SymmetricEigen::try_new(m, 1e-14, 200)?;
        let next = up(eig.eigenvectors.column(eig.eigenvalues.imin()).into_owned());
        let next_inl = inliers(&next);
        if next.z < cos_cone || next_inl.len() < 2 {
            break;
        }
        v = next;
        inl = next_inl;
    }
    Some((v, inl.len(), cand.len()))
}

/// The levelness of `pano` (see the module docs).
pub fn measure(pano: &Panorama, s: &LevelSettings) -> Result<Levelness, LevelError> {
    s.validate()?;
    let segs = world_segments(pano, s);
    let mut rng = SimRng::new(s.seed, 0x4c57);
    let too_few = |inliers| LevelError::TooFewLines {
        name: pano.name.clone(),
        inliers,
        needed: MIN_INLIERS,
    };
    let (v, inliers, candidates) = fit_vertical(&segs, |_| true, s, &mut rng).ok_or(too_few(0))?;
    if inliers < MIN_INLIERS {
        return Err(too_few(inliers));
    }
    let half = |parity: usize, rng: &mut SimRng| {
        fit_vertical(&segs, |w| w.yaw % 2 == parity, s, rng)
            .filter(|&(_, k, _)| k >= MIN_INLIERS / 2)
            .map(|(v, _, _)| v)
    };
    let split_half_deg = match (half(0, &mut rng), half(1, &mut rng)) {
        (Some(a), Some(b)) => Some(a.angle(&b).to_degrees()),
        _ => None,
    };
    Ok(Levelness {
        vertical: [v.x, v.y, v.z],
        tilt_deg: v.z.clamp(-1.0, 1.0).acos().to_degrees(),
        azimuth_deg: v.y.atan2(v.x).to_degrees(),
        inliers,
        candidates,
        split_half_deg,
    })
}

/// Tilts below this are left alone by [`auto_level`], degrees: the spread of the check on
/// panoramas that are level by construction (the HDR collections: ≤ 0.4°).
pub const MIN_CORRECTED_TILT_DEG: f64 = 0.5;

/// Whether a measurement is repeatable enough to correct a panorama by: its split-half
/// difference at most 1° or a quarter of the tilt, whichever is larger.
pub fn is_reliable(l: &Levelness) -> bool {
    l.split_half_deg
        .is_some_and(|d| d <= (l.tilt_deg / 4.0).max(1.0))
}

/// `pano` resampled (bilinear) so that `vertical`, the scene's vertical in its world frame,
/// becomes `+Z`: the panorama a level camera would have taken. A zero or non-finite `vertical`
/// returns a copy.
pub fn leveled(pano: &Panorama, vertical: &Vector3<f64>) -> Panorama {
    let Some(v) = vertical
        .try_normalize(1e-12)
        .filter(|v| v.iter().all(|c| c.is_finite()))
    else {
        return pano.clone();
    };
    let r = UnitQuaternion::rotation_between(&Vector3::z(), &v).unwrap_or_else(|| {
        // Antiparallel: any half turn about a horizontal axis.
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    });
    use rayon::prelude::*;
    let (w, h) = (pano.width, pano.height);
    let rgb: Vec<[f32; 3]> = (0..h)
        .into_par_iter()
        .flat_map_iter(|y| {
            let colat = (y as f64 + 0.5) / h as f64 * std::f64::consts::PI;
            let (sc, cc) = colat.sin_cos();
            (0..w).map(move |x| {
                let lon = ((x as f64 + 0.5) / w as f64 - 0.5) * std::f64::consts::TAU;
                let d = Vector3::new(sc * lon.cos(), sc * lon.sin(), cc);
                pano.sample(&(r * d))
            })
        })
        .collect();
    Panorama {
        name: pano.name.clone(),
        width: w,
        height: h,
        rgb,
        hdr: pano.hdr,
    }
}

/// The vertical to level by, where the measurement [`is_reliable`] and its tilt is at least
/// [`MIN_CORRECTED_TILT_DEG`]; `None`: leave the panorama as it is.
pub fn correction(l: &Levelness) -> Option<Vector3<f64>> {
    (is_reliable(l) && l.tilt_deg >= MIN_CORRECTED_TILT_DEG).then(|| Vector3::from(l.vertical))
}

/// What levelling does with a panorama whose measurement is `m` (or why there is none), in
/// words: `levelled (tilt 5.83°)`, `level already (tilt 0.12° < 0.5°)`, `left as it is: tilt
/// 6.57° not repeatable (split-half 9.37°)` or `left as it is: not measured: <why>`.
pub fn verdict(m: &Result<Levelness, String>) -> String {
    match m {
        Ok(l) if correction(l).is_some() => format!("levelled (tilt {:.2}°)", l.tilt_deg),
        Ok(l) if !is_reliable(l) => format!(
            "left as it is: tilt {:.2}° not repeatable (split-half {})",
            l.tilt_deg,
            l.split_half_deg
                .map_or_else(|| "none".into(), |d| format!("{d:.2}°"))
        ),
        Ok(l) => format!(
            "level already (tilt {:.2}° < {MIN_CORRECTED_TILT_DEG}°)",
            l.tilt_deg
        ),
        Err(e) => format!("left as it is: not measured: {e}"),
    }
}

/// Measures `pano` and levels it where there is a [`correction`]; otherwise returns it
/// unchanged. Also returns the measurement and whether it was applied.
pub fn auto_level(
    pano: Panorama,
    s: &LevelSettings,
) -> (Panorama, Result<Levelness, LevelError>, bool) {
    let m = measure(&pano, s);
    match m.as_ref().ok().and_then(correction) {
        Some(v) => (leveled(&pano, &v), m, true),
        None => (pano, m, false),
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A synthetic panorama of a level room: dark vertical stripes every 15° of longitude
    /// between ±60° of latitude on a light background, rotated by `tilt` about the X axis.
    pub(crate) fn striped(tilt_deg: f64) -> Panorama {
        let (w, h) = (1024usize, 512usize);
        let r = Rotation3::from_axis_angle(&Vector3::x_axis(), tilt_deg.to_radians());
        let mut rgb = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let lon = ((x as f64 + 0.5) / w as f64 - 0.5) * std::f64::consts::TAU;
                let colat = (y as f64 + 0.5) / h as f64 * std::f64::consts::PI;
                let d = Vector3::new(
                    colat.sin() * lon.cos(),
                    colat.sin() * lon.sin(),
                    colat.cos(),
                );
                // The scene's own coordinates: undo the tilt.
                let e = r.inverse() * d;
                let elon = e.y.atan2(e.x).to_degrees();
                let elat = e.z.clamp(-1.0, 1.0).asin().to_degrees();
                let stripe = (elon.rem_euclid(15.0) - 7.5).abs() < 1.0 && elat.abs() < 60.0;
                let v = if stripe { 0.02 } else { 0.6 };
                rgb.push([v; 3]);
            }
        }
        Panorama {
            name: format!("stripes_{tilt_deg}"),
            width: w,
            height: h,
            rgb,
            hdr: false,
        }
    }

    fn fast() -> LevelSettings {
        LevelSettings {
            view_px: 192,
            views: 8,
            ransac_iterations: 500,
            inlier_deg: 1.0,
            ..LevelSettings::default()
        }
    }

    #[test]
    fn the_verdict_says_what_levelling_does() {
        let m = |tilt_deg: f64, split_half_deg: Option<f64>| Levelness {
            vertical: [0.0, 0.0, 1.0],
            tilt_deg,
            azimuth_deg: 0.0,
            inliers: 50,
            candidates: 80,
            split_half_deg,
        };
        assert_eq!(verdict(&Ok(m(5.83, Some(0.4)))), "levelled (tilt 5.83°)");
        assert_eq!(
            verdict(&Ok(m(0.12, Some(0.1)))),
            "level already (tilt 0.12° < 0.5°)"
        );
        assert_eq!(
            verdict(&Ok(m(6.57, Some(9.37)))),
            "left as it is: tilt 6.57° not repeatable (split-half 9.37°)"
        );
        assert_eq!(
            verdict(&Ok(m(3.0, None))),
            "left as it is: tilt 3.00° not repeatable (split-half none)"
        );
        assert_eq!(
            verdict(&Err("too few lines".into())),
            "left as it is: not measured: too few lines"
        );
    }

    #[test]
    fn finds_a_known_tilt_and_a_level_scene() {
        let level = measure(&striped(0.0), &fast()).unwrap();
        assert!(level.tilt_deg < 0.5, "{level:?}");
        let tilted = measure(&striped(8.0), &fast()).unwrap();
        assert!((tilted.tilt_deg - 8.0).abs() < 0.5, "{tilted:?}");
        // Rotating +Z about +X by +8° leans it towards −Y: azimuth −90°.
        assert!((tilted.azimuth_deg + 90.0).abs() < 5.0, "{tilted:?}");
        assert!(tilted.split_half_deg.is_some_and(|d| d < 1.0), "{tilted:?}");
        // Deterministic.
        assert_eq!(tilted, measure(&striped(8.0), &fast()).unwrap());
    }

    #[test]
    fn leveling_a_tilted_panorama_makes_it_level() {
        let (fixed, m, applied) = auto_level(striped(8.0), &fast());
        assert!(applied && (m.unwrap().tilt_deg - 8.0).abs() < 0.5);
        let again = measure(&fixed, &fast()).unwrap();
        assert!(again.tilt_deg < 0.5, "{again:?}");
        // A level one is left as it is.
        let level = striped(0.0);
        let (same, _, applied) = auto_level(level.clone(), &fast());
        assert!(!applied);
        assert_eq!(same.rgb, level.rgb);
        // Unreliable measurements are not applied.
        let l = Levelness {
            vertical: [0.0, 0.0, 1.0],
            tilt_deg: 6.0,
            azimuth_deg: 0.0,
            inliers: 30,
            candidates: 40,
            split_half_deg: Some(3.0),
        };
        assert!(!is_reliable(&l));
        assert!(is_reliable(&Levelness {
            split_half_deg: Some(1.4),
            ..l
        }));
        assert!(!is_reliable(&Levelness {
            split_half_deg: None,
            ..l
        }));
    }

    #[test]
    fn a_featureless_panorama_and_bad_settings_are_errors() {
        let flat = Panorama {
            name: "flat".into(),
            width: 256,
            height: 128,
            rgb: vec![[0.5; 3]; 256 * 128],
            hdr: false,
        };
        assert!(matches!(
            measure(&flat, &fast()),
            Err(LevelError::TooFewLines { .. })
        ));
        let bad = LevelSettings {
            cone_deg: f64::NAN,
            ..fast()
        };
        assert!(matches!(measure(&flat, &bad), Err(LevelError::Settings(_))));
    }

    #[test]
    fn view_orientation_looks_where_asked() {
        let q = view_orientation(90.0, 30.0);
        let fwd = q * Vector3::z();
        assert!((fwd - Vector3::new(0.0, 30f64.to_radians().cos(), 0.5)).norm() < 1e-12);
        // Image "down" has a negative world Z component and no roll: right is horizontal.
        assert!((q * Vector3::y()).z < 0.0);
        assert!((q * Vector3::x()).z.abs() < 1e-12);
    }
}
