//! `gravcal demo-imu`: the IMU prior on a built-in default, no data needed. Simulates every motion
//! profile, runs the Mahony prior with and without acceleration rejection, scores it against the
//! simulator's truth, and recovers an unknown IMU → camera rotation by streaming Procrustes, as
//! the paper's prior pipeline does per recording (section 3.3).
use clap::Args;
use gravcal_host::imu_csv::{ImuRow, ImuTable};
use gravcal_host::prior::run_prior;
use gravcal_host::prior_eval::{Reference, ReferencedStream, score};
use gravcal_host::stats::ErrorStats;
use gravcal_nostd::geometry::angle_deg;
use gravcal_nostd::mahony::MahonySettings;
use gravcal_nostd::nalgebra::{UnitQuaternion, Vector3};
use gravcal_nostd::procrustes::Procrustes;
use gravcal_nostd::sim::{ImuSample, Profile, SimRng};

use super::simulate::{SensorPreset, simulator};

/// `gravcal demo-imu`.
#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Seconds simulated per profile.
    #[arg(long, default_value_t = 120.0)]
    pub seconds: f64,
    /// IMU rate, Hz.
    #[arg(long, default_value_t = 200.0)]
    pub rate: f64,
    /// Seed of every random process.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

fn to_stream(samples: &[ImuSample]) -> ReferencedStream {
    let rows = samples
        .iter()
        .map(|s| ImuRow {
            t_s: s.t_s,
            gyro_rad_s: s.gyro_rad_s.into(),
            accel_m_s2: s.accel_m_s2.into(),
        })
        .collect();
    let col = |k: usize| samples.iter().map(|s| Some(s.g_body[k] as f64)).collect();
    let extra = vec![
        ("true_g_x".to_string(), col(0)),
        ("true_g_y".to_string(), col(1)),
        ("true_g_z".to_string(), col(2)),
    ];
    ReferencedStream {
        table: ImuTable {
            rows,
            extra,
            skipped: Default::default(),
        },
        reference: Some(Reference::TrueGravity),
    }
}

pub fn run(args: &DemoArgs) -> Result<(), String> {
    if !(args.seconds.is_finite() && args.seconds >= 5.0 && args.seconds <= 3600.0) {
        return Err(format!(
            "--seconds must be in [5, 3600], got {}",
            args.seconds
        ));
    }
    let default = MahonySettings::default();
    let reject = MahonySettings {
        accel_rejection_deg: 20.0,
        ..default
    };
    println!(
        "GravCal demo: Mahony gravity prior on simulated IMU streams ({} s per profile at {} Hz, seed {})",
        args.seconds, args.rate, args.seed
    );
    println!("gravity error in the IMU body frame, degrees");
    println!(
        "{:<11} {:<9} | {:>7} {:>7} {:>7} {:>7} | {:>7} {:>7} {:>7} {:>7}",
        "profile", "sensor", "mean", "median", "p95", "max", "mean", "median", "p95", "max"
    );
    println!(
        "{:<21} | {:^31} | {:^31}",
        "", "default (no rejection)", "rejection 20°"
    );
    let n = (args.seconds * args.rate) as usize;
    let mut handheld = None;
    for name in [
        "static",
        "handheld",
        "walking",
        "mixed",
        "bursts",
        "mav-hover",
        "mav-cruise",
        "fpv",
    ] {
        let profile = Profile::from_name(name).ok_or("profile table out of date")?;
        let preset = SensorPreset::for_profile(&profile);
        let samples: Vec<ImuSample> = simulator(profile, preset, args.rate, args.seed)?
            .take(n)
            .collect();
        let stream = to_stream(&samples);
        let cells: Vec<String> = [default, reject]
            .iter()
            .map(|s| {
                let sc = score(&stream, &run_prior(&stream.table, *s))
                    .unwrap_or_default()
                    .ours;
                format!(
                    "{:7.2} {:7.2} {:7.2} {:7.2}",
                    sc.mean, sc.median, sc.p95, sc.max
                )
            })
            .collect();
        println!(
            "{name:<11} {:<9} | {} | {}",
            format!("{preset:?}"),
            cells[0],
            cells[1]
        );
        if name == "handheld" {
            handheld = Some((samples, stream));
        }
    }

    // Procrustes: an unknown, constant IMU → camera rotation, recovered from 30 Hz frames.
    let (samples, stream) = handheld.ok_or("no handheld run")?;
    let mut rng = SimRng::new(args.seed, 99);
    let r_true: UnitQuaternion<f32> = rng.rotation().cast();
    let prior = run_prior(&stream.table, default);
    let step = (args.rate / 30.0).round().max(1.0) as usize;
    let mut p = Procrustes::new();
    let mut frames = Vec::new();
    for row in prior.rows.iter().filter(|r| r.index % step == 0) {
        let g_cam_true = r_true * samples[row.index].g_body.into_inner();
        let g_imu = Vector3::from(row.g_body);
        p.add(&g_cam_true, &g_imu).map_err(|e| e.to_string())?;
        frames.push((g_cam_true, g_imu));
    }
    let fit = p.solve().map_err(|e| format!("Procrustes: {e}"))?;
    let r_est = UnitQuaternion::from_rotation_matrix(&fit.r_imu_to_cam).cast::<f32>();
    let cam_err: Vec<f64> = frames
        .iter()
        .map(|(c, i)| angle_deg(c, &(r_est * i)) as f64)
        .collect();
    let s = ErrorStats::of(&cam_err);
    println!(
        "\nIMU → camera rotation from {} handheld frames (streaming Procrustes): error {:.3}°, \
         direction spread {:.1}°, RMS residual {:.2}°",
        fit.pairs,
        r_est.angle_to(&r_true).to_degrees(),
        fit.spread_deg,
        fit.rms_residual_deg
    );
    println!(
        "prior in the camera frame: mean {:.2}°, median {:.2}°, p95 {:.2}° — this is what the image \
         branch of GravCal corrects",
        s.mean, s.median, s.p95
    );
    Ok(())
}
