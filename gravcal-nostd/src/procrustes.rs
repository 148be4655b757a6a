//! Streaming Orthogonal Procrustes (Kabsch) for the IMU → camera rotation (paper eq. 3):
//!
//! ```text
//! R_imu→cam = argmin_{R ∈ SO(3)} Σ wᵢ ‖g_cam⁽ⁱ⁾ − R g_imu⁽ⁱ⁾‖²
//! ```
//!
//! Sample pairs are folded into a 3×3 cross-covariance `M = Σ w g_cam g_imuᵀ` as they arrive (no
//! buffer), so a whole recording is calibrated in constant memory, on the host or on an MCU.
//! The solution is `R = U diag(1, 1, det(U Vᵀ)) Vᵀ` from the SVD `M = U Σ Vᵀ`; the determinant
//! correction makes it a proper rotation even for noisy or planar data.
//!
//! Observability: a rotation is determined by two non-parallel directions. If every `g_imu` is
//! (nearly) the same direction, the rotation about it is unobservable and [`Procrustes::solve`]
//! reports [`ProcrustesError::Degenerate`] instead of returning an arbitrary answer. The spread
//! of the directions is measured by the second eigenvalue `λ₂` of the scatter `S = Σ w g gᵀ`:
//! for directions split evenly between two axes at angle θ, `λ₂ / Σw = sin²(θ/2)`, so the
//! *spread angle* `2·asin(√(λ₂/Σw))` is reported in degrees and compared with a threshold.
//!
//! Accumulation is in `f64`: a recording has 10⁴–10⁶ pairs and `f32` sums would lose the
//! 0.01° precision the tests ask for. (On an MCU this is soft-float, but it runs once per pair,
//! not in a hot loop.)

use nalgebra::{Matrix3, Rotation3, Vector3};

use crate::geometry::Vec3;

/// Why a Procrustes fit could not be made.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ProcrustesError {
    /// A vector or weight was NaN/infinite, a vector had zero norm, or a weight was negative.
    BadSample,
    /// Fewer pairs than `min_pairs` were added.
    TooFewPairs {
        /// Pairs added so far.
        pairs: u32,
        /// Pairs required.
        required: u32,
    },
    /// The directions do not span enough of S²: one rotation angle is unobservable.
    Degenerate {
        /// Spread angle of the `g_imu` directions, degrees.
        spread_deg: f64,
        /// Spread angle required, degrees.
        required_deg: f64,
    },
    /// The SVD did not converge (only possible with pathological input).
    NoConvergence,
}

impl core::fmt::Display for ProcrustesError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::BadSample => {
                f.write_str("a vector pair or weight is not finite, zero or negative")
            }
            Self::TooFewPairs { pairs, required } => {
                write!(f, "{pairs} vector pairs, at least {required} needed")
            }
            Self::Degenerate {
                spread_deg,
                required_deg,
            } => write!(
                f,
                "the gravity directions are nearly parallel (spread {spread_deg:.2}° < \
                 {required_deg:.2}°): the rotation about them is unobservable"
            ),
            Self::NoConvergence => f.write_str("the SVD did not converge"),
        }
    }
}

impl core::error::Error for ProcrustesError {}

/// Thresholds of [`Procrustes::solve`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProcrustesSettings {
    /// Fewest pairs accepted. Default 3.
    pub min_pairs: u32,
    /// Smallest spread angle of the `g_imu` (and `g_cam`) directions, degrees. Default 5°: below
    /// that, noise of a degree in the vectors turns into tens of degrees about the mean axis.
    pub min_spread_deg: f64,
}

impl Default for ProcrustesSettings {
    fn default() -> Self {
        Self {
            min_pairs: 3,
            min_spread_deg: 5.0,
        }
    }
}

/// A fitted rotation with its quality.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProcrustesFit {
    /// The rotation taking IMU-frame vectors into the camera frame.
    pub r_imu_to_cam: Rotation3<f64>,
    /// Weighted RMS angle between `g_cam` and `R g_imu` over the pairs, degrees.
    pub rms_residual_deg: f64,
    /// Spread angle of the `g_imu` directions, degrees (see the module docs).
    pub spread_deg: f64,
    /// Number of pairs.
    pub pairs: u32,
}

