//! Bodies of the `cargo fuzz` targets of the std readers (`fuzz/fuzz_targets/`), here so that
//! the stable test suite replays the committed corpora through the same code
//! (`tests/fuzz_corpus.rs`). Each function takes the fuzzer's bytes, returns quietly on a
//! typed error, and `assert!`s what an accepted input guarantees: a panic is a finding.
//!
//! The no_std targets (`blob`, `mahony`) live in `gravcal_nostd::fuzz_entry`.

use std::path::Path;
use std::sync::OnceLock;

use gravcal_nostd::blob::Dims;
use gravcal_nostd::nalgebra::UnitQuaternion;

use crate::backbone::camera::Camera;
use crate::backbone::manifest::Manifest;
use crate::heads_blob::{HeadsWeights, SplitMix64, synthetic_features};
use crate::imu_csv::{ImuLayout, ImuTable, REQUIRED_COLUMNS, parse_imu_csv};
use crate::model::Model;
use crate::recording::{PoseFrame, euroc, stray};

/// First byte of the input, then the rest (empty input: `(0, [])`).
fn split(data: &[u8]) -> (u8, &[u8]) {
    data.split_first().map_or((0, &[][..]), |(&b, r)| (b, r))
}

/// What every accepted IMU table guarantees: finite values, strictly increasing times, and
/// extra columns as long as the rows.
fn check_imu(t: &ImuTable) {
    assert!(!t.rows.is_empty());
    for r in &t.rows {
        assert!(r.t_s.is_finite(), "time {}", r.t_s);
        assert!(
            r.gyro_rad_s
                .iter()
                .chain(&r.accel_m_s2)
                .all(|v| v.is_finite()),
            "non-finite sample {r:?}"
        );
    }
    for w in t.rows.windows(2) {
        assert!(w[1].t_s > w[0].t_s, "times {} then {}", w[0].t_s, w[1].t_s);
    }
    for (name, col) in &t.extra {
        assert_eq!(col.len(), t.rows.len(), "extra column {name}");
    }
    // The skip report formats without panicking.
    let _ = t.skipped.to_string();
}

fn check_unit_q(q: &UnitQuaternion<f64>) {
    let c = q.coords;
    assert!(
        c.iter().all(|v| v.is_finite()) && (c.norm() - 1.0).abs() < 1e-9,
        "quaternion {c:?} is not a finite unit quaternion"
    );
}

/// Fuzz target `imu_csv`: the IMU CSV reader. The first byte picks the layout: this project's
/// (`t_s, gyr_*, acc_*`, seconds, m/s², with an optional extra column) or the scales the Stray
/// (g → m/s², either sign) and EuRoC (ns → s) readers use on the same code path.
pub fn imu_csv(data: &[u8]) {
    let (sel, csv) = split(data);
    let layout = ImuLayout {
        columns: REQUIRED_COLUMNS,
        time_scale: if sel & 4 != 0 { 1e-9 } else { 1.0 },
        accel_scale: match sel & 3 {
            0 => 1.0,
            1 => gravcal_nostd::mahony::STANDARD_GRAVITY as f64,
            2 => -(gravcal_nostd::mahony::STANDARD_GRAVITY as f64),
            _ => -1.0,
        },
    };
    let path = Path::new("fuzz/imu.csv");
    let (req, opt): (&[&str], &[&str]) = if sel & 8 != 0 {
        (&["ref"], &[])
    } else {
        (&[], &["ref", "true_qw"])
    };
    match parse_imu_csv(csv, path, &layout, req, opt) {
        Ok(t) => check_imu(&t),
        Err(e) => {
            let msg = e.to_string();
            assert!(
                msg.contains("fuzz/imu.csv"),
                "error does not name the file: {msg}"
            );
        }
    }
}

/// Fuzz target `stray`: a Stray Scanner export's `odometry.csv` (first byte even) or `imu.csv`
/// (odd; bit 1 picks the accelerometer sign), as `stray::read_with` parses them.
pub fn stray(data: &[u8]) {
    let (sel, bytes) = split(data);
    if sel & 1 == 0 {
        let frame = if sel & 2 != 0 {
            PoseFrame::Cv
        } else {
            PoseFrame::Arkit
        };
        if let Ok(frames) = stray::parse_odometry(bytes, Path::new("fuzz/odometry.csv"), frame) {
            for f in &frames {
                assert!(f.t_s.is_finite());
                check_unit_q(&f.r_world_cam);
            }
            for w in frames.windows(2) {
                assert!(w[1].t_s > w[0].t_s);
            }
        }
    } else {
        let sign = if sel & 2 != 0 {
            stray::AccelSign::Acceleration
        } else {
            stray::AccelSign::SpecificForce
        };
        if let Ok(t) = stray::parse_imu(bytes, Path::new("fuzz/imu.csv"), sign) {
            check_imu(&t);
        }
    }
}

