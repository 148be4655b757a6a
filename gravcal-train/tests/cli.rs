//! The `gravcal-train` binary's no-training modes end to end: `--recalibrate` and
//! `--requantize` write a model folder that loads, refuse options that would train, and report
//! bad input as one line on stderr with a failing exit status.

use gravcal_train::export::load_model_dir;
use std::ffi::OsStr;
use std::path::Path;
use std::process::{Command, Output};

fn gravcal_train(args: &[&dyn AsRef<OsStr>]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gravcal-train"))
        .args(args.iter().map(|a| a.as_ref()))
        .output()
        .unwrap()
}

/// `gravcal-train --MODE MODEL --dataset DS --out OUT EXTRA...`.
fn no_train(mode: &str, model: &Path, ds: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args: Vec<&dyn AsRef<OsStr>> = vec![&mode, &model, &"--dataset", &ds, &"--out", &out];
    args.extend(extra.iter().map(|e| e as &dyn AsRef<OsStr>));
    gravcal_train(&args)
}

#[test]
fn recalibrate_and_requantize_from_the_command_line() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    gravcal_train::synthetic::make_dataset(&ds, 12, 30, 32, 2).unwrap();
    let model = tmp.path().join("model");
    let o = gravcal_train(&[
        &"--dataset",
        &ds,
        &"--out",
        &model,
        &"--epochs",
        &"2",
        &"--hidden",
        &"8,16,16",
        &"--lr-heads",
        &"1e-3",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    let re = tmp.path().join("re");
    let o = no_train("--recalibrate", &model, &ds, &re, &["--gate-margin", "0"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("on top of the model's"), "{err}");
    let m = load_model_dir(&re).unwrap().manifest;
    assert_eq!(m["recalibrated"]["margin_z"], 0.0);
    assert!(
        m["recalibrated"]["command_line"]
            .as_str()
            .unwrap()
            .contains("--recalibrate"),
        "{m}"
    );

    let rq = tmp.path().join("rq");
    let o = no_train("--requantize", &re, &ds, &rq, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        std::fs::read(rq.join("heads_int8.gchd")).unwrap(),
        std::fs::read(re.join("heads_int8.gchd")).unwrap(),
        "requantizing the recalibrated folder from the same data gives its blob"
    );

    // Options that would train are refused by the argument parser, before anything runs.
    let no = tmp.path().join("no");
    let o = no_train("--recalibrate", &model, &ds, &no, &["--epochs", "3"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("cannot be used with"));
    // A missing model folder: one line naming it, exit status 1, nothing written.
    let o = no_train("--recalibrate", &tmp.path().join("missing"), &ds, &no, &[]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.starts_with("gravcal-train: ") && err.contains("missing"),
        "{err}"
    );
    assert!(!no.exists());
}
