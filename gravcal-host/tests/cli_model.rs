//! `gravcal model blob`, run as a user would: the blobs a firmware build embeds.
use std::process::Command;

use gravcal_host::heads_blob::HeadsWeights;
use gravcal_host::model::default_model_dir;
use gravcal_nostd::blob::{HeadsBlob, Precision};

fn gravcal() -> Command {
    Command::new(env!("CARGO_BIN_EXE_gravcal"))
}

#[test]
fn model_blob_writes_the_default_heads_in_both_precisions() {
    let dir = tempfile::tempdir().unwrap();
    let model = default_model_dir();
    let weights =
        HeadsWeights::from_safetensors(&std::fs::read(model.join("weights.safetensors")).unwrap())
            .unwrap();
    for (precision, expected) in [
        ("f32", weights.to_f32_blob().unwrap()),
        (
            "int8",
            std::fs::read(model.join("heads_int8.gchd")).unwrap(),
        ),
    ] {
        let out = dir.path().join(format!("{precision}.gchd"));
        let run = gravcal()
            .args(["model", "blob", "--precision", precision, "--out"])
            .arg(&out)
            .output()
            .unwrap();
        assert!(
            run.status.success(),
            "{}",
            String::from_utf8_lossy(&run.stderr)
        );
        let bytes = std::fs::read(&out).unwrap();
        assert_eq!(bytes, expected, "{precision}");
        let blob = HeadsBlob::parse(&bytes).unwrap();
        assert_eq!(blob.dims(), weights.dims);
        let want = if precision == "f32" {
            Precision::F32
        } else {
            Precision::Int8
        };
        assert_eq!(blob.precision(), want);
    }
    // A folder that is not a model: a clear error naming the file, and no output written.
    let out = dir.path().join("none.gchd");
    let run = gravcal()
        .args(["model", "blob", "--precision", "f32", "--model"])
        .arg(dir.path())
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("manifest.json"), "{err}");
    assert!(!out.exists());
}
