//! Geometry on S² and the rotations GravCal uses.
//!
//! # Frames (see `DESIGN.md`, "Conventions")
//! - **CV camera frame** (`*_cv`): X right, Y down, Z forward (OpenCV, the paper's camera frame).
//! - **Output camera frame** (`g_cam`, the paper's "EuRoC" output convention): X right,
//!   Y forward, Z up, reached from the CV frame by `(gx, gy, gz) → (gx, gz, −gy)`
//!   ([`cv_to_output`]).
//! - **World frame** of the filter: Z up. Gravity there is `(0, 0, −1)`.
//! - **IMU body frame** (`g_imu`): whatever the sensor's axes are.
//!
//! All gravity vectors here are *directions* (unit length), never m/s².
//!
//! # Tilt
//! The paper writes tilt as `arccos(g_z)` but mixes frames. Here tilt is defined once: the angle
//! between `g_cam` and the gravity of a level camera held upright (landscape), which is
//! [`UPRIGHT_G_CAM`] = `(0, 0, −1)` in the output frame (`(0, 1, 0)` in the CV frame).
//! The *Assume Upright* baseline predicts exactly that vector.

use nalgebra::{Matrix3, Quaternion, Unit, UnitQuaternion, Vector3};

/// A 3-vector of `f32`.
pub type Vec3 = Vector3<f32>;
/// A unit 3-vector: a point on S².
pub type UnitVec3 = Unit<Vector3<f32>>;

/// Gravity of a level camera held upright (landscape), in the output camera frame.
pub const UPRIGHT_G_CAM: Vec3 = Vector3::new(0.0, 0.0, -1.0);

/// Norm below which a vector is treated as having no direction.
pub const MIN_NORM: f32 = 1e-12;

/// Normalizes `v`, or `None` if it is not finite or too short to have a direction.
///
/// Robust to large finite components: the vector is scaled by its largest component before the
/// norm is taken, so `(1e30, 1e30, 0)` normalizes instead of overflowing to infinity.
pub fn try_normalize(v: &Vec3) -> Option<UnitVec3> {
    if !(v.x.is_finite() && v.y.is_finite() && v.z.is_finite()) {
        return None;
    }
    let m = v.x.abs().max(v.y.abs()).max(v.z.abs());
    if m <= MIN_NORM {
        return None;
    }
    let s = v / m;
    let n = s.norm();
    if !n.is_finite() || n <= 0.0 {
        return None;
    }
    Some(Unit::new_unchecked(s / n))
}

/// Angle between two vectors in radians, in `[0, π]`, computed as `atan2(|a×b|, a·b)`.
///
/// Unlike `acos(a·b)` this keeps full precision near 0 and π and needs no clamping. Inputs need
/// not be unit length: each is first scaled by its largest component, so huge finite vectors
/// (1e30) do not overflow the cross product's norm. Returns NaN only if an input is
/// non-finite; 0 if one is zero.
pub fn angle_rad(a: &Vec3, b: &Vec3) -> f32 {
    let scaled = |v: &Vec3| {
        let m = v.amax();
        if m > 0.0 && m.is_finite() { v / m } else { *v }
    };
    let (a, b) = (scaled(a), scaled(b));
    libm::atan2f(a.cross(&b).norm(), a.dot(&b))
}

/// Angle between two vectors in degrees, in `[0, 180]`. See [`angle_rad`].
pub fn angle_deg(a: &Vec3, b: &Vec3) -> f32 {
    angle_rad(a, b).to_degrees()
}

/// Same as [`angle_rad`] in `f64`, for evaluation code that accumulates many errors.
pub fn angle_rad_f64(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    libm::atan2(a.cross(b).norm(), a.dot(b))
}

/// Rotation about X by `angle` radians (the paper's `R_x`, pitch offset).
pub fn rot_x(angle: f32) -> Matrix3<f32> {
    let (s, c) = libm::sincosf(angle);
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}

