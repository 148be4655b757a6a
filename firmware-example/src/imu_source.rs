//! The IMU stream the example feeds to the simulated MPU-6050: gravcal-nostd's seeded
//! simulator (handheld phone motion, phone-grade sensor errors, 200 Hz).
use gravcal_nostd::sim::{ImuSample, ImuSimulator, Profile, SensorModel, SimConfig};

/// Profile, sensor model and rate of the example's stream (the seed and duration come from
/// `frames.bin`). The host's `gravcal_host::firmware_assets` uses the same; the firmware's
/// bit-exact Mahony check fails if they ever differ.
pub fn sim_config(seed: u32) -> SimConfig {
    SimConfig::new(Profile::Handheld, SensorModel::phone())
        .with_rate_hz(RATE_HZ)
        .with_seed(seed as u64)
}

/// IMU rate of the example, Hz.
pub const RATE_HZ: f64 = 200.0;

/// The first `duration_s · RATE_HZ` samples of the seeded simulator.
pub fn imu_samples(seed: u32, duration_s: f32) -> impl Iterator<Item = ImuSample> {
    let n = (duration_s as f64 * RATE_HZ) as usize;
    ImuSimulator::new(sim_config(seed)).take(n)
}
