//! Recordings end to end: a session simulated with a known camera orientation and IMU → camera
//! rotation is written in the Stray Scanner and EuRoC layouts, read back, labelled and given
//! priors; labels must match the truth in both formats, Procrustes must find the rotation, and
//! broken variants must be rejected with the right error.
use std::path::Path;

use gravcal_host::imu_csv::ImuRow;
use gravcal_host::labels::gravity_label;
use gravcal_host::recording::euroc::{self, CameraYaml, PoseSample};
use gravcal_host::recording::stray::{self, AccelSign, FrameOut, StrayOptions};
use gravcal_host::recording::{PoseFrame, RecordingError, read_recording};
use gravcal_host::sequence_prior::{ImuCamSource, SequencePriorError, sequence_prior};
use gravcal_nostd::geometry::angle_rad_f64;
use gravcal_nostd::mahony::MahonySettings;
use gravcal_nostd::nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use gravcal_nostd::procrustes::ProcrustesError;
use gravcal_nostd::sim::{ImuSample, ImuSimulator, Profile, SensorModel, SimConfig, SimRng};

const IMU_HZ: f64 = 200.0;
const FRAME_EVERY: usize = 10; // 20 Hz frames

struct Session {
    samples: Vec<ImuSample>,
    /// CV camera → IMU body.
    r_body_cam: UnitQuaternion<f64>,
}

impl Session {
    fn new(seed: u64, seconds: f64) -> Self {
        Self::with_sensor(seed, seconds, SensorModel::phone())
    }
    fn with_sensor(seed: u64, seconds: f64, sensor: SensorModel) -> Self {
        Self::with_profile(seed, seconds, Profile::Handheld, sensor)
    }
    fn with_profile(seed: u64, seconds: f64, profile: Profile, sensor: SensorModel) -> Self {
        let config = SimConfig::new(profile, sensor)
            .with_rate_hz(IMU_HZ)
            .with_seed(seed);
        let samples = ImuSimulator::new(config)
            .take((seconds * IMU_HZ) as usize)
            .collect();
        let r_body_cam = SimRng::new(seed, 77).rotation();
        Self {
            samples,
            r_body_cam,
        }
    }
    fn imu(&self) -> Vec<ImuRow> {
        self.samples
            .iter()
            .map(|s| ImuRow {
                t_s: s.t_s,
                gyro_rad_s: s.gyro_rad_s.into(),
                accel_m_s2: s.accel_m_s2.into(),
            })
            .collect()
    }
    fn frames(&self) -> impl Iterator<Item = (u64, &ImuSample)> {
        self.samples
            .iter()
            .step_by(FRAME_EVERY)
            .enumerate()
            .skip(1)
            .map(|(k, s)| (k as u64, s))
    }
    fn r_world_cam(&self, s: &ImuSample) -> UnitQuaternion<f64> {
        s.q_body_to_world.cast::<f64>() * self.r_body_cam
    }
    /// The label from the simulator's own body-frame gravity, independent of the readers.
    fn true_g_cam(&self, s: &ImuSample) -> Vector3<f64> {
        let g_cv = self
            .r_body_cam
            .inverse_transform_vector(&s.g_body.into_inner().cast::<f64>());
        Vector3::new(g_cv.x, g_cv.z, -g_cv.y)
    }
    /// True R_imu→cam in the output camera frame.
    fn true_r_imu_to_cam(&self) -> Rotation3<f64> {
        let p = Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0);
        Rotation3::from_matrix_unchecked(
            p * self.r_body_cam.inverse().to_rotation_matrix().into_inner(),
        )
    }
    fn write_stray(&self, dir: &Path, pose_frame: PoseFrame) {
        let frames: Vec<FrameOut> = self
            .frames()
            .map(|(k, s)| FrameOut {
                index: k,
                t_s: s.t_s,
                r_world_cam: self.r_world_cam(s),
                position_m: Vector3::zeros(),
            })
            .collect();
        let k = Matrix3::new(500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0);
        stray::write(dir, &frames, &self.imu(), &k, pose_frame).unwrap();
    }
    fn write_euroc(&self, dir: &Path) {
        let times: Vec<f64> = self.frames().map(|(_, s)| s.t_s).collect();
        let gt: Vec<PoseSample> = self
            .samples
            .iter()
            .map(|s| PoseSample {
                t_s: s.t_s,
                r_world_body: s.q_body_to_world.cast(),
                position_m: Vector3::zeros(),
            })
            .collect();
        let cam = CameraYaml {
            r_body_cam: self.r_body_cam.to_rotation_matrix(),
            intrinsics: [458.0, 457.0, 367.0, 248.0],
            distortion_model: "radial-tangential",
            distortion: [-0.28, 0.07, 0.0002, 0.00002],
            resolution: [752, 480],
            rate_hz: IMU_HZ / FRAME_EVERY as f64,
        };
        euroc::write(dir, &self.imu(), &times, &cam, &gt).unwrap();
    }
}

