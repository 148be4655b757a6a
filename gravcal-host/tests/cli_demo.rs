//! The README's main command, `gravcal demo`, end to end at a reduced size, and `gravcal
//! predict` on one of its frames: the shipped model, the real backbone, a registry panorama.
mod common;

use std::process::Command;

fn gravcal() -> Command {
    Command::new(env!("CARGO_BIN_EXE_gravcal"))
}

#[test]
fn demo_runs_end_to_end_and_predict_answers() {
    // The panoramas and the pinned weights; the commands find the model's own backbone
    // (the shipped model's fine-tuned tail is written onto the pinned checkpoint on first use).
    let Some(_) = common::panoramas_and_backbone() else {
        return;
    };
    let out = tempfile::tempdir().unwrap();
    let run = gravcal()
        .args(["demo", "--frames", "12"])
        .arg("--out")
        .arg(out.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(stdout.contains("| IMU prior |") && stdout.contains("| ours, fused |"));
    let report = out.path().join("report");
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("metrics.json")).unwrap())
            .unwrap();
    assert_eq!(metrics["frames"], 12);
    for k in [
        "imu_prior",
        "fused",
        "fused_int8",
        "image_only",
        "assume_upright",
    ] {
        let mean = metrics["methods"][k]["mean"].as_f64().unwrap();
        assert!((0.0..=180.0).contains(&mean), "{k}: {mean}");
    }
    assert!(report.join("tilt_bins.png").is_file());
    let overlays: Vec<_> = std::fs::read_dir(report.join("overlays"))
        .unwrap()
        .collect();
    assert!(!overlays.is_empty());

    // predict on the first frame with its stored prior, through the CLI.
    let index = std::fs::read_to_string(out.path().join("dataset/index.csv")).unwrap();
    let mut rd = csv::Reader::from_reader(index.as_bytes());
    let row = rd
        .deserialize::<gravcal_host::dataset::FrameRow>()
        .next()
        .unwrap()
        .unwrap();
    let cam: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(
            out.path()
                .join("dataset/sessions")
                .join(&row.session)
                .join("camera.json"),
        )
        .unwrap(),
    )
    .unwrap();
    let camera = format!("{},{},{},{}", cam["fx"], cam["fy"], cam["cx"], cam["cy"]);
    let overlay = out.path().join("overlay.png");
    let p = gravcal()
        .args(["predict", "--image", &row.image, "--camera", &camera])
        .arg(format!(
            "--prior={},{},{}",
            row.prior_x, row.prior_y, row.prior_z
        ))
        .arg(format!("--gt={},{},{}", row.gt_x, row.gt_y, row.gt_z))
        .arg("--overlay")
        .arg(&overlay)
        .output()
        .unwrap();
    assert!(p.status.success(), "{}", String::from_utf8_lossy(&p.stderr));
    let json: serde_json::Value = serde_json::from_slice(&p.stdout).unwrap();
    let tau = json["tau"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&tau));
    let g: Vec<f64> = json["g_fused"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!((g.iter().map(|v| v * v).sum::<f64>().sqrt() - 1.0).abs() < 1e-5);
    // The stored prior error and the CLI's agree (same label, same prior).
    let err = json["prior_error_deg"].as_f64().unwrap();
    assert!(
        (err - row.prior_err_deg).abs() < 1e-3,
        "{err} vs {}",
        row.prior_err_deg
    );
    assert!(image::open(&overlay).is_ok());
    // Bad input: a prior of zeros is a clear error, not a panic.
    let bad = gravcal()
        .args(["predict", "--image", &row.image, "--prior=0,0,0"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("not all zero"));
}
