//! `gravcal prior` and `gravcal tune-prior`.
use std::path::{Path, PathBuf};

use clap::Args;
use gravcal_host::prior::{run_prior, write_prior_csv};
use gravcal_host::prior_eval::{PriorScore, read_with_reference, score};
use gravcal_nostd::mahony::MahonySettings;

/// Filter settings on the command line (defaults: [`MahonySettings::default`]).
#[derive(Args, Clone, Debug)]
pub struct FilterArgs {
    /// Proportional gain k_P (rad/s per rad of error).
    #[arg(long)]
    pub kp: Option<f32>,
    /// Integral gain k_I (bias estimation; 0 disables it).
    #[arg(long)]
    pub ki: Option<f32>,
    /// Acceleration-rejection threshold in degrees (0 disables rejection).
    #[arg(long = "reject-deg")]
    pub reject_deg: Option<f32>,
    /// Net rejection time after which the accelerometer is trusted again, seconds.
    #[arg(long = "recovery-s")]
    pub recovery_s: Option<f32>,
    /// Time constant of the world-frame low-pass used by the rejection test, seconds.
    #[arg(long = "reject-lpf-s")]
    pub reject_lpf_s: Option<f32>,
}

impl FilterArgs {
    /// The settings, validated.
    pub fn settings(&self) -> Result<MahonySettings, String> {
        let d = MahonySettings::default();
        let s = MahonySettings {
            kp: self.kp.unwrap_or(d.kp),
            ki: self.ki.unwrap_or(d.ki),
            accel_rejection_deg: self.reject_deg.unwrap_or(d.accel_rejection_deg),
            recovery_timeout_s: self.recovery_s.unwrap_or(d.recovery_timeout_s),
            rejection_lpf_s: self.reject_lpf_s.unwrap_or(d.rejection_lpf_s),
            ..d
        };
        s.validate()
            .map_err(|_| format!("invalid filter settings (gains and times must be finite and ≥ 0, reject-deg ≤ 180): {s:?}"))?;
        Ok(s)
    }
}

/// `gravcal prior`: run the Mahony filter over an IMU CSV.
#[derive(Args, Debug)]
pub struct PriorArgs {
    /// Input CSV with t_s, gyr_x..z (rad/s), acc_x..z (m/s²); other columns are ignored.
    #[arg(long)]
    pub imu: PathBuf,
    /// Output CSV: t_s,qw,qx,qy,qz,g_x,g_y,g_z,bias_x,bias_y,bias_z,nongravity_ratio,flags.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub filter: FilterArgs,
}

/// One line of the error table.
pub fn score_line(name: &str, s: &PriorScore) -> String {
    let os = s.os.map_or(String::from("      -       -       -"), |o| {
        format!("{:7.2} {:7.2} {:7.2}", o.mean, o.median, o.p95)
    });
    format!(
        "{name:<44} {:>7} {:7.2} {:7.2} {:7.2} {:7.2} {:7.2} | {os}",
        s.rows_scored, s.ours.mean, s.ours.median, s.ours.p90, s.ours.p95, s.ours.max
    )
}

/// Header of the error table.
pub fn score_header() -> String {
    format!(
        "{:<44} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7} | {:>7} {:>7} {:>7}\n{}",
        "trial (gravity error, degrees)",
        "rows",
        "mean",
        "median",
        "p90",
        "p95",
        "max",
        "OS mean",
        "median",
        "p95",
        "-".repeat(130)
    )
}

pub fn run(args: &PriorArgs) -> Result<(), String> {
    let settings = args.filter.settings()?;
    let stream = read_with_reference(&args.imu).map_err(|e| e.to_string())?;
    if stream.table.skipped.total() > 0 {
        eprintln!("skipped input rows: {}", stream.table.skipped);
    }
    let prior = run_prior(&stream.table, settings);
    if prior.rejected.total() > 0 {
        eprintln!("samples rejected by the filter: {}", prior.rejected);
    }
    write_prior_csv(&args.out, &prior).map_err(|e| format!("{}: {e}", args.out.display()))?;
    eprintln!(
        "wrote {} rows to {} (kp {}, ki {}, reject {}°)",
        prior.rows.len(),
        args.out.display(),
        settings.kp,
        settings.ki,
        settings.accel_rejection_deg
    );
    if let Some(s) = score(&stream, &prior) {
        println!("{}", score_header());
        println!("{}", score_line(&file_name(&args.imu), &s));
    }
    Ok(())
}

