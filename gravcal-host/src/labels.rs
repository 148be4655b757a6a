//! Gravity labels (paper section 3.2): the true gravity direction in the camera frame.
//!
//! With the camera orientation as the rotation CV camera frame → Z-up world (what every reader
//! in [`crate::recording`] produces), `g_cv = R_wcᵀ (0, 0, −1)`, then the paper's permutation
//! into the output frame (X right, Y forward, Z up): `(gx, gy, gz) → (gx, gz, −gy)`.
//! For an ARKit recording this is exactly the paper's `g_c = R_cw (0, −1, 0)` in the Y-up world,
//! because the readers have already rotated the world to Z up and the camera to the CV frame.
use gravcal_nostd::nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// The CV camera frame (X right, Y down, Z forward) → the output camera frame (X right,
/// Y forward, Z up): `(x, y, z) → (x, z, −y)`, the change [`gravity_label`] makes.
pub const CV_TO_OUTPUT: Rotation3<f64> =
    Rotation3::from_matrix_unchecked(Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0));

/// A direction in the CV camera frame in the output camera frame: `(x, y, z) → (x, z, −y)`
/// ([`CV_TO_OUTPUT`]).
pub fn cv_to_output(d_cv: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(d_cv.x, d_cv.z, -d_cv.y)
}

/// The inverse of [`cv_to_output`]: `(x, y, z) → (x, −z, y)`.
pub fn output_to_cv(g: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(g.x, -g.z, g.y)
}

/// Gravity direction (unit) in the output camera frame for a camera → Z-up world rotation.
pub fn gravity_label(r_world_cam: &UnitQuaternion<f64>) -> Vector3<f64> {
    cv_to_output(&r_world_cam.inverse_transform_vector(&Vector3::new(0.0, 0.0, -1.0)))
}

/// Tilt in degrees of a gravity direction in the output camera frame (see `geometry::tilt_deg`).
pub fn tilt_deg(g_cam: &Vector3<f64>) -> f64 {
    gravcal_nostd::geometry::angle_rad_f64(g_cam, &Vector3::new(0.0, 0.0, -1.0)).to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;
    use gravcal_nostd::nalgebra::{Matrix3, Rotation3};

    #[test]
    fn level_upright_camera_has_upright_gravity() {
        // Camera looking along world +Y (north), level: CV x = world x (east), CV y = world −z
        // (down), CV z = world +y (forward).
        let m = Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0);
        let r = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
        let g = gravity_label(&r);
        assert!((g - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12, "{g}");
        assert!(tilt_deg(&g) < 1e-9);
    }

    #[test]
    fn the_frame_maps_agree_with_the_rotation_and_invert_each_other() {
        let d = Vector3::new(0.3, -0.5, 0.8);
        assert!((cv_to_output(&d) - CV_TO_OUTPUT * d).norm() < 1e-15);
        assert_eq!(output_to_cv(&cv_to_output(&d)), d);
        assert_eq!(cv_to_output(&output_to_cv(&d)), d);
    }
}
