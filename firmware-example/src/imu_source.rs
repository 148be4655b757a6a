//! The IMU stream the example feeds to the simulated MPU-6050: gravcal-nostd's seeded
//! simulator at 200 Hz, on one of two platforms (the `platform` field of `frames.bin`): a phone
//! in the hand (`Handheld`, phone-grade sensor errors; the default build, `models/default`) or a
//! multirotor in cruise (`MavCruise`, MAV-grade sensor errors; the `mav` feature, `models/mav`).
use gravcal_nostd::sim::{ImuSample, ImuSimulator, Profile, SensorModel, SimConfig};

/// The simulated platform of the stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Platform {
    /// A phone in the hand, rear camera.
    Phone,
    /// A multirotor in cruise, forward camera.
    Mav,
}

impl Platform {
    /// The platform of `frames.bin`'s id (the host's `Platform::id`).
    pub fn from_id(id: u32) -> Option<Self> {
        match id {
            0 => Some(Platform::Phone),
            1 => Some(Platform::Mav),
            _ => None,
        }
    }

    /// The platform this binary was built for (its embedded model and assets).
    pub const BUILT: Platform = if cfg!(feature = "mav") {
        Platform::Mav
    } else {
        Platform::Phone
    };

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Platform::Phone => "phone",
            Platform::Mav => "mav",
        }
    }
}

/// Profile, sensor model and rate of the example's stream (the platform, seed and duration
/// come from `frames.bin`). The host's `gravcal_host::firmware_assets` uses the same; the
/// firmware's bit-exact Mahony check fails if they ever differ.
pub fn sim_config(platform: Platform, seed: u32) -> SimConfig {
    let (profile, sensor) = match platform {
        Platform::Phone => (Profile::Handheld, SensorModel::phone()),
        Platform::Mav => (Profile::MavCruise, SensorModel::mav()),
    };
    SimConfig::new(profile, sensor)
        .with_rate_hz(RATE_HZ)
        .with_seed(seed as u64)
}

/// IMU rate of the example, Hz.
pub const RATE_HZ: f64 = 200.0;

/// The first `duration_s · RATE_HZ` samples of the seeded simulator.
pub fn imu_samples(
    platform: Platform,
    seed: u32,
    duration_s: f32,
) -> impl Iterator<Item = ImuSample> {
    let n = (duration_s as f64 * RATE_HZ) as usize;
    ImuSimulator::new(sim_config(platform, seed)).take(n)
}