/// Rotation about Y by `angle` radians (the paper's `R_y`, yaw offset).
pub fn rot_y(angle: f32) -> Matrix3<f32> {
    let (s, c) = libm::sincosf(angle);
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

/// The paper's residual correction (eq. 4): `normalize(R_y(δy) R_x(δx) g_prior)`.
///
/// Angles in radians. `None` if the result has no direction (non-finite input).
pub fn apply_correction(g_prior: &Vec3, delta_x: f32, delta_y: f32) -> Option<UnitVec3> {
    try_normalize(&(rot_y(delta_y) * (rot_x(delta_x) * g_prior)))
}

/// Tilt in radians: angle between `g_cam` (output frame) and [`UPRIGHT_G_CAM`].
pub fn tilt_rad(g_cam: &Vec3) -> f32 {
    angle_rad(g_cam, &UPRIGHT_G_CAM)
}

/// Tilt in degrees, in `[0, 180]`. See [`tilt_rad`].
pub fn tilt_deg(g_cam: &Vec3) -> f32 {
    tilt_rad(g_cam).to_degrees()
}

/// CV camera frame (X right, Y down, Z forward) → output frame (X right, Y forward, Z up):
/// `(gx, gy, gz) → (gx, gz, −gy)`.
pub fn cv_to_output(v_cv: &Vec3) -> Vec3 {
    Vector3::new(v_cv.x, v_cv.z, -v_cv.y)
}

/// Output frame → CV camera frame, the inverse of [`cv_to_output`]: `(x, y, z) → (x, −z, y)`.
pub fn output_to_cv(v_out: &Vec3) -> Vec3 {
    Vector3::new(v_out.x, -v_out.z, v_out.y)
}

/// The rotation matrix of [`cv_to_output`], for composing with other rotations.
pub fn cv_to_output_matrix() -> Matrix3<f32> {
    Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0)
}

/// A unit quaternion from `(w, x, y, z)` components, normalized; `None` if not finite or zero.
pub fn quat_from_wxyz(w: f32, x: f32, y: f32, z: f32) -> Option<UnitQuaternion<f32>> {
    let q = Quaternion::new(w, x, y, z);
    let n = q.norm();
    if !n.is_finite() || n <= MIN_NORM {
        return None;
    }
    Some(UnitQuaternion::new_unchecked(q / n))
}

/// `(w, x, y, z)` components of a unit quaternion.
pub fn quat_to_wxyz(q: &UnitQuaternion<f32>) -> [f32; 4] {
    [q.w, q.i, q.j, q.k]
}

/// Rotation matrix of a unit quaternion.
pub fn quat_to_matrix(q: &UnitQuaternion<f32>) -> Matrix3<f32> {
    q.to_rotation_matrix().into_inner()
}

/// Unit quaternion of a rotation matrix; `None` if `m` is not finite or far from a rotation
/// (orthonormality error above `1e-3`).
pub fn matrix_to_quat(m: &Matrix3<f32>) -> Option<UnitQuaternion<f32>> {
    if m.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let err = (m.transpose() * m - Matrix3::identity()).abs().max();
    if err > 1e-3 || m.determinant() < 0.0 {
        return None;
    }
    // Closed form (Shepperd), then renormalized. nalgebra's iterative `from_matrix` starts at
    // the identity and does not move for a rotation of exactly 180° (found by the property
    // tests: `(w, x, y, z) = (0, 0, 1, 0)` came back as the identity).
    let r = nalgebra::Rotation3::from_matrix_unchecked(*m);
    let q = UnitQuaternion::from_rotation_matrix(&r).into_inner();
    let n = q.norm();
    (n.is_finite() && n > MIN_NORM).then(|| UnitQuaternion::new_unchecked(q / n))
}

/// The "up" direction (world +Z) expressed in the body frame of `q_body_to_world`: `Rᵀ e_z`.
pub fn up_in_body(q_body_to_world: &UnitQuaternion<f32>) -> Vec3 {
    q_body_to_world.inverse_transform_vector(&Vector3::z())
}

/// The gravity direction (world −Z) in the body frame of `q_body_to_world`: `−Rᵀ e_z`.
pub fn gravity_in_body(q_body_to_world: &UnitQuaternion<f32>) -> UnitVec3 {
    Unit::new_normalize(-up_in_body(q_body_to_world))
}

