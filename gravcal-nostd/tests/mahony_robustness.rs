//! Property tests: no input stream can make the Mahony filter panic or put NaN in its state.
use gravcal_nostd::mahony::{BatchError, Mahony, MahonySample, MahonySettings};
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

/// Everything the public API shows of a filter's state and of an output, as bits.
fn filter_bits(f: &Mahony) -> ([u32; 7], bool) {
    let (q, b) = (f.quaternion(), f.gyro_bias());
    (
        [q.w, q.i, q.j, q.k, b.x, b.y, b.z].map(f32::to_bits),
        f.is_initialised(),
    )
}

/// Settings with rejection, the initialisation ramp and bias estimation each on or off.
fn batch_settings() -> impl Strategy<Value = MahonySettings> {
    (
        0.0f32..5.0,
        prop_oneof![Just(0.0f32), 0.0f32..2.0],
        prop_oneof![Just(0.0f32), 1.0f32..60.0],
        prop_oneof![Just(0.0f32), 0.01f32..0.3],
        prop_oneof![Just(0.01f32), Just(0.2f32)],
    )
        .prop_map(|(kp, ki, rej, init, max_bias)| MahonySettings {
            kp,
            ki,
            accel_rejection_deg: rej,
            init_period_s: init,
            recovery_timeout_s: 0.2,
            max_bias_rad_s: max_bias,
            ..Default::default()
        })
}

/// Mostly plausible samples (so the filter runs), hostile ones mixed in.
fn batch_sample() -> impl Strategy<Value = MahonySample> {
    let plausible = (
        [-3.0f32..3.0, -3.0f32..3.0, -3.0f32..3.0],
        [-15.0f32..15.0, -15.0f32..15.0, -15.0f32..15.0],
    );
    let hostile = (
        [hostile_f32(), hostile_f32(), hostile_f32()],
        [hostile_f32(), hostile_f32(), hostile_f32()],
    );
    prop_oneof![6 => plausible, 1 => hostile].prop_map(|(g, a)| MahonySample {
        gyro_rad_s: Vector3::from(g),
        accel_m_s2: Vector3::from(a),
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// `update_batch` over any chunking of any stream is bit for bit `update` per sample:
    /// same state after every batch, `last` = the last accepted output, the same rejections.
    #[test]
    fn batches_are_bit_identical_to_single_updates(
        s in batch_settings(),
        stream in proptest::collection::vec(batch_sample(), 0..300),
        chunks in proptest::collection::vec(1usize..20, 1..40),
        dt in prop_oneof![8 => 1e-4f32..0.05, 1 => hostile_dt()],
    ) {
        let (mut single, mut batch) = (Mahony::new(s), Mahony::new(s));
        let (mut start, mut c) = (0, 0);
        while start < stream.len() {
            let end = (start + chunks[c % chunks.len()]).min(stream.len());
            c += 1;
            let part = &stream[start..end];
            let (mut last, mut first, mut rejected) = (None, None, 0);
            for (i, x) in part.iter().enumerate() {
                match single.update(&x.gyro_rad_s, &x.accel_m_s2, dt) {
                    Ok(o) => last = Some(o.to_bits()),
                    Err(error) => {
                        rejected += 1;
                        first = first.or(Some(BatchError { index: i, error }));
                    }
                }
            }
            let r = batch.update_batch(part, dt);
            prop_assert_eq!(filter_bits(&batch), filter_bits(&single), "after {}", end);
            prop_assert_eq!(r.last.map(|o| o.to_bits()), last);
            prop_assert_eq!(r.first_rejected, first);
            prop_assert_eq!((r.rejected, r.accepted), (rejected, part.len() - rejected));
            assert_sane(&batch);
            start = end;
        }
    }
}