#[test]
fn labels_match_the_truth_in_both_formats() {
    let session = Session::new(3, 20.0);
    let tmp = tempfile::tempdir().unwrap();
    let truth: Vec<Vector3<f64>> = session
        .frames()
        .map(|(_, s)| session.true_g_cam(s))
        .collect();
    let mut checked = 0;
    for (name, pose_frame) in [
        ("stray_arkit", PoseFrame::Arkit),
        ("stray_cv", PoseFrame::Cv),
        ("euroc", PoseFrame::Arkit),
    ] {
        let dir = tmp.path().join(name);
        if name == "euroc" {
            session.write_euroc(&dir);
        } else {
            session.write_stray(&dir, pose_frame);
        }
        let rec = read_recording(&dir, pose_frame).unwrap();
        assert_eq!(rec.frames.len(), truth.len(), "{name}");
        for (f, g_true) in rec.frames.iter().zip(&truth) {
            let err = angle_rad_f64(&gravity_label(&f.r_world_cam), g_true).to_degrees();
            assert!(err < 0.01, "{name}: frame {} label off by {err}°", f.index);
            checked += 1;
        }
    }
    // Reading a Stray export with the wrong pose-frame option gives different labels: the
    // option matters and is not silently ignored.
    let rec = read_recording(&tmp.path().join("stray_arkit"), PoseFrame::Cv).unwrap();
    let wrong = angle_rad_f64(&gravity_label(&rec.frames[5].r_world_cam), &truth[5]).to_degrees();
    assert!(
        wrong > 1.0,
        "the pose-frame option had no effect ({wrong}°)"
    );
    assert_eq!(checked, 3 * truth.len());
}

/// The phone preset's accelerometer bias (≈ 10 mg) tilts every `g_imu` in a body-fixed way
/// that the fit partly absorbs as a rotation (≈ 0.6° here), so the 0.5° check uses a phone
/// whose accelerometer offset was calibrated to ≈ 2 mg, as apps that calibrate do; the
/// uncalibrated case is printed for comparison.
#[test]
fn procrustes_recovers_the_session_rotation() {
    let raw = Session::new(8, 90.0);
    let calibrated = SensorModel::phone().with_accel_bias_m_s2(Vector3::new(0.01, -0.015, 0.012));
    let session = Session::with_sensor(8, 90.0, calibrated);
    {
        let tmp = tempfile::tempdir().unwrap();
        raw.write_stray(tmp.path(), PoseFrame::Arkit);
        let sp = sequence_prior(
            &read_recording(tmp.path(), PoseFrame::Arkit).unwrap(),
            MahonySettings::default(),
        )
        .unwrap();
        let err = (sp.fit.r_imu_to_cam.inverse() * raw.true_r_imu_to_cam())
            .angle()
            .to_degrees();
        println!("uncalibrated phone accelerometer (10 mg bias): R_imu→cam error {err:.3}°");
        assert!(err < 1.5, "{err}");
    }
    let tmp = tempfile::tempdir().unwrap();
    for name in ["stray", "euroc"] {
        let dir = tmp.path().join(name);
        if name == "euroc" {
            session.write_euroc(&dir);
        } else {
            session.write_stray(&dir, PoseFrame::Arkit);
        }
        let rec = read_recording(&dir, PoseFrame::Arkit).unwrap();
        let sp = sequence_prior(&rec, MahonySettings::default()).unwrap();
        assert_eq!(sp.imu_to_cam_source, ImuCamSource::Procrustes, "{name}");
        let err = (sp.fit.r_imu_to_cam.inverse() * session.true_r_imu_to_cam())
            .angle()
            .to_degrees();
        let mean_prior =
            sp.frames.iter().map(|f| f.prior_err_deg).sum::<f64>() / sp.frames.len() as f64;
        println!(
            "{name}: R_imu→cam error {err:.3}°, {} frames, prior error mean {mean_prior:.2}°",
            sp.frames.len()
        );
        assert!(err < 0.5, "{name}: R_imu→cam off by {err}°");
        assert_eq!(sp.frames_without_imu, 0);
        assert!(
            sp.frames
                .iter()
                .all(|f| f.g_prior.norm() > 0.999 && f.tilt_deg.is_finite())
        );
    }
}

