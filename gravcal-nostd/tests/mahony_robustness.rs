//! Property tests: no input stream can make the Mahony filter panic or put NaN in its state.
use gravcal_nostd::mahony::{Mahony, MahonySettings};
use gravcal_nostd::nalgebra::Vector3;
use proptest::prelude::*;

/// Any f32, with the hostile values over-represented.
fn hostile_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        3 => -20.0f32..20.0,
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(f32::NEG_INFINITY),
        1 => Just(0.0f32),
        1 => Just(-0.0f32),
        1 => Just(f32::MAX),
        1 => Just(f32::MIN_POSITIVE),
        1 => Just(1e30f32),
        1 => any::<f32>(),
    ]
}

fn hostile_dt() -> impl Strategy<Value = f32> {
    prop_oneof![
        4 => 1e-4f32..0.05,
        1 => Just(0.0f32),
        1 => -1.0f32..0.0,
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => 0.5f32..5.0,
        1 => any::<f32>(),
    ]
}

type Sample = ([f32; 3], [f32; 3], f32);

fn sample() -> impl Strategy<Value = Sample> {
    (
        [hostile_f32(), hostile_f32(), hostile_f32()],
        [hostile_f32(), hostile_f32(), hostile_f32()],
        hostile_dt(),
    )
}

fn settings() -> impl Strategy<Value = MahonySettings> {
    (
        0.0f32..20.0,
        0.0f32..2.0,
        prop_oneof![Just(0.0f32), 1.0f32..90.0],
        0.0f32..2.0,
    )
        .prop_map(|(kp, ki, rej, lpf)| MahonySettings {
            kp,
            ki,
            accel_rejection_deg: rej,
            rejection_lpf_s: lpf,
            ..Default::default()
        })
}

fn assert_sane(f: &Mahony) {
    let q = f.quaternion();
    let n = (q.w * q.w + q.i * q.i + q.j * q.j + q.k * q.k).sqrt();
    assert!(
        n.is_finite() && (n - 1.0).abs() < 1e-4,
        "quaternion norm {n}"
    );
    assert!(
        f.gyro_bias()
            .iter()
            .all(|b| b.is_finite() && b.abs() <= f.settings().max_bias_rad_s)
    );
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn hostile_streams_never_corrupt_the_state(
        s in settings(),
        stream in proptest::collection::vec(sample(), 1..100),
    ) {
        let mut f = Mahony::new(s);
        for (g, a, dt) in stream {
            let before = (f.quaternion(), f.gyro_bias());
            match f.update(&Vector3::from(g), &Vector3::from(a), dt) {
                Ok(out) => {
                    let gn = out.g_body().norm();
                    prop_assert!((gn - 1.0).abs() < 1e-4, "g_body norm {}", gn);
                    prop_assert!(out.nongravity_ratio.is_finite());
                }
                Err(_) => {
                    // A rejected sample leaves the state exactly as it was.
                    prop_assert_eq!(before, (f.quaternion(), f.gyro_bias()));
                }
            }
            assert_sane(&f);
            let _ = f.update_gyro_only(&Vector3::from(g), dt);
            assert_sane(&f);
        }
    }

    #[test]
    fn valid_streams_are_always_accepted(
        stream in proptest::collection::vec(
            ([-30.0f32..30.0, -30.0f32..30.0, -30.0f32..30.0],
             [-150.0f32..150.0, -150.0f32..150.0, 1.0f32..150.0],
             1e-4f32..0.1),
            1..200),
    ) {
        let mut f = Mahony::default();
        for (g, a, dt) in stream {
            prop_assert!(f.update(&Vector3::from(g), &Vector3::from(a), dt).is_ok());
            assert_sane(&f);
        }
    }
}