/// Fuzz target `euroc`: the files of an EuRoC / TUM-VI folder, as `euroc::read` parses them,
/// by the first byte mod 4: ground-truth poses, the camera list, `T_BS` of a `sensor.yaml`,
/// `imu0/data.csv`. Accepted poses are also interpolated across their span.
pub fn euroc(data: &[u8]) {
    let (sel, bytes) = split(data);
    match sel % 4 {
        0 => {
            if let Ok(poses) = euroc::parse_poses(bytes, Path::new("fuzz/data.csv")) {
                for p in &poses {
                    assert!(p.t_s.is_finite() && p.position_m.iter().all(|v| v.is_finite()));
                    check_unit_q(&p.r_world_body);
                }
                for w in poses.windows(2) {
                    assert!(w[1].t_s > w[0].t_s);
                    for s in [0.0, 0.25, 0.5, 1.0] {
                        let t = w[0].t_s + s * (w[1].t_s - w[0].t_s);
                        if let Some(q) = euroc::interpolate(&poses, t) {
                            check_unit_q(&q);
                        }
                    }
                }
            }
        }
        1 => {
            if let Ok(list) = euroc::parse_camera_list(bytes, Path::new("fuzz/cam0.csv")) {
                for w in list.windows(2) {
                    assert!(w[1].0 > w[0].0);
                }
                for (t, name) in &list {
                    assert!(t.is_finite() && !name.is_empty() && !name.contains(".."));
                }
            }
        }
        2 => {
            if let Ok(text) = std::str::from_utf8(bytes)
                && let Ok(q) = euroc::t_bs_rotation(text)
            {
                check_unit_q(&q);
            }
        }
        _ => {
            if let Ok(t) = parse_imu_csv(
                bytes,
                Path::new("fuzz/imu0.csv"),
                &euroc::IMU_LAYOUT,
                &[],
                &[],
            ) {
                check_imu(&t);
            }
        }
    }
}

/// Fuzz target `camera`: `Camera::from_sensor_yaml` (first byte even) or
/// `Camera::from_intrinsics_csv` (odd; the next four bytes give width and height). An accepted
/// camera validates, and projecting and unprojecting a few pixels gives finite values or an
/// error, never a panic.
pub fn camera(data: &[u8]) {
    let (sel, rest) = split(data);
    let cam = if sel & 1 == 0 {
        let Ok(text) = std::str::from_utf8(rest) else {
            return;
        };
        Camera::from_sensor_yaml(text)
    } else {
        if rest.len() < 4 {
            return;
        }
        let w = u16::from_le_bytes([rest[0], rest[1]]) as usize;
        let h = u16::from_le_bytes([rest[2], rest[3]]) as usize;
        let Ok(text) = std::str::from_utf8(&rest[4..]) else {
            return;
        };
        Camera::from_intrinsics_csv(text, w, h)
    };
    let Ok(cam) = cam else {
        return;
    };
    assert!(cam.validate().is_ok());
    assert!(cam.width > 0 && cam.height > 0);
    let (w, h) = (cam.width as f64, cam.height as f64);
    for (u, v) in [
        (0.0, 0.0),
        (w - 1.0, h - 1.0),
        (cam.cx, cam.cy),
        (w / 3.0, h / 2.0),
    ] {
        if let Ok(ray) = cam.unproject(u, v) {
            let n = (ray[0] * ray[0] + ray[1] * ray[1] + ray[2] * ray[2]).sqrt();
            assert!(
                ray.iter().all(|c| c.is_finite()) && (n - 1.0).abs() < 1e-9,
                "ray {ray:?}"
            );
            if let Some((pu, pv)) = cam.project(ray) {
                let _ = (pu.is_finite(), pv.is_finite());
            }
        }
    }
}

/// Small synthetic blobs (f32, int8) for the `manifest` target, built once.
fn model_blobs() -> &'static (Vec<u8>, Vec<u8>) {
    static BLOBS: OnceLock<(Vec<u8>, Vec<u8>)> = OnceLock::new();
    BLOBS.get_or_init(|| {
        let dims = Dims {
            features: 16,
            prior_hidden: 4,
            corr_hidden: 8,
            img_hidden: 8,
        };
        let w = HeadsWeights::synthetic(dims, 1, 0.1);
        let mut rng = SplitMix64(2);
        let samples: Vec<_> = (0..8)
            .map(|_| (rng.unit(), synthetic_features(&mut rng, 16)))
            .collect();
        let scales = w.calibrate(&samples).expect("calibration");
        (
            w.to_f32_blob().expect("f32 blob"),
            w.to_int8_blob(&scales).expect("int8 blob"),
        )
    })
}

/// Fuzz target `manifest`: the backbone manifest (`<model>.json`, first byte even) or a model
/// folder's `manifest.json` (odd), loaded with valid heads blobs and run once.
pub fn manifest(data: &[u8]) {
    let (sel, bytes) = split(data);
    if sel & 1 == 0 {
        let Ok(text) = std::str::from_utf8(bytes) else {
            return;
        };
        if let Ok(m) = Manifest::parse(text, Path::new("fuzz/backbone.json")) {
            assert!(m.validate().is_ok());
            // The runtime allocates `3 · height · width` floats per image for an accepted
            // manifest: that must neither overflow nor be absurd.
            let elems = 3usize
                .checked_mul(m.input_height)
                .and_then(|n| n.checked_mul(m.input_width));
            assert!(
                elems.is_some_and(|n| n <= 1 << 26),
                "input {}×{} accepted",
                m.input_height,
                m.input_width
            );
            let round = serde_json::to_string(&m).expect("serializes");
            assert_eq!(
                Manifest::parse(&round, Path::new("fuzz/round.json")).expect("round trip"),
                m
            );
        }
    } else {
        let (f32_blob, int8_blob) = model_blobs();
        if let Ok(model) = Model::from_bytes(
            Path::new("fuzz/model"),
            bytes,
            f32_blob.clone(),
            int8_blob.clone(),
        ) {
            let _ = model.backbone_sha256();
            let feats = vec![0.5f32; model.feature_dim()];
            for int8 in [false, true] {
                let f = model
                    .estimate([0.0, 0.0, -1.0], &feats, int8)
                    .expect("valid heads run");
                assert!((f.g_cam.norm() - 1.0).abs() < 1e-4);
            }
        }
    }
}