/// A camera that never tilts (the simulator's `Static` profile): Procrustes cannot observe the
/// IMU → camera rotation. The EuRoC layout carries its calibration (`T_BS`), which the prior
/// then uses; the Stray layout has none, and the recording is refused with the fit's reason.
#[test]
fn a_level_sequence_uses_the_recordings_calibrated_rotation_or_is_refused() {
    let session = Session::with_profile(3, 20.0, Profile::Static, SensorModel::phone());
    let tmp = tempfile::tempdir().unwrap();
    let euroc_dir = tmp.path().join("euroc");
    session.write_euroc(&euroc_dir);
    let rec = read_recording(&euroc_dir, PoseFrame::Arkit).unwrap();
    let calibrated = rec.imu_to_cam.unwrap();
    let off = (calibrated.matrix() - session.true_r_imu_to_cam().matrix()).norm();
    assert!(off < 1e-9, "{off}");
    let sp = sequence_prior(&rec, MahonySettings::default()).unwrap();
    assert_eq!(sp.imu_to_cam_source, ImuCamSource::Calibrated);
    assert_eq!(sp.fit.r_imu_to_cam, calibrated);
    assert!(sp.fit.spread_deg < 5.0, "{}", sp.fit.spread_deg);
    assert_eq!(sp.fit.pairs as usize, sp.frames.len());
    // Lying still, the filter's gravity is the accelerometer's: the prior is the label up to
    // the sensor's bias and noise, and the residual says so.
    let worst = sp
        .frames
        .iter()
        .map(|f| f.prior_err_deg)
        .fold(0.0, f64::max);
    assert!(worst < 2.0, "{worst}");
    assert!(sp.fit.rms_residual_deg <= worst + 1e-9);

    let stray_dir = tmp.path().join("stray");
    session.write_stray(&stray_dir, PoseFrame::Arkit);
    let rec = read_recording(&stray_dir, PoseFrame::Arkit).unwrap();
    assert!(rec.imu_to_cam.is_none());
    match sequence_prior(&rec, MahonySettings::default()) {
        Err(SequencePriorError::Procrustes(ProcrustesError::Degenerate { spread_deg, .. })) => {
            assert!(spread_deg < 5.0)
        }
        other => panic!("a level Stray sequence was not refused: {other:?}"),
    }
}

