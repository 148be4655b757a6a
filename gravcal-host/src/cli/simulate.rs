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
    /// Motion profile: static, handheld, any-pose, walking, mav-hover, mav-cruise, fpv, mixed, bursts.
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

/// `gravcal simulate`: recordings with images from real panoramas.
#[derive(Args, Debug)]
pub struct SimulateArgs {
    /// Folder of equirectangular panoramas (.hdr, .exr, .jpg, .png); may be repeated.
    #[arg(long = "panoramas", required = true)]
    pub panoramas: Vec<PathBuf>,
    /// Output folder (one sub-folder per recording).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of recordings.
    #[arg(long, default_value_t = 10)]
    pub sessions: usize,
    /// Images per recording (evenly spaced over the session).
    #[arg(long, default_value_t = 100)]
    pub frames: usize,
    /// Seed of every random process.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Motion and logging model: handheld, any-pose, walking, mav, fpv, mixed.
    #[arg(long, default_value = "mixed")]
    pub profile: String,
    /// Output layout.
    #[arg(long, value_enum, default_value = "stray")]
    pub format: FormatArg,
    /// Image width, px.
    #[arg(long, default_value_t = 640)]
    pub width: usize,
    /// Image height, px.
    #[arg(long, default_value_t = 480)]
    pub height: usize,
    /// Camera frame rate of the session, Hz (default: the profile's).
    #[arg(long)]
    pub fps: Option<f64>,
    /// IMU rate, Hz (default: the profile's).
    #[arg(long = "imu-rate")]
    pub imu_rate: Option<f64>,
    /// Session length, s (default: 150 for phone profiles, 60 for drones).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Sub-pixel rays per axis (antialiasing).
    #[arg(long, default_value_t = 2)]
    pub supersample: u32,
    /// Stray layout: write the frames as `rgb.mp4` (HEVC, needs the ffmpeg program) as the
    /// app does, instead of an `rgb/` folder of JPEGs.
    #[arg(long)]
    pub video: bool,
    /// Simulate in the horizontally mirrored world of each panorama (label-exact mirror
    /// augmentation; sessions `<panorama>~mirror-s<seed>`, same scene as the panorama).
    #[arg(long)]
    pub mirror: bool,
    /// Colour augmentation: a random white-balance error per frame (red and blue within ±0.35
    /// stops of green), from its own random stream (the session is otherwise unchanged).
    #[arg(long)]
    pub colour_jitter: bool,
    /// Level each panorama before rendering (`gravcal panorama-level`'s measurement, applied
    /// where it is repeatable and the tilt is at least 0.5°): for 360° photos taken off level,
    /// whose labels would otherwise be off by the tilt. Off by default (the shipped recipes).
    #[arg(long)]
    pub level: bool,
}

/// Recording layouts.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum FormatArg {
    /// Stray Scanner export (rgb/ JPEG frames, odometry.csv, imu.csv, camera_matrix.csv).
    Stray,
    /// EuRoC / ASL folder (mav0/cam0 PNGs, imu0, state_groundtruth_estimate0).
    Euroc,
}

pub fn run_simulate(args: &SimulateArgs) -> Result<(), String> {
    use gravcal_host::panorama::list_panoramas;
    use gravcal_host::recording::Format;
    use gravcal_host::recording_sim::{RecordingSpec, simulate_recordings};

    let mut panos = Vec::new();
    for dir in &args.panoramas {
        let found = list_panoramas(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        if found.is_empty() {
            return Err(format!(
                "{}: no panoramas (.hdr, .jpg, .png) found",
                dir.display()
            ));
        }
        panos.extend(found);
    }
    let spec = RecordingSpec {
        preset: args.profile.parse()?,
        format: match args.format {
            FormatArg::Stray => Format::Stray,
            FormatArg::Euroc => Format::Euroc,
        },
        width: args.width,
        height: args.height,
        frames: args.frames,
        fps: args.fps,
        imu_rate_hz: args.imu_rate,
        duration_s: args.duration,
        supersample: args.supersample,
        video: args.video,
        mirror: args.mirror,
        colour_jitter: args.colour_jitter,
        level: args.level,
    };
    let bar = indicatif::ProgressBar::new(args.sessions as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} sessions {elapsed} {msg}")
            .map_err(|e| e.to_string())?,
    );
    let start = std::time::Instant::now();
    let sim = simulate_recordings(&panos, &args.out, args.sessions, args.seed, &spec, &|o| {
        bar.set_message(o.name.clone());
        bar.inc(1);
    })
    .map_err(|e| e.to_string())?;
    bar.finish_and_clear();
    print_levelling(&sim.levelling);
    let outcomes = sim.sessions;
    let secs = start.elapsed().as_secs_f64();
    let (mut written, mut skipped, mut failed) = (0, 0, 0);
    for o in &outcomes {
        match &o.result {
            Ok(Some(_)) => written += 1,
            Ok(None) => skipped += 1,
            Err(e) => {
                failed += 1;
                eprintln!("{}: failed: {e}", o.name);
            }
        }
    }
    let frames = written * args.frames;
    eprintln!(
        "simulate: {written} recordings written ({frames} frames, {:.1} frames/s), {skipped} already there, {failed} failed, in {}",
        frames as f64 / secs.max(1e-9),
        args.out.display()
    );
    if failed > 0 {
        return Err(format!("{failed} of {} recordings failed", outcomes.len()));
    }
    Ok(())
}

/// One line per panorama of what `--level` did with it.
fn print_levelling(levelling: &[gravcal_host::recording_sim::PanoramaLevelling]) {
    for l in levelling {
        eprintln!(
            "simulate: {} {}",
            l.panorama.display(),
            gravcal_host::panorama_level::verdict(&l.measured)
        );
    }
}