impl ProcrustesFit {
    /// The rotation as an `f32` matrix, for the filters.
    pub fn r_imu_to_cam_f32(&self) -> Matrix3<f32> {
        self.r_imu_to_cam.matrix().cast::<f32>()
    }
}

/// The streaming accumulator: 3 × 3 × 3 `f64` sums and two counters.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Procrustes {
    /// Σ w g_cam g_imuᵀ.
    cross: Matrix3<f64>,
    /// Σ w g_imu g_imuᵀ.
    scatter_imu: Matrix3<f64>,
    /// Σ w g_cam g_camᵀ.
    scatter_cam: Matrix3<f64>,
    weight: f64,
    pairs: u32,
}

impl Procrustes {
    /// An empty accumulator.
    pub fn new() -> Self {
        Self::default()
    }

    /// Number of pairs added.
    pub fn pairs(&self) -> u32 {
        self.pairs
    }

    /// Adds one pair with weight 1. The vectors need not be unit length (they are normalised).
    pub fn add(&mut self, g_cam: &Vec3, g_imu: &Vec3) -> Result<(), ProcrustesError> {
        self.add_weighted(g_cam, g_imu, 1.0)
    }

    /// Adds one pair with weight `w ≥ 0`; a rejected pair leaves the sums untouched.
    pub fn add_weighted(
        &mut self,
        g_cam: &Vec3,
        g_imu: &Vec3,
        w: f64,
    ) -> Result<(), ProcrustesError> {
        let c = unit_f64(g_cam).ok_or(ProcrustesError::BadSample)?;
        let i = unit_f64(g_imu).ok_or(ProcrustesError::BadSample)?;
        if !w.is_finite() || w < 0.0 {
            return Err(ProcrustesError::BadSample);
        }
        self.cross += c * i.transpose() * w;
        self.scatter_imu += i * i.transpose() * w;
        self.scatter_cam += c * c.transpose() * w;
        self.weight += w;
        self.pairs = self.pairs.saturating_add(1);
        Ok(())
    }

    /// Folds another accumulator into this one (e.g. from parallel workers).
    pub fn merge(&mut self, other: &Procrustes) {
        self.cross += other.cross;
        self.scatter_imu += other.scatter_imu;
        self.scatter_cam += other.scatter_cam;
        self.weight += other.weight;
        self.pairs = self.pairs.saturating_add(other.pairs);
    }

    /// Spread angle of the `g_imu` directions so far, degrees (0 if none).
    pub fn spread_deg(&self) -> f64 {
        spread_deg(&self.scatter_imu, self.weight).min(spread_deg(&self.scatter_cam, self.weight))
    }

    /// Solves for `R_imu→cam` with the default thresholds.
    pub fn solve(&self) -> Result<ProcrustesFit, ProcrustesError> {
        self.solve_with(&ProcrustesSettings::default())
    }

    /// Solves for `R_imu→cam`.
    pub fn solve_with(
        &self,
        settings: &ProcrustesSettings,
    ) -> Result<ProcrustesFit, ProcrustesError> {
        if self.pairs < settings.min_pairs.max(2) || self.weight <= 0.0 {
            return Err(ProcrustesError::TooFewPairs {
                pairs: self.pairs,
                required: settings.min_pairs.max(2),
            });
        }
        let spread = self.spread_deg();
        if spread.is_nan() || spread < settings.min_spread_deg {
            return Err(ProcrustesError::Degenerate {
                spread_deg: if spread.is_nan() { 0.0 } else { spread },
                required_deg: settings.min_spread_deg,
            });
        }
        let svd = self
            .cross
            .try_svd(true, true, 1e-14, 200)
            .ok_or(ProcrustesError::NoConvergence)?;
        let (u, v_t) = match (svd.u, svd.v_t) {
            (Some(u), Some(v_t)) => (u, v_t),
            _ => return Err(ProcrustesError::NoConvergence),
        };
        let d = (u * v_t).determinant().signum();
        let r = u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * v_t;
        if r.iter().any(|x| !x.is_finite()) {
            return Err(ProcrustesError::NoConvergence);
        }
        // Σ w ‖c − R i‖² = 2 Σw − 2 tr(Rᵀ M) for unit vectors: the residual, without a buffer.
        let chord2 = ((2.0 * self.weight - 2.0 * (r.transpose() * self.cross).trace())
            / self.weight)
            .max(0.0);
        let rms_residual_deg = (2.0 * libm::asin((libm::sqrt(chord2) / 2.0).min(1.0))).to_degrees();
        Ok(ProcrustesFit {
            r_imu_to_cam: Rotation3::from_matrix_unchecked(r),
            rms_residual_deg,
            spread_deg: spread,
            pairs: self.pairs,
        })
    }
}