/// Multiplies the accelerometer columns (`a_x, a_y, a_z`) of a Stray `imu.csv` by `factor`.
fn scale_accel_columns(path: &Path, factor: f64) {
    let text = std::fs::read_to_string(path).unwrap();
    let lines: Vec<String> = text
        .lines()
        .enumerate()
        .map(|(i, l)| {
            if i == 0 {
                return l.to_string();
            }
            let mut f: Vec<f64> = l.split(", ").map(|x| x.parse().unwrap()).collect();
            for v in &mut f[1..4] {
                *v *= factor;
            }
            f.iter()
                .map(|v| v.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        })
        .collect();
    std::fs::write(path, lines.join("\n")).unwrap();
}

fn expect_err(dir: &Path, what: &str, check: impl Fn(&RecordingError) -> bool) {
    match read_recording(dir, PoseFrame::Arkit) {
        Err(e) => assert!(check(&e), "{what}: unexpected error {e}"),
        Ok(_) => panic!("{what}: accepted"),
    }
}

#[test]
fn broken_recordings_are_rejected_with_the_reason() {
    let session = Session::new(4, 3.0);
    let tmp = tempfile::tempdir().unwrap();
    let base = tmp.path().join("base");
    session.write_stray(&base, PoseFrame::Arkit);
    let copy = |name: &str| {
        let d = tmp.path().join(name);
        std::fs::create_dir_all(&d).unwrap();
        for f in ["odometry.csv", "imu.csv", "camera_matrix.csv"] {
            std::fs::copy(base.join(f), d.join(f)).unwrap();
        }
        d
    };
    let d = copy("no_imu");
    std::fs::remove_file(d.join("imu.csv")).unwrap();
    expect_err(
        &d,
        "missing imu.csv",
        |e| matches!(e, RecordingError::Missing { path, .. } if path.ends_with("imu.csv")),
    );

    let d = copy("bad_row");
    let odo = std::fs::read_to_string(d.join("odometry.csv")).unwrap();
    let mut lines: Vec<String> = odo.lines().map(String::from).collect();
    lines[3] = lines[3].replacen(", ", ", x", 1);
    std::fs::write(d.join("odometry.csv"), lines.join("\n")).unwrap();
    expect_err(&d, "non-numeric frame", |e| {
        matches!(e, RecordingError::Malformed { line: 4, .. })
    });

    let d = copy("backwards");
    let mut lines: Vec<String> = odo.lines().map(String::from).collect();
    lines.swap(4, 5);
    std::fs::write(d.join("odometry.csv"), lines.join("\n")).unwrap();
    expect_err(&d, "backwards timestamps", |e| {
        matches!(e, RecordingError::NonMonotonic { .. })
    });

    let d = copy("bad_quat");
    let mut lines: Vec<String> = odo.lines().map(String::from).collect();
    let mut f: Vec<String> = lines[2].split(", ").map(String::from).collect();
    f[8] = "5.0".into();
    lines[2] = f.join(", ");
    std::fs::write(d.join("odometry.csv"), lines.join("\n")).unwrap();
    expect_err(
        &d,
        "non-unit quaternion",
        |e| matches!(e, RecordingError::Malformed { message, .. } if message.contains("norm")),
    );

    let d = copy("count");
    std::fs::create_dir_all(d.join("rgb")).unwrap();
    std::fs::write(d.join("rgb/000000.png"), b"").unwrap();
    expect_err(&d, "frame count", |e| {
        matches!(e, RecordingError::FrameCountMismatch { images: 1, .. })
    });

    // Medians of 0.2 (below 0.5 g in either unit) and of about 44 (above 4 g in m/s²): neither
    // g nor m/s² for anything in the hand or in flight (medians of 2-4 are a racer's thrust in g).
    for (name, factor) in [("units-low", 0.02), ("units-high", 4.5)] {
        let d = copy(name);
        scale_accel_columns(&d.join("imu.csv"), factor);
        expect_err(
            &d,
            "accelerometer unit",
            |e| matches!(e, RecordingError::Malformed { message, .. } if message.contains("unit")),
        );
    }

    // EuRoC: a T_BS that is not a rotation.
    let e = tmp.path().join("euroc_bad");
    session.write_euroc(&e);
    let yaml = e.join("mav0/cam0/sensor.yaml");
    let text = std::fs::read_to_string(&yaml)
        .unwrap()
        .replacen("data: [", "data: [2.0, ", 1);
    std::fs::write(&yaml, text).unwrap();
    expect_err(
        &e,
        "bad T_BS",
        |e| matches!(e, RecordingError::Malformed { message, .. } if message.contains("T_BS")),
    );
}

#[test]
fn accelerometer_in_g_with_ios_sign_reads_like_specific_force() {
    let session = Session::new(6, 3.0);
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("ios");
    session.write_stray(&dir, PoseFrame::Arkit);
    // Rewrite imu.csv as CoreMotion reports it: g units, opposite sign.
    scale_accel_columns(&dir.join("imu.csv"), -1.0 / 9.80665);
    let opts = StrayOptions {
        pose_frame: PoseFrame::Arkit,
        accel_sign: AccelSign::Acceleration,
        ..StrayOptions::default()
    };
    let rec = stray::read_with(&dir, &opts).unwrap();
    for (row, s) in rec.imu.rows.iter().zip(&session.samples) {
        let d = (Vector3::from(row.accel_m_s2) - s.accel_m_s2).norm();
        assert!(d < 1e-4, "accelerometer not restored: {d}");
    }
}
