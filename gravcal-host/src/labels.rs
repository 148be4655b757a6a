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

/// Gravity direction (unit) in the output camera frame for a camera → Z-up world rotation.
pub fn gravity_label(r_world_cam: &UnitQuaternion<f64>) -> Vector3<f64> {
    let g_cv = r_world_cam.inverse_transform_vector(&Vector3::new(0.0, 0.0, -1.0));
    Vector3::new(g_cv.x, g_cv.z, -g_cv.y)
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
}
