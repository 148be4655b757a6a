//! The Mahony prior on real IMU trials with motion-capture truth (`../shared/data/imu/`):
//! BROAD (research IMU, OptiTrack) and Tyrex (iPhone 4S / 5, Qualisys), scored on the
//! `movement = 1` rows. Prints the per-trial table next to the phone OS's own estimate, and
//! bounds each trial's mean error by what was measured with the default settings (+ ~25 %).
//!
//! Defaults were chosen (`gravcal tune-prior`, README) on BROAD 02/07/10/24 and the Tyrex AR,
//! texting, phoning and front-pocket trials; the other trials were not used for the choice.
use gravcal_host::prior::run_prior;
use gravcal_host::prior_eval::{read_with_reference, score};
use gravcal_nostd::mahony::MahonySettings;

/// (file stem, bound on the mean error in degrees, measured mean with the defaults).
const BOUNDS: &[(&str, f64, f64)] = &[
    ("02_undisturbed_slow_rotation_B", 0.5, 0.33),
    ("05_undisturbed_slow_rotation_with_breaks_B", 0.5, 0.35),
    ("07_undisturbed_fast_rotation_B", 3.8, 3.01),
    ("10_undisturbed_slow_translation_A", 2.4, 1.85),
    ("15_undisturbed_fast_translation_A", 25.0, 19.98),
    ("24_disturbed_tapping_A", 0.8, 0.60),
    ("27_disturbed_phone_vibration_B", 1.8, 1.36),
    ("Guillaume_iPhone4S_NoDist_AR", 1.1, 0.85),
    ("Guillaume_iPhone4S_NoDist_BackPocket", 5.7, 4.52),
    ("Guillaume_iPhone4S_NoDist_FrontPocket", 6.8, 5.39),
    ("Guillaume_iPhone4S_NoDist_Phoning", 1.4, 1.07),
    ("Guillaume_iPhone4S_NoDist_RunningPocket", 9.9, 7.88),
    ("Guillaume_iPhone4S_NoDist_Swinging", 9.5, 7.55),
    ("Guillaume_iPhone4S_NoDist_Texting", 1.0, 0.78),
    ("Guillaume_iPhone5_NoDist_AR", 1.7, 1.33),
    ("Guillaume_iPhone5_NoDist_BackPocket", 6.3, 4.97),
    ("Guillaume_iPhone5_NoDist_FrontPocket", 7.7, 6.10),
    ("Guillaume_iPhone5_NoDist_Phoning", 1.9, 1.48),
    ("Guillaume_iPhone5_NoDist_Swinging", 8.9, 7.09),
    ("Guillaume_iPhone5_NoDist_Texting", 2.0, 1.58),
];

/// Calm trials (the phone held to look at, slow rotations, tapping, vibration): "within a few
/// degrees mean" is the issue's bar.
const CALM: &[&str] = &[
    "02_undisturbed_slow_rotation_B",
    "05_undisturbed_slow_rotation_with_breaks_B",
    "24_disturbed_tapping_A",
    "27_disturbed_phone_vibration_B",
    "Guillaume_iPhone4S_NoDist_AR",
    "Guillaume_iPhone4S_NoDist_Texting",
    "Guillaume_iPhone4S_NoDist_Phoning",
    "Guillaume_iPhone5_NoDist_AR",
    "Guillaume_iPhone5_NoDist_Texting",
    "Guillaume_iPhone5_NoDist_Phoning",
];

#[test]
fn mahony_prior_on_real_trials() {
    let Some(shared) = gravcal_tests::shared_dir() else {
        return;
    };
    let mut files = Vec::new();
    for sub in ["broad", "tyrex"] {
        let dir = shared.join("data/imu").join(sub);
        let mut v: Vec<_> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "csv"))
            .collect();
        v.sort();
        files.extend(v);
    }
    assert!(
        files.len() >= 20,
        "expected the 7 BROAD and 13 Tyrex trials, found {}",
        files.len()
    );
    println!(
        "\n{:<44} {:>6} {:>7} {:>7} {:>7} | {:>7} {:>7} {:>7}",
        "trial (gravity error °, movement phase)",
        "rows",
        "mean",
        "median",
        "p95",
        "OS mean",
        "median",
        "p95"
    );
    let mut failures = Vec::new();
    for path in &files {
        let stem = path.file_stem().unwrap().to_string_lossy().into_owned();
        let stream = read_with_reference(path).unwrap();
        let run = run_prior(&stream.table, MahonySettings::default());
        let s = score(&stream, &run).expect("every shared trial has a reference");
        let os = s.os.map_or("      -       -       -".to_string(), |o| {
            format!("{:7.2} {:7.2} {:7.2}", o.mean, o.median, o.p95)
        });
        println!(
            "{stem:<44} {:>6} {:7.2} {:7.2} {:7.2} | {os}",
            s.rows_scored, s.ours.mean, s.ours.median, s.ours.p95
        );
        assert!(
            s.rows_scored > 5000,
            "{stem}: only {} scored rows",
            s.rows_scored
        );
        match BOUNDS.iter().find(|(n, _, _)| *n == stem) {
            Some((_, bound, _)) if s.ours.mean > *bound => {
                failures.push(format!("{stem}: mean {:.2}° > bound {bound}°", s.ours.mean))
            }
            Some(_) => {}
            None => failures.push(format!("{stem}: no bound recorded for this trial")),
        }
        if CALM.contains(&stem.as_str()) && s.ours.mean > 2.0 {
            failures.push(format!(
                "{stem}: calm trial with mean {:.2}° > 2°",
                s.ours.mean
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
