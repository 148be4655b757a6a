//! `gravcal simulate-imu`.
use std::path::PathBuf;

use clap::{Args, ValueEnum};
use gravcal_host::imu_csv::write_sim_csv;
use gravcal_nostd::sim::{ImuSimulator, Profile, SensorModel, SimConfig};

/// Sensor presets of the simulator.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum SensorPreset {
    /// Perfect sensor: no noise, bias or other errors.
    Ideal,
    /// Smartphone MEMS IMU (BMI160 class).
    Phone,
    /// Flight-controller IMU (ICM-42688-P class) with motor vibration.
    Mav,
    /// Tactical MEMS IMU (ADIS16448, as in EuRoC).
    Adis16448,
}

impl SensorPreset {
    /// The preset's model.
    pub fn model(self) -> SensorModel {
        match self {
            Self::Ideal => SensorModel::ideal(),
            Self::Phone => SensorModel::phone(),
            Self::Mav => SensorModel::mav(),
            Self::Adis16448 => SensorModel::adis16448(),
        }
    }

    /// The natural sensor for a motion profile.
    pub fn for_profile(p: &Profile) -> Self {
        match p {
            Profile::MavHover | Profile::MavCruise | Profile::Fpv => Self::Mav,
            _ => Self::Phone,
        }
    }
}

/// `gravcal simulate-imu`: write a simulated IMU stream with its truth.
#[derive(Args, Debug)]
pub struct SimulateImuArgs {
    /// Motion profile: static, handheld, walking, mav-hover, mav-cruise, fpv, mixed, bursts.
    #[arg(long, default_value = "handheld")]
    pub profile: String,
    /// Duration, seconds.
    #[arg(long, default_value_t = 60.0)]
    pub seconds: f64,
    /// Sample rate, Hz.
    #[arg(long, default_value_t = 200.0)]
    pub rate: f64,
    /// Seed of every random process of the simulation.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Sensor preset (default: mav for mav-*/fpv profiles, phone otherwise).
    #[arg(long, value_enum)]
    pub sensor: Option<SensorPreset>,
    /// Output CSV.
    #[arg(long)]
    pub out: PathBuf,
}

/// Parses a profile name with a helpful error.
pub fn parse_profile(name: &str) -> Result<Profile, String> {
    Profile::from_name(name).ok_or_else(|| {
        format!(
            "unknown profile `{name}`; expected one of: {}",
            Profile::NAMES.join(", ")
        )
    })
}

/// Builds a validated simulator.
pub fn simulator(
    profile: Profile,
    sensor: SensorPreset,
    rate: f64,
    seed: u64,
) -> Result<ImuSimulator, String> {
    let config = SimConfig::new(profile, sensor.model())
        .with_rate_hz(rate)
        .with_seed(seed);
    ImuSimulator::try_new(config).map_err(|e| format!("invalid simulation settings: {e}"))
}

pub fn run(args: &SimulateImuArgs) -> Result<(), String> {
    let profile = parse_profile(&args.profile)?;
    if !(args.seconds.is_finite() && args.seconds > 0.0 && args.seconds <= 86_400.0) {
        return Err(format!(
            "--seconds must be in (0, 86400], got {}",
            args.seconds
        ));
    }
    let sensor = args
        .sensor
        .unwrap_or_else(|| SensorPreset::for_profile(&profile));
    let sim = simulator(profile, sensor, args.rate, args.seed)?;
    let n = (args.seconds * args.rate).round() as usize;
    let written = write_sim_csv(&args.out, sim.take(n))
        .map_err(|e| format!("{}: {e}", args.out.display()))?;
    eprintln!(
        "wrote {written} samples ({} s of {} at {} Hz, {sensor:?} sensor, seed {}) to {}",
        args.seconds,
        profile.name(),
        args.rate,
        args.seed,
        args.out.display()
    );
    Ok(())
}
