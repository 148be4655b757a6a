//! Property tests (issue 8) for the geometry of S² and SO(3) and for Procrustes: unit norms are
//! preserved, rotations stay proper, the angular error is symmetric and lies in [0°, 180°],
//! and Procrustes answers with a proper rotation for any finite input it accepts.
use gravcal_nostd::geometry::{
    Vec3, angle_deg, apply_correction, cv_to_output, gravity_in_body, matrix_to_quat, output_to_cv,
    quat_from_wxyz, quat_to_matrix, rot_x, rot_y, tilt_deg, try_normalize, with_gravity,
};
use gravcal_nostd::nalgebra::{Matrix3, Vector3};
use gravcal_nostd::procrustes::Procrustes;
use proptest::prelude::*;

/// Any finite f32, from tiny to huge, plus exact zeros.
fn component() -> impl Strategy<Value = f32> {
    prop_oneof![
        4 => -10.0f32..10.0,
        1 => -1e30f32..1e30,
        1 => -1e-20f32..1e-20,
        1 => Just(0.0f32),
    ]
}

fn vec3() -> impl Strategy<Value = Vec3> {
    (component(), component(), component()).prop_map(|(x, y, z)| Vector3::new(x, y, z))
}

/// Vectors with a usable direction (normalizable).
fn direction() -> impl Strategy<Value = Vec3> {
    vec3().prop_filter("has a direction", |v| try_normalize(v).is_some())
}

fn is_proper_rotation(m: &Matrix3<f32>, tol: f32) -> bool {
    m.iter().all(|v| v.is_finite())
        && (m.transpose() * m - Matrix3::identity()).abs().max() < tol
        && (m.determinant() - 1.0).abs() < tol
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn normalize_gives_unit_vectors_or_none(v in vec3()) {
        if let Some(u) = try_normalize(&v) {
            prop_assert!((u.norm() - 1.0).abs() < 1e-6, "{v:?} → {u:?}");
            // Same direction as the input.
            prop_assert!(angle_deg(&u, &v) < 0.01);
        } else {
            prop_assert!(v.iter().all(|c| c.abs() <= 1e-12) || v.iter().any(|c| !c.is_finite()));
        }
    }

    #[test]
    fn angular_error_is_symmetric_and_in_range(a in direction(), b in direction()) {
        let ab = angle_deg(&a, &b);
        let ba = angle_deg(&b, &a);
        prop_assert!((0.0..=180.0).contains(&ab), "{ab}");
        prop_assert_eq!(ab, ba);
        // Invariant to scaling either input, zero against itself, 180° against its opposite.
        let (ua, ub) = (try_normalize(&a).unwrap(), try_normalize(&b).unwrap());
        prop_assert!((angle_deg(&ua, &ub) - ab).abs() < 1e-3);
        prop_assert!(angle_deg(&ua, &ua) < 1e-3);
        prop_assert!((angle_deg(&ua, &-ua.into_inner()) - 180.0).abs() < 1e-3);
        prop_assert!((0.0..=180.0).contains(&tilt_deg(&ua)));
    }

    #[test]
    fn rotations_are_proper_and_keep_norms(ax in -100.0f32..100.0, ay in -100.0f32..100.0,
                                           v in direction()) {
        let (rx, ry) = (rot_x(ax), rot_y(ay));
        prop_assert!(is_proper_rotation(&rx, 1e-5) && is_proper_rotation(&ry, 1e-5));
        let u = try_normalize(&v).unwrap();
        let c = apply_correction(&u, ax, ay).unwrap();
        prop_assert!((c.norm() - 1.0).abs() < 1e-6);
        // The correction rotates: the angle to it is at most |δx| + |δy| (mod 2π) and
        // rotating back recovers the input.
        let back = rot_x(-ax) * (rot_y(-ay) * c.into_inner());
        prop_assert!(angle_deg(&back, &u) < 0.05, "{}", angle_deg(&back, &u));
    }

    #[test]
    fn with_gravity_retilts_by_the_smallest_rotation(w in -1.0f32..1.0, x in -1.0f32..1.0,
                                                    y in -1.0f32..1.0, z in -1.0f32..1.0,
                                                    g in direction()) {
        let Some(q) = quat_from_wxyz(w, x, y, z) else { return Ok(()) };
        let g_old = gravity_in_body(&q);
        let turn = angle_deg(&g_old, &g);
        match with_gravity(&q, &g) {
            Some(q2) => {
                prop_assert!((q2.norm() - 1.0).abs() < 1e-5);
                // The new attitude's gravity is the requested direction...
                let e = angle_deg(&gravity_in_body(&q2), &g);
                prop_assert!(e < 0.01, "gravity {e}° off");
                // ...reached by the smallest rotation: the attitude turns by the angle between
                // the two gravity directions, not more.
                let moved = q.angle_to(&q2).to_degrees();
                prop_assert!((moved - turn).abs() < 0.02, "moved {moved}°, tilt changed {turn}°");
            }
            None => prop_assert!(turn > 179.9, "refused a {turn}° change"),
        }
    }

    #[test]
    fn frame_changes_round_trip(v in direction()) {
        let u = try_normalize(&v).unwrap().into_inner();
        let w = output_to_cv(&cv_to_output(&u));
        prop_assert!((w - u).norm() < 1e-6);
        prop_assert!((cv_to_output(&u).norm() - 1.0).abs() < 1e-6);
    }

    #[test]
    fn quaternions_give_proper_rotations(w in component(), x in component(), y in component(),
                                         z in component()) {
        if let Some(q) = quat_from_wxyz(w, x, y, z) {
            let m = quat_to_matrix(&q);
            prop_assert!(is_proper_rotation(&m, 1e-4), "{m}");
            let q2 = matrix_to_quat(&m).unwrap();
            prop_assert!(q.angle_to(&q2) < 1e-2);
        }
    }

    #[test]
    fn procrustes_is_proper_for_any_accepted_pairs(
        pairs in proptest::collection::vec((vec3(), vec3()), 0..24),
    ) {
        let mut p = Procrustes::new();
        for (a, b) in &pairs {
            // Unusable pairs are refused one by one; the others are kept.
            let _ = p.add(a, b);
        }
        let spread = p.spread_deg();
        prop_assert!(spread.is_finite() && spread >= 0.0);
        if let Ok(fit) = p.solve() {
            let m = fit.r_imu_to_cam_f32();
            prop_assert!(is_proper_rotation(&m, 1e-4), "{m}");
            prop_assert!(fit.spread_deg.is_finite());
        }
    }
}