/// The attitude `q_body_to_world` re-tilted so that its gravity direction in the body frame
/// becomes `g_body` (any length), by the smallest rotation of the body: the heading changes only
/// as much as the tilt change forces. This is how a corrected gravity (GravCal's `g_cam`, taken
/// back to the IMU frame) becomes a corrected attitude, e.g. for a flight controller's
/// telemetry. `None` when `g_body` has no direction or points almost exactly opposite to the
/// attitude's own gravity (within about 0.04°: the smallest rotation is then not unique).
///
/// `Δ` (body frame) takes the old gravity onto the new one, `Δ g_old = g_new`; then
/// `R' = R Δᵀ` gives `R'ᵀ (−e_z) = Δ Rᵀ (−e_z) = g_new`. `Δ` comes from the half-way formula
/// `normalize(1 + a·b, a × b)`, which, unlike an `acos`-based angle, stays accurate for the
/// hundredths of a degree a fusion step usually moves.
pub fn with_gravity(
    q_body_to_world: &UnitQuaternion<f32>,
    g_body: &Vec3,
) -> Option<UnitQuaternion<f32>> {
    let b = try_normalize(g_body)?.into_inner();
    let a = gravity_in_body(q_body_to_world).into_inner();
    let w = 1.0 + a.dot(&b);
    if w <= 2e-7 {
        return None;
    }
    let v = a.cross(&b);
    let delta = quat_from_wxyz(w, v.x, v.y, v.z)?;
    Some(q_body_to_world * delta.inverse())
}

