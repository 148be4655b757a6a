//! The simulator's label-exact augmentations at the recording level: `--colour-jitter` changes
//! the colours of the frames and nothing else (same IMU stream, same poses, same brightness
//! on average), and `--mirror` sessions are named and grouped with their panorama's scene.
//! No downloaded assets needed.
mod common;

use gravcal_host::recording::{Format, PoseFrame, stray};
use gravcal_host::recording_sim::{RecordingSpec, scene_of, simulate_recording};

fn spec(colour_jitter: bool) -> RecordingSpec {
    RecordingSpec {
        format: Format::Stray,
        width: 64,
        height: 48,
        frames: 6,
        duration_s: Some(10.0),
        supersample: 1,
        colour_jitter,
        ..RecordingSpec::default()
    }
}

fn channel_means(path: &std::path::Path) -> [f64; 3] {
    let img = image::open(path).unwrap().into_rgb8();
    let mut m = [0.0f64; 3];
    for p in img.pixels() {
        for (acc, &v) in m.iter_mut().zip(&p.0) {
            *acc += v as f64;
        }
    }
    m.map(|v| v / (img.width() * img.height()) as f64)
}

#[test]
fn colour_jitter_changes_colours_only() {
    let tmp = tempfile::tempdir().unwrap();
    let pano = common::structured_panorama(tmp.path());
    let (a, b) = (tmp.path().join("plain"), tmp.path().join("jitter"));
    simulate_recording(&pano, &a, 5, &spec(false)).unwrap();
    simulate_recording(&pano, &b, 5, &spec(true)).unwrap();
    for f in ["imu.csv", "odometry.csv", "camera_matrix.csv"] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f}: the session is the same"
        );
    }
    let read = |p: &std::path::Path| stray::read(p, PoseFrame::Arkit).unwrap();
    let (ra, rb) = (read(&a), read(&b));
    assert_eq!(ra.frames.len(), rb.frames.len());
    let mut max_ratio_change = 0.0f64;
    for i in 0..6 {
        let name = format!("rgb/{i:06}.jpg");
        let (ma, mb) = (channel_means(&a.join(&name)), channel_means(&b.join(&name)));
        // Green is untouched (up to noise and JPEG); red/green or blue/green moves.
        assert!(
            (ma[1] - mb[1]).abs() < 3.0,
            "frame {i}: green {ma:?} vs {mb:?}"
        );
        for k in [0, 2] {
            let change = ((mb[k] / mb[1]) / (ma[k] / ma[1])).ln().abs();
            max_ratio_change = max_ratio_change.max(change);
        }
    }
    assert!(
        max_ratio_change > 0.05,
        "colour ratios should move: {max_ratio_change}"
    );
}

#[test]
fn mirrored_sessions_belong_to_their_scene() {
    let tmp = tempfile::tempdir().unwrap();
    // `structured_panorama` writes `scene.png` into the folder it is given.
    common::structured_panorama(tmp.path());
    let dir = tmp.path().join("panos");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("room_1k.png");
    std::fs::copy(tmp.path().join("scene.png"), &file).unwrap();
    let out = tmp.path().join("recs");
    let s = RecordingSpec {
        mirror: true,
        ..spec(false)
    };
    let o = gravcal_host::recording_sim::simulate_recordings(&[file], &out, 1, 3, &s, &|_| {})
        .unwrap()
        .sessions;
    let name = &o[0].name;
    assert!(name.starts_with("room_1k~mirror-s"), "{name}");
    assert!(out.join(name).join("imu.csv").is_file());
    assert_eq!(gravcal_host::panorama::scene_of(&scene_of(name)), "room");
}
