//! Gate fusion (paper eq. 4-7): the corrected prior, the image estimate and their convex blend.
//!
//! `g_corr = normalize(R_y(δy) R_x(δx) g_prior)` (via [`geometry::apply_correction`]),
//! `g_cam = normalize(τ · g_img + (1 − τ) · g_corr)`. All vectors are in the camera frame the
//! prior was given in (the output frame of [`crate::geometry`] when the caller follows the
//! project's conventions).

use crate::blob::HeadsBlob;
use crate::geometry::{self, UnitVec3, try_normalize};
use crate::heads::{self, Features, HeadsError, HeadsOutput, Scratch};
use core::fmt;

/// The fused estimate and its parts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fused {
    /// Final gravity direction `g = normalize(τ g_img + (1−τ) g_corr)`.
    pub g_cam: UnitVec3,
    /// Residual-corrected prior.
    pub g_corr: UnitVec3,
    /// Image-only estimate.
    pub g_img: UnitVec3,
    /// Gate in `[0, 1]`: 0 trusts `g_corr`, 1 trusts `g_img`.
    pub tau: f32,
    /// Applied pitch offset, radians.
    pub delta_x_rad: f32,
    /// Applied yaw offset, radians.
    pub delta_y_rad: f32,
}

/// Why fusion or a whole estimate failed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FusionError {
    /// The prior (or a delta, or τ) is not finite, so there is no corrected direction.
    NonFinite,
    /// The heads failed.
    Heads(HeadsError),
}

impl fmt::Display for FusionError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FusionError::NonFinite => write!(f, "non-finite prior, delta or gate"),
            FusionError::Heads(e) => write!(f, "heads: {e}"),
        }
    }
}

impl core::error::Error for FusionError {}

impl From<HeadsError> for FusionError {
    fn from(e: HeadsError) -> Self {
        FusionError::Heads(e)
    }
}

/// Fuses the heads' outputs with the prior.
///
/// If the blend has no direction (only when `τ = ½` and `g_img = −g_corr` exactly), the result
/// is `g_corr`: ties go to the corrected prior, as the gate's initialisation does.
pub fn fuse(g_prior: &UnitVec3, h: &HeadsOutput) -> Result<Fused, FusionError> {
    if !h.tau.is_finite() {
        return Err(FusionError::NonFinite);
    }
    let tau = h.tau.clamp(0.0, 1.0);
    let g_corr = geometry::apply_correction(g_prior, h.delta_x_rad, h.delta_y_rad)
        .ok_or(FusionError::NonFinite)?;
    let blend = h.g_img.into_inner() * tau + g_corr.into_inner() * (1.0 - tau);
    let g_cam = try_normalize(&blend).unwrap_or(g_corr);
    Ok(Fused {
        g_cam,
        g_corr,
        g_img: h.g_img,
        tau,
        delta_x_rad: h.delta_x_rad,
        delta_y_rad: h.delta_y_rad,
    })
}

/// Heads then fusion: the whole GravCal estimate from a prior and a feature vector.
pub fn estimate<const C: usize, const H: usize>(
    blob: &HeadsBlob<'_>,
    g_prior: &UnitVec3,
    features: Features<'_>,
    scratch: &mut Scratch<C, H>,
) -> Result<Fused, FusionError> {
    let h = heads::infer(blob, g_prior, features, scratch)?;
    fuse(g_prior, &h)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::angle_deg;
    use nalgebra::{Unit, Vector3};

    fn out(dx: f32, dy: f32, tau: f32, g_img: Vector3<f32>) -> HeadsOutput {
        HeadsOutput {
            delta_x_rad: dx,
            delta_y_rad: dy,
            tau,
            g_img: Unit::new_normalize(g_img),
            corr_logits: [0.0; 3],
            img_raw: [0.0; 3],
        }
    }

    #[test]
    fn gate_extremes_select_each_branch() {
        let g = Unit::new_normalize(Vector3::new(0.0, 1.0, 0.0));
        let img = Vector3::new(1.0, 0.0, 0.0);
        let a = fuse(&g, &out(0.1, -0.2, 0.0, img)).unwrap();
        assert_eq!(a.g_cam, a.g_corr);
        assert_eq!(a.g_corr, geometry::apply_correction(&g, 0.1, -0.2).unwrap());
        let b = fuse(&g, &out(0.1, -0.2, 1.0, img)).unwrap();
        assert!(angle_deg(&b.g_cam, &img) < 1e-5);
        // τ = ½ between orthogonal branches lands halfway.
        let c = fuse(&g, &out(0.0, 0.0, 0.5, img)).unwrap();
        assert!((angle_deg(&c.g_cam, &g) - 45.0).abs() < 1e-4);
    }

    #[test]
    fn antipodal_tie_falls_back_to_the_corrected_prior() {
        let g = Unit::new_normalize(Vector3::new(0.0, 0.0, -1.0));
        let r = fuse(&g, &out(0.0, 0.0, 0.5, Vector3::new(0.0, 0.0, 1.0))).unwrap();
        assert_eq!(r.g_cam, r.g_corr);
        assert!((r.g_cam.norm() - 1.0).abs() < 1e-6);
    }

    #[test]
    fn non_finite_inputs_are_errors() {
        let g = Unit::new_normalize(Vector3::new(0.0, 0.0, -1.0));
        let img = Vector3::new(1.0, 0.0, 0.0);
        assert_eq!(
            fuse(&g, &out(0.0, 0.0, f32::NAN, img)),
            Err(FusionError::NonFinite)
        );
        assert_eq!(
            fuse(&g, &out(f32::NAN, 0.0, 0.1, img)),
            Err(FusionError::NonFinite)
        );
        let bad = Unit::new_unchecked(Vector3::new(f32::NAN, 0.0, 0.0));
        assert_eq!(
            fuse(&bad, &out(0.0, 0.0, 0.1, img)),
            Err(FusionError::NonFinite)
        );
    }
}
