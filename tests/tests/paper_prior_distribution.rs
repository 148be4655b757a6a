//! The simulated "paper-like" sessions ([`SessionConfig::paper_mixed`]) against the paper:
//! per-frame IMU-prior errors of `sequence_prior` with the default Mahony settings vs Table 1's
//! "IMU prior" row (within ±25 % on each statistic), and label tilts vs Table 2's bins (within
//! ±5 points). 24 sessions of 150 s at 30 fps (108 000 frames), seeds 0-23.
//!
//! Measured (seeds 0-23; release and test profile agree bit for bit):
//!
//! | | mean | median | P90 | P95 | tilt 0-60 | 60-120 | 120-180 |
//! |---|---|---|---|---|---|---|---|
//! | paper | 22.02 | 13.89 | 52.47 | 69.33 | 31.47 % | 57.48 % | 11.06 % |
//! | simulated | 22.14 | 14.05 | 54.78 | 68.80 | 31.8 % | 54.3 % | 13.8 % |
//!
//! Ablation (same seeds, one mechanism off at a time; `mechanism_ablation` prints it):
//!
//! | switched off | mean | median | P90 | P95 |
//! |---|---|---|---|---|
//! | nothing | 22.14 | 14.05 | 54.78 | 68.80 |
//! | clock offset | 6.29 | 4.84 | 13.53 | 16.29 |
//! | vigorous handling | 7.75 | 3.63 | 19.21 | 27.98 |
//! | vehicle rides | 21.31 | 12.57 | 54.44 | 68.68 |
//! | timestamp jitter, gyro temperature drift, mount perturbation, VIO noise (each) | ±0.01 | | | |
//! | all of them | 0.83 | 0.70 | 1.44 | 1.86 |
//!
//! The clock offset and the vigorous handling make the errors together: either alone gives
//! 6-8° mean; the offset turns every fast rotation into an error (rate × offset) and the
//! vigorous episodes supply fast, continuous rotations plus sustained centripetal acceleration.
use gravcal_host::sequence_prior::sequence_prior;
use gravcal_host::session_sim::{Mechanism, SessionConfig, simulate_session};
use gravcal_host::stats::ErrorStats;
use gravcal_nostd::mahony::MahonySettings;

/// Table 1, "IMU prior" row: mean, median, P90, P95 (degrees).
const PAPER_PRIOR: [f64; 4] = [22.02, 13.89, 52.47, 69.33];
/// Table 2: share of images in the tilt bins 0-60°, 60-120°, 120-180° (percent).
const PAPER_TILT: [f64; 3] = [31.47, 57.48, 11.06];
const SESSIONS: u64 = 24;

struct Summary {
    errors: ErrorStats,
    tilt_pct: [f64; 3],
    frames: usize,
}

fn summarize(configs: impl Iterator<Item = SessionConfig>) -> Summary {
    let mut errs = Vec::new();
    let mut bins = [0usize; 3];
    for c in configs {
        let session = simulate_session(&c);
        let sp = sequence_prior(&session.to_recording(), MahonySettings::default())
            .expect("simulated sessions have a prior");
        // Frames within the clock offset of either end have no IMU sample around them.
        let edge = (c.clock_offset_s.1 * c.fps).ceil() as usize + 1;
        assert!(sp.frames_without_imu <= edge, "{}", sp.frames_without_imu);
        for f in &sp.frames {
            errs.push(f.prior_err_deg);
            bins[((f.tilt_deg / 60.0) as usize).min(2)] += 1;
        }
    }
    let n = errs.len();
    Summary {
        errors: ErrorStats::of(&errs),
        tilt_pct: bins.map(|b| 100.0 * b as f64 / n as f64),
        frames: n,
    }
}

fn paper_sessions(off: &[Mechanism]) -> impl Iterator<Item = SessionConfig> + '_ {
    (0..SESSIONS).map(move |seed| {
        off.iter()
            .fold(SessionConfig::paper_mixed(seed), |c, m| c.without(*m))
    })
}

fn stats4(s: &ErrorStats) -> [f64; 4] {
    [s.mean, s.median, s.p90, s.p95]
}

