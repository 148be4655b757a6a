//! Procrustes recovers a random rotation from noisy vector pairs, and reports degenerate input.
use gravcal_nostd::geometry::{Vec3, angle_deg};
use gravcal_nostd::nalgebra::{UnitQuaternion, Vector3};
use gravcal_nostd::procrustes::{Procrustes, ProcrustesError};
use proptest::prelude::*;

/// A small deterministic generator for the noise (the rotation comes from proptest).
struct SplitMix(u64);
impl SplitMix {
    fn next_f32(&mut self) -> f32 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32
    }
    fn gauss(&mut self) -> f32 {
        let u1 = self.next_f32().max(1e-7);
        let u2 = self.next_f32();
        (-2.0 * u1.ln()).sqrt() * (core::f32::consts::TAU * u2).cos()
    }
    fn unit(&mut self) -> Vec3 {
        Vector3::new(self.gauss(), self.gauss(), self.gauss()).normalize()
    }
}

/// Perturbs a unit vector by an isotropic angular noise of `sigma_rad` per axis.
fn noisy(rng: &mut SplitMix, v: &Vec3, sigma_rad: f32) -> Vec3 {
    (v + Vector3::new(rng.gauss(), rng.gauss(), rng.gauss()) * sigma_rad).normalize()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn recovers_random_rotation_within_a_hundredth_of_a_degree(
        rx in -3.1f32..3.1, ry in -1.5f32..1.5, rz in -3.1f32..3.1, seed in any::<u64>(),
    ) {
        let r = UnitQuaternion::from_euler_angles(rx, ry, rz);
        let mut rng = SplitMix(seed);
        let mut p = Procrustes::new();
        // 30 000 pairs with 0.2° of noise per axis on each vector, as from a long recording
        // (expected error ≈ 0.004°, so 0.01° is a > 3σ bound).
        let sigma = 0.2f32.to_radians();
        for _ in 0..30_000 {
            let g_imu = rng.unit();
            let g_cam = r * g_imu;
            p.add(&noisy(&mut rng, &g_cam, sigma), &noisy(&mut rng, &g_imu, sigma)).unwrap();
        }
        let fit = p.solve().unwrap();
        // Compare in f64: an f32 quaternion angle is only good to ~0.02° near zero.
        let est = UnitQuaternion::from_rotation_matrix(&fit.r_imu_to_cam);
        let err_deg = est.angle_to(&r.cast::<f64>()).to_degrees();
        prop_assert!(err_deg < 0.01, "rotation error {}°", err_deg);
        prop_assert!((fit.r_imu_to_cam.matrix().determinant() - 1.0).abs() < 1e-9);
        // The residual reflects the noise: two vectors of 0.2° per axis → ≈ 0.4° RMS.
        prop_assert!(fit.rms_residual_deg > 0.25 && fit.rms_residual_deg < 0.6, "{}", fit.rms_residual_deg);
    }

    #[test]
    fn planar_data_still_gives_a_proper_rotation(rz in -3.1f32..3.1, seed in any::<u64>()) {
        // All g_imu in one plane (a device rolled about one axis): rank-2 cross-covariance.
        let r = UnitQuaternion::from_euler_angles(0.4, -0.2, rz);
        let mut rng = SplitMix(seed);
        let mut p = Procrustes::new();
        for k in 0..500 {
            let a = k as f32 * 0.05;
            let g_imu = Vector3::new(a.cos(), a.sin(), 0.0);
            p.add(&(r * g_imu), &g_imu).unwrap();
        }
        let _ = rng.next_f32();
        let fit = p.solve().unwrap();
        let est = UnitQuaternion::from_rotation_matrix(&fit.r_imu_to_cam);
        prop_assert!(est.angle_to(&r.cast::<f64>()).to_degrees() < 0.01);
    }
}

#[test]
fn nearly_parallel_vectors_are_degenerate() {
    let mut rng = SplitMix(7);
    let mut p = Procrustes::new();
    let r = UnitQuaternion::from_euler_angles(0.1f32, 0.2, 0.3);
    // A device that never tilts more than ~1° from upright: yaw about gravity is unobservable.
    for _ in 0..5000 {
        let g_imu = noisy(&mut rng, &Vector3::new(0.0, 0.0, -1.0), 0.5f32.to_radians());
        p.add(&(r * g_imu), &g_imu).unwrap();
    }
    match p.solve() {
        Err(ProcrustesError::Degenerate {
            spread_deg,
            required_deg,
        }) => {
            assert!(spread_deg < required_deg, "{spread_deg}");
        }
        other => panic!("expected a degenerate-input error, got {other:?}"),
    }
    assert!(angle_deg(&Vector3::z(), &Vector3::z()) == 0.0);
}
