//! Issue 8's kill test for the trainer: `gravcal-train` SIGKILLed at seeded random moments,
//! then run again to completion, gives the same model as an uninterrupted run, and no kill
//! ever leaves a model folder that loads but is not a complete model.
#![cfg(unix)]

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Instant;

use gravcal_train::export::load_model_dir;

const FILES: [&str; 2] = ["heads_int8.gchd", "weights.safetensors"];

fn command(dataset: &Path, out: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_gravcal-train"));
    c.args(["--dataset".as_ref(), dataset.as_os_str()])
        .args(["--out".as_ref(), out.as_os_str()])
        .args(["--epochs", "40", "--seed", "4", "--hidden", "16,32,32"])
        .args(["--lr-heads", "1e-3", "--calibration-frames", "200"])
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    c
}

/// Either no model folder, or one whose files all belong to one finished run.
fn check_consistent(out: &Path, reference: &Path) {
    if !out.exists() {
        return;
    }
    let loaded = load_model_dir(out).expect("a model folder that exists must load");
    assert!(loaded.manifest["dims"].is_object());
    for f in FILES {
        assert_eq!(
            std::fs::read(out.join(f)).unwrap(),
            std::fs::read(reference.join(f)).unwrap(),
            "{f} differs from the uninterrupted run's"
        );
    }
}

#[test]
fn killed_training_restarts_to_the_uninterrupted_result() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    gravcal_train::synthetic::make_dataset(&ds, 12, 60, 256, 9).unwrap();

    let reference = tmp.path().join("reference");
    let t0 = Instant::now();
    let status = command(&ds, &reference).status().unwrap();
    let full = t0.elapsed();
    assert!(status.success());
    eprintln!("uninterrupted run: {full:?}");

    let out = tmp.path().join("killed");
    // Seeded kill moments spread over the run (xorshift; reproducible).
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut kills = 0;
    for _ in 0..4 {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        let frac = 0.05 + 0.9 * (state % 1000) as f64 / 1000.0;
        let mut child = command(&ds, &out).spawn().unwrap();
        std::thread::sleep(full.mul_f64(frac));
        if child.try_wait().unwrap().is_none() {
            child.kill().unwrap(); // SIGKILL on Unix
            kills += 1;
        }
        child.wait().unwrap();
        check_consistent(&out, &reference);
    }
    assert!(
        kills >= 2,
        "only {kills} of 4 runs were still running when killed"
    );
    assert!(command(&ds, &out).status().unwrap().success());
    check_consistent(&out, &reference);
    assert!(out.join("manifest.json").is_file());
    // No staging or old copies are left beside the model.
    let names: Vec<String> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().all(|n| !n.starts_with('.')), "{names:?}");
}