#[test]
fn prior_errors_and_tilts_match_the_paper() {
    let t0 = std::time::Instant::now();
    let s = summarize(paper_sessions(&[]));
    let ours = stats4(&s.errors);
    println!(
        "{} sessions, {} frames, {:.1} s",
        SESSIONS,
        s.frames,
        t0.elapsed().as_secs_f64()
    );
    println!(
        "{:<10} {:>8} {:>8} {:>8} {:>8}",
        "", "mean", "median", "P90", "P95"
    );
    let row = |name: &str, v: &[f64; 4]| {
        println!(
            "{name:<10} {:>8.2} {:>8.2} {:>8.2} {:>8.2}",
            v[0], v[1], v[2], v[3]
        )
    };
    row("paper", &PAPER_PRIOR);
    row("simulated", &ours);
    println!(
        "tilt bins  paper {:.1} / {:.1} / {:.1} %   simulated {:.1} / {:.1} / {:.1} %",
        PAPER_TILT[0], PAPER_TILT[1], PAPER_TILT[2], s.tilt_pct[0], s.tilt_pct[1], s.tilt_pct[2]
    );
    for (name, (ours, paper)) in ["mean", "median", "P90", "P95"]
        .iter()
        .zip(ours.iter().zip(PAPER_PRIOR))
    {
        let rel = ours / paper - 1.0;
        assert!(
            rel.abs() <= 0.25,
            "{name}: {ours:.2}° is {:+.0} % from the paper's {paper}°",
            100.0 * rel
        );
    }
    for (bin, (ours, paper)) in ["0-60", "60-120", "120-180"]
        .iter()
        .zip(s.tilt_pct.iter().zip(PAPER_TILT))
    {
        assert!(
            (ours - paper).abs() <= 5.0,
            "tilt {bin}°: {ours:.1} % vs the paper's {paper} %"
        );
    }
}

#[test]
fn same_seed_same_statistics() {
    let short = |seed| SessionConfig {
        duration_s: 40.0,
        ..SessionConfig::paper_mixed(seed)
    };
    let a = summarize((0..3).map(short));
    let b = summarize((0..3).map(short));
    assert_eq!(a.errors, b.errors);
    assert_eq!(a.tilt_pct, b.tilt_pct);
    let c = summarize((3..6).map(short));
    assert_ne!(
        a.errors, c.errors,
        "different seeds gave identical statistics"
    );
}

/// Switches each mechanism off in turn (12 of the 24 sessions, to keep the suite fast) and
/// checks the findings in the module docs: the clock offset and the vigorous handling carry the
/// error, the small effects stay small, and with everything off the prior is good to ~1°.
#[test]
fn mechanism_ablation() {
    let half = |off: &[Mechanism]| summarize(paper_sessions(off).take(SESSIONS as usize / 2));
    let full = half(&[]);
    println!(
        "{:<24} {:>8} {:>8} {:>8} {:>8}",
        "switched off", "mean", "median", "P90", "P95"
    );
    let print = |name: &str, s: &ErrorStats| {
        println!(
            "{name:<24} {:>8.2} {:>8.2} {:>8.2} {:>8.2}",
            s.mean, s.median, s.p90, s.p95
        )
    };
    print("nothing", &full.errors);
    for m in Mechanism::ALL {
        let s = half(&[m]);
        print(m.name(), &s.errors);
        let drop = full.errors.mean - s.errors.mean;
        match m {
            Mechanism::ClockOffset | Mechanism::VigorousHandling => assert!(
                s.errors.mean < 0.5 * full.errors.mean,
                "{}: mean {:.2} vs {:.2}",
                m.name(),
                s.errors.mean,
                full.errors.mean
            ),
            Mechanism::Vehicle => assert!(drop > 0.0, "vehicle rides should add error"),
            _ => assert!(
                drop.abs() < 0.5,
                "{}: changed the mean by {drop:.2}°",
                m.name()
            ),
        }
    }
    let none = half(&Mechanism::ALL);
    print("all of them", &none.errors);
    assert!(none.errors.mean < 1.5, "{:.2}", none.errors.mean);
}

/// With the mechanisms off but the mount perturbation on, Procrustes recovers the true
/// IMU → camera rotation of every session.
#[test]
fn procrustes_recovers_the_perturbed_mount() {
    for seed in 0..3 {
        let c = SessionConfig {
            duration_s: 60.0,
            ..Mechanism::ALL
                .iter()
                .filter(|m| **m != Mechanism::MountPerturbation)
                .fold(SessionConfig::paper_mixed(seed), |c, m| c.without(*m))
        };
        let session = simulate_session(&c);
        let nominal = gravcal_host::session_sim::nominal_r_body_cam();
        let perturbation = (session.r_body_cam * nominal.inverse())
            .angle()
            .to_degrees();
        assert!((1.0..=3.0).contains(&perturbation), "{perturbation}");
        let sp = sequence_prior(&session.to_recording(), MahonySettings::default()).unwrap();
        let err = (sp.fit.r_imu_to_cam.inverse() * session.true_r_imu_to_cam())
            .angle()
            .to_degrees();
        println!("seed {seed}: mount perturbation {perturbation:.2}°, fit error {err:.3}°");
        assert!(err < 1.0, "seed {seed}: R_imu→cam off by {err}°");
    }
}
