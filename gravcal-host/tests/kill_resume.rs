//! Issue 8's kill test for `gravcal dataset build`: SIGKILLed at seeded random moments and run
//! again, it ends with exactly the dataset an uninterrupted run writes, and no kill leaves a
//! dataset that opens but differs from it.
#![cfg(unix)]
mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Instant;

use gravcal_host::dataset::Dataset;
use gravcal_host::recording::Format;
use gravcal_host::recording_sim::{MotionPreset, RecordingSpec, simulate_recordings};

fn build(recordings: &Path, out: &Path, backbone: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_gravcal"));
    c.args(["dataset", "build"])
        .args(["--recordings".as_ref(), recordings.as_os_str()])
        .args(["--out".as_ref(), out.as_os_str()])
        .args(["--backbone".as_ref(), backbone.as_os_str()])
        .args(["--split", "0.5/0.25/0.25", "--seed", "3"])
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    c
}

/// Files of a dataset that must match byte for byte (absolute image paths are in the CSVs, and
/// both datasets are built from the same recordings, so those match too).
fn dataset_files(root: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(root).unwrap().to_string_lossy().into_owned();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn killed_dataset_build_resumes_to_the_uninterrupted_result() {
    let Some(backbone) = common::backbone() else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    common::structured_panorama(tmp.path());
    let pano = tmp.path().join("scene.png");
    let recs = tmp.path().join("recs");
    let spec = RecordingSpec {
        preset: MotionPreset::Handheld,
        format: Format::Stray,
        width: 160,
        height: 120,
        frames: 8,
        duration_s: Some(30.0),
        supersample: 1,
        ..RecordingSpec::default()
    };
    let outcomes = simulate_recordings(&[pano], &recs, 6, 21, &spec, &|_| {})
        .unwrap()
        .sessions;
    assert_eq!(outcomes.len(), 6);

    let reference = tmp.path().join("reference");
    let t0 = Instant::now();
    assert!(
        build(&recs, &reference, &backbone)
            .status()
            .unwrap()
            .success()
    );
    let full = t0.elapsed();
    let expected = dataset_files(&reference);
    let reference_ds = Dataset::open(&reference, None).unwrap();

    let out = tmp.path().join("killed");
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut kills = 0;
    for _ in 0..5 {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        // Early in the run: each resumed run has less left to do than the first.
        let frac = 0.02 + 0.4 * (state % 1000) as f64 / 1000.0;
        let mut child = build(&recs, &out, &backbone).spawn().unwrap();
        std::thread::sleep(full.mul_f64(frac));
        if child.try_wait().unwrap().is_none() {
            child.kill().unwrap(); // SIGKILL on Unix
            kills += 1;
        }
        child.wait().unwrap();
        // A dataset that opens after a kill is the complete one.
        if let Ok(ds) = Dataset::open(&out, None) {
            assert_eq!(ds.rows, reference_ds.rows);
            assert_eq!(ds.features, reference_ds.features);
        }
    }
    assert!(
        kills >= 2,
        "only {kills} of 5 builds were still running when killed"
    );
    // What a kill between creating and renaming a temporary file leaves (whether the kills
    // above hit that moment depends on the machine's timing): the final run removes it.
    let stale = out.join("sessions").join(".gravcal-killed.tmp");
    std::fs::create_dir_all(stale.parent().unwrap()).unwrap();
    std::fs::write(&stale, b"half-written").unwrap();
    assert!(build(&recs, &out, &backbone).status().unwrap().success());
    assert!(!stale.exists(), "the stale temporary file is removed");
    let got = dataset_files(&out);
    let names = |v: &[(String, Vec<u8>)]| v.iter().map(|f| f.0.clone()).collect::<Vec<_>>();
    assert_eq!(names(&got), names(&expected), "same files, no leftovers");
    for ((name, a), (_, b)) in got.iter().zip(&expected) {
        assert!(a == b, "{name} differs from the uninterrupted build's");
    }
}