fn file_name(p: &Path) -> String {
    p.file_stem().map_or_else(
        || p.display().to_string(),
        |s| s.to_string_lossy().into_owned(),
    )
}

/// `gravcal tune-prior`: grid search of the filter gains on tuning trials, then the chosen
/// setting scored on held-out trials (never used for the choice).
#[derive(Args, Debug)]
pub struct TuneArgs {
    /// Trials the choice is made on (repeat the flag).
    #[arg(long, required = true)]
    pub tune: Vec<PathBuf>,
    /// Trials only reported, never used for the choice (repeat the flag).
    #[arg(long)]
    pub holdout: Vec<PathBuf>,
    /// Candidate k_P values.
    #[arg(long, value_delimiter = ',', default_value = "0.25,0.5,1,2,4")]
    pub kp: Vec<f32>,
    /// Candidate k_I values.
    #[arg(long, value_delimiter = ',', default_value = "0,0.01,0.05,0.2")]
    pub ki: Vec<f32>,
    /// Candidate rejection thresholds, degrees (0 = off).
    #[arg(
        long = "reject-deg",
        value_delimiter = ',',
        default_value = "0,10,20,40"
    )]
    pub reject_deg: Vec<f32>,
    /// Candidate rejection low-pass time constants, seconds.
    #[arg(
        long = "reject-lpf-s",
        value_delimiter = ',',
        default_value = "0,0.2,1"
    )]
    pub reject_lpf_s: Vec<f32>,
}

pub fn tune(args: &TuneArgs) -> Result<(), String> {
    let load = |paths: &[PathBuf]| -> Result<Vec<_>, String> {
        paths
            .iter()
            .map(|p| {
                let s = read_with_reference(p).map_err(|e| e.to_string())?;
                if s.reference.is_none() {
                    return Err(format!(
                        "{}: no reference columns to score against",
                        p.display()
                    ));
                }
                Ok((file_name(p), s))
            })
            .collect()
    };
    let tune = load(&args.tune)?;
    let holdout = load(&args.holdout)?;
    let mut results = Vec::new();
    for &kp in &args.kp {
        for &ki in &args.ki {
            for (&rej, &lpf) in args
                .reject_deg
                .iter()
                .flat_map(|r| args.reject_lpf_s.iter().map(move |l| (r, l)))
            {
                if rej == 0.0 && lpf != args.reject_lpf_s[0] {
                    continue; // the low-pass only matters with rejection on
                }
                let settings = MahonySettings {
                    kp,
                    ki,
                    accel_rejection_deg: rej,
                    rejection_lpf_s: lpf,
                    ..Default::default()
                };
                settings
                    .validate()
                    .map_err(|_| format!("invalid candidate {settings:?}"))?;
                let means: Vec<f64> = tune
                    .iter()
                    .filter_map(|(_, s)| {
                        score(s, &run_prior(&s.table, settings)).map(|sc| sc.ours.mean)
                    })
                    .collect();
                let objective = means.iter().sum::<f64>() / means.len().max(1) as f64;
                results.push((objective, settings));
            }
        }
    }
    results.sort_by(|a, b| a.0.total_cmp(&b.0));
    println!("objective: mean over tuning trials of the per-trial mean gravity error (degrees)");
    println!(
        "{:>8} {:>6} {:>6} {:>6} {:>10}",
        "kp", "ki", "reject", "lpf_s", "objective"
    );
    for (obj, s) in results.iter().take(15) {
        println!(
            "{:>8} {:>6} {:>6} {:>6} {:>10.3}",
            s.kp, s.ki, s.accel_rejection_deg, s.rejection_lpf_s, obj
        );
    }
    let (_, best) = results.first().ok_or("empty grid")?;
    let default = MahonySettings::default();
    for (label, trials) in [("tuning trials", &tune), ("held-out trials", &holdout)] {
        if trials.is_empty() {
            continue;
        }
        for (name, settings) in [("best", best), ("default", &default)] {
            println!(
                "\n{label}, {name} setting (kp {}, ki {}, reject {}°, low-pass {} s):",
                settings.kp, settings.ki, settings.accel_rejection_deg, settings.rejection_lpf_s
            );
            println!("{}", score_header());
            for (trial, s) in trials.iter() {
                if let Some(sc) = score(s, &run_prior(&s.table, *settings)) {
                    println!("{}", score_line(trial, &sc));
                }
            }
        }
    }
    Ok(())
}
