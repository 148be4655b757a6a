//! The `gravcal-train` binary's no-training modes end to end: `--recalibrate` and
//! `--requantize` write a model folder that loads, refuse options that would train, and report
//! bad input as one line on stderr with a failing exit status.

use gravcal_train::export::load_model_dir;
use std::path::Path;
use std::process::{Command, Output};

fn gravcal_train(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gravcal-train"))
        .args(args)
        .output()
        .unwrap()
}

fn os(p: &Path) -> &std::ffi::OsStr {
    p.as_os_str()
}

#[test]
fn recalibrate_and_requantize_from_the_command_line() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    gravcal_train::synthetic::make_dataset(&ds, 12, 30, 32, 2).unwrap();
    let model = tmp.path().join("model");
    let o = gravcal_train(&[
        "--dataset".as_ref(),
        os(&ds),
        "--out".as_ref(),
        os(&model),
        "--epochs".as_ref(),
        "2".as_ref(),
        "--hidden".as_ref(),
        "8,16,16".as_ref(),
        "--lr-heads".as_ref(),
        "1e-3".as_ref(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    let re = tmp.path().join("re");
    let o = gravcal_train(&[
        "--recalibrate".as_ref(),
        os(&model),
        "--dataset".as_ref(),
        os(&ds),
        "--out".as_ref(),
        os(&re),
        "--gate-margin".as_ref(),
        "0".as_ref(),
    ]);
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
    let o = gravcal_train(&[
        "--requantize".as_ref(),
        os(&re),
        "--dataset".as_ref(),
        os(&ds),
        "--out".as_ref(),
        os(&rq),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        std::fs::read(rq.join("heads_int8.gchd")).unwrap(),
        std::fs::read(re.join("heads_int8.gchd")).unwrap(),
        "requantizing the recalibrated folder from the same data gives its blob"
    );

    // Options that would train are refused by the argument parser, before anything runs.
    let o = gravcal_train(&[
        "--recalibrate".as_ref(),
        os(&model),
        "--dataset".as_ref(),
        os(&ds),
        "--out".as_ref(),
        os(&tmp.path().join("no")),
        "--epochs".as_ref(),
        "3".as_ref(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("cannot be used with"));
    // A missing model folder: one line naming it, exit status 1, nothing written.
    let o = gravcal_train(&[
        "--recalibrate".as_ref(),
        os(&tmp.path().join("missing")),
        "--dataset".as_ref(),
        os(&ds),
        "--out".as_ref(),
        os(&tmp.path().join("no")),
    ]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.starts_with("gravcal-train: ") && err.contains("missing"),
        "{err}"
    );
    assert!(!tmp.path().join("no").exists());
}
