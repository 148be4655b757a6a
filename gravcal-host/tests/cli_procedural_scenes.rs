//! `gravcal procedural-scenes`, run as a user would, then a recording simulated in one of its
//! rooms: the rooms are panoramas like any other, and their sessions' labels are exact
//! (gravity in the camera frame from the simulated pose, the same path as real panoramas).
//! No downloaded assets needed.
use std::process::Command;

use gravcal_host::panorama::{Panorama, list_panoramas};
use gravcal_host::recording::{Format, PoseFrame, stray};
use gravcal_host::recording_sim::{RecordingSpec, simulate_recording};

fn gravcal() -> Command {
    Command::new(env!("CARGO_BIN_EXE_gravcal"))
}

#[test]
fn rooms_are_written_and_simulate_like_any_panorama() {
    let tmp = tempfile::tempdir().unwrap();
    let rooms = tmp.path().join("rooms");
    let previews = tmp.path().join("previews");
    let run = gravcal()
        .args([
            "procedural-scenes",
            "--count",
            "2",
            "--seed",
            "4",
            "--width",
            "128",
        ])
        .arg("--out")
        .arg(&rooms)
        .arg("--preview")
        .arg(&previews)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let files = list_panoramas(&rooms).unwrap();
    assert_eq!(files.len(), 2, "{files:?}");
    assert_eq!(std::fs::read_dir(&previews).unwrap().count(), 2);
    let pano = Panorama::load(&files[0]).unwrap();
    assert!(pano.hdr && pano.median_luminance() > 0.0);

    let rec = tmp.path().join("rec");
    let spec = RecordingSpec {
        format: Format::Stray,
        width: 64,
        height: 48,
        frames: 4,
        duration_s: Some(8.0),
        supersample: 1,
        ..RecordingSpec::default()
    };
    simulate_recording(&pano, &rec, 3, &spec).unwrap();
    let r = stray::read(&rec, PoseFrame::Arkit).unwrap();
    assert_eq!(r.frames.len(), 4);
}

#[test]
fn bad_settings_fail_with_a_message_and_write_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("rooms");
    for args in [["--count", "0"], ["--width", "99"]] {
        let run = gravcal()
            .arg("procedural-scenes")
            .args(args)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(!run.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&run.stderr);
        assert!(err.contains("procedural scenes"), "{args:?}: {err}");
    }
    assert!(!out.exists() || std::fs::read_dir(&out).unwrap().count() == 0);
}