/// Whether `r` is a proper rotation (orthonormal, determinant +1) within `tol`.
pub fn is_rotation(r: &Matrix3<f32>, tol: f32) -> bool {
    r.iter().all(|v| v.is_finite())
        && (r.transpose() * r - Matrix3::identity()).abs().max() <= tol
        && (r.determinant() - 1.0).abs() <= tol
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::f32::consts::PI;

    #[test]
    fn with_gravity_keeps_heading_and_resolves_hundredths_of_a_degree() {
        // Level, heading 30° about world Z.
        let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 30f32.to_radians());
        assert_eq!(with_gravity(&q, &Vector3::new(0.0, 0.0, -1.0)), Some(q));
        // A 0.02° tilt about body X: the result's gravity is that direction, the heading
        // (yaw of the body X axis in the world) unchanged.
        let t = 0.02f32.to_radians();
        let g = Vector3::new(0.0, libm::sinf(t), -libm::cosf(t));
        let q2 = with_gravity(&q, &g).unwrap();
        assert!(angle_rad(&gravity_in_body(&q2), &g) < 2e-6);
        assert!((q.angle_to(&q2) - t).abs() < 2e-6, "{}", q.angle_to(&q2));
        let x_world = q2 * Vector3::x();
        let yaw = libm::atan2f(x_world.y, x_world.x).to_degrees();
        assert!((yaw - 30.0).abs() < 1e-3, "{yaw}");
        // No direction, or exactly upside down: no unique answer.
        assert_eq!(with_gravity(&q, &Vector3::zeros()), None);
        assert_eq!(with_gravity(&q, &Vector3::new(0.0, 0.0, 1.0)), None);
    }

    #[test]
    fn angle_is_precise_near_zero_and_pi() {
        let a = Vector3::new(1.0, 0.0, 0.0);
        let b = Vector3::new(1.0, 1e-6, 0.0);
        assert!((angle_rad(&a, &b) - 1e-6).abs() < 1e-9);
        let c = Vector3::new(-1.0, 1e-6, 0.0);
        assert!((angle_rad(&a, &c) - (PI - 1e-6)).abs() < 1e-6);
        assert_eq!(angle_deg(&a, &a), 0.0);
    }

    #[test]
    fn correction_rotates_as_the_paper_says() {
        // R_x(90°) takes +Y to +Z; R_y(90°) takes +Z to +X.
        let g = Vector3::new(0.0, 1.0, 0.0);
        let c = apply_correction(&g, PI / 2.0, 0.0).unwrap();
        assert!((c.into_inner() - Vector3::z()).norm() < 1e-6);
        let d = apply_correction(&g, PI / 2.0, PI / 2.0).unwrap();
        assert!((d.into_inner() - Vector3::x()).norm() < 1e-6);
        assert!(apply_correction(&Vector3::new(f32::NAN, 0.0, 0.0), 0.1, 0.1).is_none());
    }

    #[test]
    fn permutation_round_trips_and_upright_has_zero_tilt() {
        let v = Vector3::new(0.1, -0.7, 0.3);
        assert_eq!(output_to_cv(&cv_to_output(&v)), v);
        assert_eq!(cv_to_output_matrix() * v, cv_to_output(&v));
        // A level upright camera in CV coordinates sees gravity along +Y (down).
        let g_cv = Vector3::new(0.0, 1.0, 0.0);
        assert_eq!(cv_to_output(&g_cv), UPRIGHT_G_CAM);
        assert_eq!(tilt_deg(&UPRIGHT_G_CAM), 0.0);
        // Camera looking straight down: gravity along +Z (forward) in CV → 90° tilt.
        let down = cv_to_output(&Vector3::new(0.0, 0.0, 1.0));
        assert!((tilt_deg(&down) - 90.0).abs() < 1e-4);
        // Upside down: 180°.
        assert!((tilt_deg(&-UPRIGHT_G_CAM) - 180.0).abs() < 1e-4);
    }

    #[test]
    fn normalize_handles_hostile_vectors() {
        assert!(try_normalize(&Vector3::zeros()).is_none());
        assert!(try_normalize(&Vector3::new(f32::INFINITY, 0.0, 0.0)).is_none());
        let big = try_normalize(&Vector3::new(3e38, 3e38, 0.0)).unwrap();
        assert!((big.norm() - 1.0).abs() < 1e-6);
        let tiny = try_normalize(&Vector3::new(1e-10, 0.0, 0.0)).unwrap();
        assert!((tiny.x - 1.0).abs() < 1e-6);
    }

    #[test]
    fn angle_of_huge_vectors_is_finite() {
        // Regression (property tests): |a × b| overflowed f32 for 1e29-sized inputs → NaN.
        let a = Vector3::new(9.979732, 0.0, -6.0261946);
        let b = Vector3::new(4.870343e29, 0.0, 0.0);
        let d = angle_deg(&a, &b);
        assert!((d - 31.13).abs() < 0.01, "{d}");
        assert_eq!(angle_deg(&a, &Vector3::zeros()), 0.0);
        assert!(angle_deg(&a, &Vector3::new(f32::NAN, 0.0, 0.0)).is_nan());
    }

    #[test]
    fn half_turn_matrix_gives_a_half_turn_quaternion() {
        // Regression (property tests): the iterative solver returned the identity for 180°.
        let q = quat_from_wxyz(0.0, 0.0, 2.3103967, 0.0).unwrap();
        let q2 = matrix_to_quat(&quat_to_matrix(&q)).unwrap();
        assert!(q.angle_to(&q2) < 1e-4, "{}", q.angle_to(&q2));
        assert!((q2.angle() - core::f32::consts::PI).abs() < 1e-4);
    }

    #[test]
    fn quaternion_helpers_agree() {
        let q = quat_from_wxyz(0.9, 0.1, -0.3, 0.2).unwrap();
        let m = quat_to_matrix(&q);
        assert!(is_rotation(&m, 1e-5));
        let q2 = matrix_to_quat(&m).unwrap();
        assert!(q.angle_to(&q2) < 1e-3);
        assert!(quat_from_wxyz(0.0, 0.0, 0.0, 0.0).is_none());
        assert!(matrix_to_quat(&(m * 2.0)).is_none());
        let g = gravity_in_body(&UnitQuaternion::identity());
        assert_eq!(g.into_inner(), Vector3::new(0.0, 0.0, -1.0));
    }
}
