//! The Mahony filter on simulated streams: convergence, bias estimation, acceleration rejection.
use gravcal_nostd::geometry::angle_deg;
use gravcal_nostd::mahony::{Mahony, MahonySettings};
use gravcal_nostd::nalgebra::{UnitQuaternion, Vector3};
use gravcal_nostd::sim::{BurstConfig, ImuSimulator, Profile, SensorModel, SimConfig};

/// Runs `settings` over `seconds` of `config`; returns (t, error°, bias estimate) per sample.
fn run(config: SimConfig, settings: MahonySettings, seconds: f64) -> Vec<(f64, f32, Vector3<f32>)> {
    let rate = config.rate_hz;
    let mut f = Mahony::new(settings);
    let mut out = Vec::new();
    for s in ImuSimulator::new(config).take((seconds * rate) as usize) {
        let o = f
            .update(&s.gyro_rad_s, &s.accel_m_s2, (1.0 / rate) as f32)
            .expect("valid sample");
        out.push((s.t_s, angle_deg(&o.g_body(), &s.g_body), o.gyro_bias_rad_s));
    }
    out
}

fn p95(mut v: Vec<f32>) -> f32 {
    v.sort_by(f32::total_cmp);
    v[(v.len() as f32 * 0.95) as usize]
}

/// The phone sensor without its accelerometer bias: an accelerometer bias `b` tilts the
/// measured gravity by `asin(|b_⊥|/g)` (≈ 0.55° for the phone preset), an error no attitude
/// filter can remove without another reference, so convergence is tested without it.
fn phone_without_accel_bias() -> SensorModel {
    SensorModel::phone().with_accel_bias_m_s2(Vector3::zeros())
}

#[test]
fn static_stream_converges_within_two_seconds() {
    for (seed, tilt) in [(1u64, 0.0f32), (2, 35.0), (3, 100.0), (4, 175.0)] {
        let q0 = UnitQuaternion::from_euler_angles(tilt.to_radians(), 0.3 * tilt.to_radians(), 1.0);
        let config = SimConfig::new(Profile::Static, phone_without_accel_bias())
            .with_rate_hz(200.0)
            .with_seed(seed)
            .with_initial_orientation(q0);
        let r = run(config, MahonySettings::default(), 10.0);
        let worst_after_2s = r
            .iter()
            .filter(|(t, _, _)| *t >= 2.0)
            .map(|(_, e, _)| *e)
            .fold(0.0, f32::max);
        assert!(
            worst_after_2s < 0.5,
            "tilt {tilt}°: error {worst_after_2s}° after 2 s"
        );
    }
}

#[test]
fn constant_gyro_bias_is_estimated_within_ten_percent_in_sixty_seconds() {
    // Bias on the two axes perpendicular to gravity: a static accelerometer observes only
    // those (the component about gravity, yaw, is unobservable without a magnetometer).
    let bias = Vector3::new(0.02f32, -0.02, 0.0);
    let config = SimConfig::new(
        Profile::Static,
        phone_without_accel_bias().with_gyro_bias_rad_s(bias),
    )
    .with_rate_hz(200.0)
    .with_seed(11)
    .with_initial_orientation(UnitQuaternion::identity());
    let r = run(config, MahonySettings::default(), 60.0);
    let (_, err, est) = *r.last().unwrap();
    for axis in 0..2 {
        let rel = (est[axis] - bias[axis]).abs() / bias[axis].abs();
        assert!(
            rel < 0.10,
            "axis {axis}: estimate {} vs {} ({:.1} %)",
            est[axis],
            bias[axis],
            rel * 100.0
        );
    }
    assert!(
        est[2].abs() < 0.002,
        "unobservable yaw component should stay ~0, got {}",
        est[2]
    );
    assert!(err < 0.5, "gravity error {err}° with the bias learnt");
}

#[test]
fn accelerometer_bias_sets_the_static_error_floor() {
    let b = Vector3::new(0.05f32, -0.08, 0.1);
    let config = SimConfig::new(
        Profile::Static,
        SensorModel::phone().with_accel_bias_m_s2(b),
    )
    .with_rate_hz(200.0)
    .with_seed(3)
    .with_initial_orientation(UnitQuaternion::identity());
    let r = run(config, MahonySettings::default(), 20.0);
    let floor = (b.xy().norm() / 9.80665).asin().to_degrees();
    let tail: Vec<f32> = r
        .iter()
        .filter(|(t, _, _)| *t > 10.0)
        .map(|(_, e, _)| *e)
        .collect();
    let mean = tail.iter().sum::<f32>() / tail.len() as f32;
    assert!(
        (mean - floor).abs() < 0.25,
        "mean {mean}° vs bias floor {floor}°"
    );
}

#[test]
fn acceleration_rejection_lowers_p95_under_linear_bursts() {
    let bursts = Profile::Bursts(BurstConfig {
        peak_m_s2: 6.0,
        ..BurstConfig::default()
    });
    let config = SimConfig::new(bursts, SensorModel::phone())
        .with_rate_hz(200.0)
        .with_seed(5);
    let off = MahonySettings::default();
    let on = MahonySettings {
        accel_rejection_deg: 20.0,
        ..MahonySettings::default()
    };
    let e_off: Vec<f32> = run(config, off, 120.0)
        .into_iter()
        .map(|(_, e, _)| e)
        .collect();
    let e_on: Vec<f32> = run(config, on, 120.0)
        .into_iter()
        .map(|(_, e, _)| e)
        .collect();
    let (p_off, p_on) = (p95(e_off.clone()), p95(e_on.clone()));
    let max_on = e_on.iter().copied().fold(0.0, f32::max);
    println!(
        "bursts: P95 without rejection {p_off:.2}°, with rejection {p_on:.2}° (max {max_on:.2}°)"
    );
    assert!(
        p_on < p_off,
        "rejection should lower P95: {p_on} vs {p_off}"
    );
    assert!(
        max_on < 10.0,
        "error must stay bounded under bursts, max {max_on}°"
    );
}

#[test]
fn every_profile_stays_bounded_and_finite() {
    for name in Profile::NAMES {
        let profile = Profile::from_name(name).unwrap();
        let config = SimConfig::new(profile, SensorModel::phone())
            .with_rate_hz(200.0)
            .with_seed(9);
        let r = run(config, MahonySettings::default(), 60.0);
        assert!(
            r.iter()
                .all(|(_, e, b)| e.is_finite() && b.iter().all(|x| x.is_finite())),
            "{name}"
        );
        let mean = r.iter().map(|(_, e, _)| *e as f64).sum::<f64>() / r.len() as f64;
        println!("{name:<10} mean gravity error {mean:.2}°");
    }
}
