//! Stray Scanner `rgb.mp4`: the simulator writes the app's HEVC video through ffmpeg and the
//! reader decodes it back, frame for frame, into the frames an `rgb/` folder would give.
//!
//! Needs the `ffmpeg` program (Debian's `ffmpeg`; `scripts/test` installs it). Without it the
//! test skips with a message, unless `GRAVCAL_REQUIRE_FFMPEG=1`, where it fails.
mod common;

use gravcal_host::recording::stray::{self, StrayOptions};
use gravcal_host::recording::video;
use gravcal_host::recording::{PoseFrame, RecordingError};
use gravcal_host::recording_sim::{MotionPreset, RecordingSpec, simulate_recording};

fn ffmpeg_or_skip() -> bool {
    if video::ffmpeg_available() {
        return true;
    }
    if std::env::var("GRAVCAL_REQUIRE_FFMPEG").is_ok_and(|v| v == "1") {
        panic!(
            "GRAVCAL_REQUIRE_FFMPEG=1 but `{}` does not run",
            video::ffmpeg_program()
        );
    }
    eprintln!("SKIPPED: the ffmpeg program is not installed (apt-get install ffmpeg)");
    false
}

fn mean_abs_diff(a: &image::RgbImage, b: &image::RgbImage) -> f64 {
    let sum: u64 = a
        .as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(x, y)| (*x as i64 - *y as i64).unsigned_abs())
        .sum();
    sum as f64 / a.as_raw().len() as f64
}

#[test]
fn rgb_mp4_round_trips_through_simulator_and_reader() {
    if !ffmpeg_or_skip() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let pano = common::structured_panorama(tmp.path());
    let spec = RecordingSpec {
        preset: MotionPreset::Handheld,
        width: 160,
        height: 120,
        frames: 12,
        duration_s: Some(20.0),
        supersample: 1,
        ..RecordingSpec::default()
    };
    let folder = tmp.path().join("folder");
    let movie = tmp.path().join("movie");
    simulate_recording(&pano, &folder, 3, &spec).unwrap();
    simulate_recording(
        &pano,
        &movie,
        3,
        &RecordingSpec {
            video: true,
            ..spec.clone()
        },
    )
    .unwrap();
    assert!(movie.join("rgb.mp4").is_file() && !movie.join("rgb").exists());
    // No scratch folder is left behind.
    let leftovers: Vec<_> = std::fs::read_dir(&movie)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");

    let cache = tmp.path().join("cache");
    let opts = StrayOptions {
        pose_frame: PoseFrame::Arkit,
        video_cache: Some(cache.clone()),
        ..StrayOptions::default()
    };
    let from_video = stray::read_with(&movie, &opts).unwrap();
    let from_folder = stray::read_with(&folder, &opts).unwrap();
    assert_eq!(from_video.frames.len(), 12);
    for (v, f) in from_video.frames.iter().zip(&from_folder.frames) {
        assert_eq!(v.r_world_cam, f.r_world_cam, "same poses");
        let a = image::open(v.image.as_ref().unwrap()).unwrap().into_rgb8();
        let b = image::open(f.image.as_ref().unwrap()).unwrap().into_rgb8();
        assert_eq!(a.dimensions(), (160, 120));
        // HEVC at CRF 18 after JPEG: close to the JPEG frame, and much closer than to the
        // neighbouring frame (so frames are neither dropped, duplicated nor reordered).
        let d = mean_abs_diff(&a, &b);
        assert!(d < 6.0, "frame {}: mean |diff| {d:.2}", v.index);
    }
    let first = image::open(from_video.frames[0].image.as_ref().unwrap())
        .unwrap()
        .into_rgb8();
    let last_jpeg = image::open(from_folder.frames[11].image.as_ref().unwrap())
        .unwrap()
        .into_rgb8();
    let jpeg0 = image::open(from_folder.frames[0].image.as_ref().unwrap())
        .unwrap()
        .into_rgb8();
    assert!(mean_abs_diff(&first, &last_jpeg) > 2.0 * mean_abs_diff(&first, &jpeg0));

    // Decoded once: a second read reuses the cached frames.
    let before = std::fs::read_dir(&cache).unwrap().count();
    let again = stray::read_with(&movie, &opts).unwrap();
    assert_eq!(again.frames[5].image, from_video.frames[5].image);
    assert_eq!(std::fs::read_dir(&cache).unwrap().count(), before);

    // A video with fewer frames than poses is a typed mismatch, not silent misalignment.
    let short = tmp.path().join("short");
    std::fs::create_dir_all(&short).unwrap();
    for f in ["odometry.csv", "imu.csv", "camera_matrix.csv"] {
        std::fs::copy(movie.join(f), short.join(f)).unwrap();
    }
    let few: Vec<_> = from_folder.frames[..5]
        .iter()
        .map(|f| f.image.clone().unwrap())
        .collect();
    video::encode_frames(&few, 30.0, &short.join("rgb.mp4")).unwrap();
    match stray::read_with(&short, &opts) {
        Err(RecordingError::FrameCountMismatch { poses, images, .. }) => {
            assert_eq!((poses, images), (12, 5));
        }
        other => panic!("expected a frame-count mismatch, got {other:?}"),
    }

    // Not a video at all: ffmpeg's own message, naming the file.
    let broken = tmp.path().join("broken");
    std::fs::create_dir_all(&broken).unwrap();
    for f in ["odometry.csv", "imu.csv", "camera_matrix.csv"] {
        std::fs::copy(movie.join(f), broken.join(f)).unwrap();
    }
    std::fs::write(
        broken.join("rgb.mp4"),
        b"\x00\x00\x00\x18ftypmp42 truncated",
    )
    .unwrap();
    let err = stray::read_with(&broken, &opts).unwrap_err();
    assert!(
        matches!(err, RecordingError::Video(video::VideoError::Ffmpeg { .. })),
        "{err}"
    );
    assert!(err.to_string().contains("rgb.mp4"), "{err}");
}