fn unit_f64(v: &Vec3) -> Option<Vector3<f64>> {
    let u = crate::geometry::try_normalize(v)?;
    Some(u.into_inner().cast::<f64>().normalize())
}

fn spread_deg(scatter: &Matrix3<f64>, weight: f64) -> f64 {
    if weight <= 0.0 {
        return 0.0;
    }
    let mut ev = scatter.symmetric_eigenvalues();
    let e = ev.as_mut_slice();
    e.sort_unstable_by(|a, b| b.partial_cmp(a).unwrap_or(core::cmp::Ordering::Equal));
    let lambda2 = (e[1] / weight).clamp(0.0, 1.0);
    (2.0 * libm::asin(libm::sqrt(lambda2))).to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    #[test]
    fn exact_pairs_recover_the_rotation() {
        let r = UnitQuaternion::from_euler_angles(0.3_f32, -1.1, 2.0);
        let mut p = Procrustes::new();
        for g in [Vector3::x(), Vector3::y(), Vector3::new(0.3, 0.4, -0.8)] {
            p.add(&(r * g), &g).unwrap();
        }
        let fit = p.solve().unwrap();
        let err = fit
            .r_imu_to_cam
            .cast::<f32>()
            .angle_to(&r.to_rotation_matrix());
        assert!(err.to_degrees() < 1e-3, "{err}");
        assert!(fit.rms_residual_deg < 1e-3);
        assert!((fit.r_imu_to_cam.matrix().determinant() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn parallel_and_too_few_pairs_are_reported() {
        let mut p = Procrustes::new();
        assert!(matches!(
            p.solve(),
            Err(ProcrustesError::TooFewPairs { pairs: 0, .. })
        ));
        for k in 0..100 {
            let e = 1e-3 * (k as f32).sin();
            p.add(&Vector3::new(e, 0.0, 1.0), &Vector3::new(0.0, e, 1.0))
                .unwrap();
        }
        assert!(matches!(p.solve(), Err(ProcrustesError::Degenerate { .. })));
        assert_eq!(
            p.add(&Vector3::zeros(), &Vector3::z()),
            Err(ProcrustesError::BadSample)
        );
        assert_eq!(
            p.add_weighted(&Vector3::z(), &Vector3::z(), -1.0),
            Err(ProcrustesError::BadSample)
        );
        assert_eq!(p.pairs(), 100);
    }

    #[test]
    fn merge_equals_one_stream() {
        let r = UnitQuaternion::from_euler_angles(0.1_f32, 0.2, 0.3);
        let (mut a, mut b, mut all) = (Procrustes::new(), Procrustes::new(), Procrustes::new());
        for k in 0..20 {
            let t = k as f32 * 0.3;
            let g = Vector3::new(t.cos(), t.sin(), 0.5);
            let target = if k % 2 == 0 { &mut a } else { &mut b };
            target.add(&(r * g), &g).unwrap();
            all.add(&(r * g), &g).unwrap();
        }
        a.merge(&b);
        let (fa, fall) = (a.solve().unwrap(), all.solve().unwrap());
        assert!(
            (fa.r_imu_to_cam.matrix() - fall.r_imu_to_cam.matrix())
                .abs()
                .max()
                < 1e-12
        );
    }
}
