//! Simulated drone recordings (`gravcal simulate --motion mav|fpv`) look the way a drone's
//! camera does: forward (tilted up on the FPV racer), not down at the floor as a phone's rear
//! camera would on a level vehicle; and the prior pipeline reads them back from the EuRoC
//! layout. No downloaded assets needed.
mod common;

use gravcal_host::labels::{gravity_label, tilt_deg};
use gravcal_host::recording::{Format, euroc};
use gravcal_host::recording_sim::{MotionPreset, RecordingSpec, simulate_recording};
use gravcal_host::sequence_prior::sequence_prior;
use gravcal_host::session_sim::FPV_CAMERA_UPTILT_DEG;
use gravcal_nostd::mahony::MahonySettings;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn drone_cameras_look_forward_and_their_priors_work() {
    let tmp = tempfile::tempdir().unwrap();
    let pano = common::structured_panorama(tmp.path());
    for (preset, seed) in [(MotionPreset::Mav, 11), (MotionPreset::Fpv, 12)] {
        let root = tmp.path().join(format!("{preset:?}"));
        let spec = RecordingSpec {
            preset,
            format: Format::Euroc,
            width: 96,
            height: 72,
            frames: 30,
            duration_s: Some(30.0),
            supersample: 1,
            ..RecordingSpec::default()
        };
        simulate_recording(&pano, &root, seed, &spec).unwrap();
        let rec = euroc::read(&root).unwrap();
        let tilts: Vec<f64> = rec
            .frames
            .iter()
            .map(|f| tilt_deg(&gravity_label(&f.r_world_cam)))
            .collect();
        let med = median(tilts.clone());
        println!("{preset:?}: label tilt median {med:.1}°");
        match preset {
            // Cruise banks and pitches by tens of degrees at most: the view stays near level.
            MotionPreset::Mav => assert!(med < 30.0, "MAV median tilt {med}°"),
            // The racer's up-tilted camera sees the world tilted by about that much in level
            // flight, more in its rolls and flips.
            _ => assert!(
                med > FPV_CAMERA_UPTILT_DEG - 15.0 && med < 90.0,
                "FPV median tilt {med}°"
            ),
        }
        let sp = sequence_prior(&rec, MahonySettings::default()).unwrap();
        assert_eq!(sp.frames.len(), rec.frames.len());
        let err = median(sp.frames.iter().map(|f| f.prior_err_deg).collect());
        println!("{preset:?}: prior error median {err:.2}°");
        // The Mahony prior's own error on these profiles (`gravcal demo-imu`: median 5.4° in
        // cruise, 30° in FPV racing, whose sustained accelerations pull the accelerometer off
        // gravity), carried into the camera frame by the fitted mount.
        let bound = if preset == MotionPreset::Mav {
            10.0
        } else {
            45.0
        };
        assert!(err < bound, "{preset:?}: prior error median {err}°");
    }
}

#[test]
fn fpv_recordings_in_the_stray_layout_read_back() {
    // A racer's median specific force is about 2 g (sustained thrust): the Stray reader's unit
    // detection must still tell g from m/s² (it once accepted medians below 2 g / 20 m/s² only
    // and refused more than half of the simulated FPV sessions).
    use gravcal_host::recording::stray;
    let tmp = tempfile::tempdir().unwrap();
    let pano = common::structured_panorama(tmp.path());
    for seed in 1..=4 {
        let root = tmp.path().join(format!("fpv{seed}"));
        let spec = RecordingSpec {
            preset: MotionPreset::Fpv,
            format: Format::Stray,
            width: 64,
            height: 48,
            frames: 10,
            duration_s: Some(20.0),
            supersample: 1,
            ..RecordingSpec::default()
        };
        simulate_recording(&pano, &root, seed, &spec).unwrap();
        let rec = stray::read(&root, gravcal_host::recording::PoseFrame::default())
            .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        let mags: Vec<f64> = rec
            .imu
            .rows
            .iter()
            .map(|r| {
                let a = r.accel_m_s2;
                ((a[0] * a[0] + a[1] * a[1] + a[2] * a[2]) as f64).sqrt()
            })
            .collect();
        let med = median(mags);
        println!("seed {seed}: median specific force {med:.2} m/s²");
        assert!((5.0..40.0).contains(&med), "read in m/s²: {med}");
    }
}
