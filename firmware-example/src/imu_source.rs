//! The IMU stream the example feeds to the simulated MPU-6050.
use gravcal_nostd::nalgebra::{UnitQuaternion, Vector3};

/// One IMU sample for the example: time (s), gyro (rad/s), accelerometer (m/s²), body frame.
pub struct ImuIn {
    /// Time, s.
    pub t_s: f64,
    /// Gyro, rad/s.
    pub gyro_rad_s: Vector3<f32>,
    /// Specific force, m/s².
    pub accel_m_s2: Vector3<f32>,
}

/// TEMPORARY stand-in for `gravcal_nostd::sim` until it lands on main: a constant-rate
/// rotation about a tilted axis at 200 Hz, exact gyro and accelerometer, no noise.
pub fn imu_samples(_seed: u32, duration_s: f32) -> impl Iterator<Item = ImuIn> {
    let n = (duration_s * 200.0) as usize;
    let w = Vector3::new(0.3f32, -0.2, 0.1);
    (0..n).map(move |i| {
        let t = i as f32 / 200.0;
        let q = UnitQuaternion::from_scaled_axis(w * t);
        ImuIn {
            t_s: i as f64 / 200.0,
            gyro_rad_s: w,
            accel_m_s2: q.inverse_transform_vector(&Vector3::new(0.0, 0.0, 9.80665)),
        }
    })
}
