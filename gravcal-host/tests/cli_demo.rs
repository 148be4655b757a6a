//! The README's main command, `gravcal demo`, end to end at a reduced size, and `gravcal
//! predict` on one of its frames: the shipped model, the real backbone, a registry panorama.
mod common;

use std::process::Command;

/// A JSON array of three numbers (a gravity vector of `predict`'s output).
fn vec3(v: &serde_json::Value) -> [f64; 3] {
    let a = v.as_array().unwrap_or_else(|| panic!("not an array: {v}"));
    assert_eq!(a.len(), 3, "{v}");
    [0, 1, 2].map(|i| a[i].as_f64().unwrap())
}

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
        "fused_vp_refined",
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
        .arg("--vp-refine")
        .output()
        .unwrap();
    assert!(p.status.success(), "{}", String::from_utf8_lossy(&p.stderr));
    let json: serde_json::Value = serde_json::from_slice(&p.stdout).unwrap();
    let tau = json["tau"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&tau));
    let g = vec3(&json["g_fused"]);
    assert!((g.iter().map(|v| v * v).sum::<f64>().sqrt() - 1.0).abs() < 1e-5);
    // The stored prior error and the CLI's agree (same label, same prior).
    let err = json["prior_error_deg"].as_f64().unwrap();
    assert!(
        (err - row.prior_err_deg).abs() < 1e-3,
        "{err} vs {}",
        row.prior_err_deg
    );
    assert!(image::open(&overlay).is_ok());
    // --vp-refine: a refined unit vector, or null where the image has too few lines near the
    // model's answer; the output error is that of the refined answer where there is one.
    // `vp_refinement` says how far to trust it, or why there is none.
    let refined = &json["g_vp_refined"];
    let vp = &json["vp_refinement"];
    if let Some(v) = refined.as_array() {
        let v: Vec<f64> = v.iter().map(|x| x.as_f64().unwrap()).collect();
        assert!((v.iter().map(|x| x * x).sum::<f64>().sqrt() - 1.0).abs() < 1e-9);
        let sigma = vp["sigma_deg"].as_f64().unwrap();
        assert!(sigma > 0.0 && sigma < 5.0, "{json}");
        assert!(vp["inliers"].as_u64().unwrap() >= 5, "{json}");
        assert!(
            vp["candidates"].as_u64() >= vp["inliers"].as_u64(),
            "{json}"
        );
        let moved = vp["moved_deg"].as_f64().unwrap();
        // `g` is the fused answer, the refinement's guide.
        let dot: f64 = g.iter().zip(&v).map(|(a, b)| a * b).sum();
        assert!(
            (dot.clamp(-1.0, 1.0).acos().to_degrees() - moved).abs() < 1e-2,
            "{json}"
        );
    } else {
        assert!(refined.is_null(), "{json}");
        assert!(
            vp["no_answer"].as_str().unwrap().contains("segments"),
            "{json}"
        );
    }
    assert!(json["output_error_deg"].as_f64().is_some());

    // The test: on the rendered frames, with each prior corrupted by 60° (the truth
    // turned about a horizontal axis), the output is closer to the truth than the prior it was
    // given. Batch input: a folder of images and a CSV of priors.
    let rgb = std::path::Path::new(&row.image)
        .parent()
        .unwrap()
        .to_path_buf();
    let mut rows = csv::Reader::from_reader(index.as_bytes());
    let mut priors = String::from("image,gx,gy,gz,gt_x,gt_y,gt_z\n");
    for r in rows.deserialize::<gravcal_host::dataset::FrameRow>() {
        let r = r.unwrap();
        let g = [r.gt_x, r.gt_y, r.gt_z];
        // Axis g × up (or g × x when g is vertical), unit; Rodrigues for a perpendicular axis.
        let mut a = [g[1], -g[0], 0.0];
        if a[0].hypot(a[1]) < 1e-3 {
            a = [0.0, g[2], -g[1]];
        }
        let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
        let a = [a[0] / n, a[1] / n, a[2] / n];
        let c = [
            a[1] * g[2] - a[2] * g[1],
            a[2] * g[0] - a[0] * g[2],
            a[0] * g[1] - a[1] * g[0],
        ];
        let (s60, c60) = 60f64.to_radians().sin_cos();
        let p: Vec<f64> = (0..3).map(|i| g[i] * c60 + c[i] * s60).collect();
        let name = std::path::Path::new(&r.image)
            .file_name()
            .unwrap()
            .to_string_lossy()
            .to_string();
        priors.push_str(&format!(
            "{name},{},{},{},{},{},{}\n",
            p[0], p[1], p[2], g[0], g[1], g[2]
        ));
    }
    let csv_path = out.path().join("corrupted-priors.csv");
    std::fs::write(&csv_path, priors).unwrap();
    // One answer per frame of the folder; `model`: `--model`, else the default.
    let predict_batch = |model: Option<std::path::PathBuf>| -> Vec<serde_json::Value> {
        let mut cmd = gravcal();
        cmd.arg("predict");
        if let Some(m) = model {
            cmd.arg("--model").arg(m);
        }
        let batch = cmd
            .arg("--image")
            .arg(&rgb)
            .arg("--priors")
            .arg(&csv_path)
            .args(["--camera", &camera])
            .output()
            .unwrap();
        assert!(
            batch.status.success(),
            "{}",
            String::from_utf8_lossy(&batch.stderr)
        );
        let answers: Vec<serde_json::Value> = String::from_utf8_lossy(&batch.stdout)
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(answers.len(), 12);
        answers
    };
    let answers = predict_batch(None);
    let (mut prior_sum, mut out_sum, mut closer) = (0.0, 0.0, 0);
    for a in &answers {
        let (pe, oe) = (
            a["prior_error_deg"].as_f64().unwrap(),
            a["output_error_deg"].as_f64().unwrap(),
        );
        assert!((pe - 60.0).abs() < 1e-3, "corrupted prior error {pe}");
        prior_sum += pe;
        out_sum += oe;
        closer += usize::from(oe < pe - 0.1);
    }
    eprintln!(
        "60°-corrupted priors: mean error {:.2}° → output {:.2}°, {closer}/12 frames closer",
        prior_sum / 12.0,
        out_sum / 12.0
    );
    assert!(
        out_sum < prior_sum - 12.0 * 0.5,
        "mean output error {:.2}°",
        out_sum / 12.0
    );
    assert!(
        closer * 2 >= answers.len(),
        "only {closer}/12 frames closer"
    );
    // The same frames through models/all-scenes (its spatial neck is part of its backbone
    // graph): its image estimate, which the corrupted prior does not touch, is far better than
    // chance on this scene (measured 13.5° mean; it chose its epoch on this scene's sessions but
    // never trained on it).
    let all_scenes = predict_batch(Some(gravcal_host::model::all_scenes_model_dir()));
    let truth: std::collections::HashMap<String, [f64; 3]> = csv::Reader::from_path(&csv_path)
        .unwrap()
        .records()
        .map(|r| {
            let r = r.unwrap();
            let v = |i: usize| r[i].parse::<f64>().unwrap();
            (r[0].to_string(), [v(4), v(5), v(6)])
        })
        .collect();
    let img_errors: Vec<f64> = all_scenes
        .iter()
        .map(|a| {
            let name = std::path::Path::new(a["image"].as_str().unwrap())
                .file_name()
                .unwrap()
                .to_string_lossy()
                .to_string();
            gravcal_host::predict::angle_deg(&vec3(&a["g_img"]), &truth[&name])
        })
        .collect();
    let mean = img_errors.iter().sum::<f64>() / 12.0;
    eprintln!("models/all-scenes on the same frames: image-only mean error {mean:.2}°");
    assert!(
        mean < 40.0,
        "models/all-scenes image-only mean error {mean:.2}°"
    );
    // Test-time augmentation over the square's symmetries is equivariant: the horizontally
    // flipped frame with the mirrored prior gives the mirrored answer (a plain photo: centred
    // principal point).
    let flipped = out.path().join("flipped.png");
    image::imageops::flip_horizontal(&image::open(&row.image).unwrap().to_rgb8())
        .save(&flipped)
        .unwrap();
    let tta = |img: &str, gx: f64| -> Vec<[f64; 3]> {
        let p = gravcal()
            .args(["predict", "--tta", "d4", "--image", img])
            .arg(format!("--prior={gx},{},{}", row.prior_y, row.prior_z))
            .output()
            .unwrap();
        assert!(p.status.success(), "{}", String::from_utf8_lossy(&p.stderr));
        let json: serde_json::Value = serde_json::from_slice(&p.stdout).unwrap();
        ["g_fused", "g_img", "g_corr"]
            .map(|k| vec3(&json[k]))
            .to_vec()
    };
    let a = tta(&row.image, row.prior_x);
    let b = tta(flipped.to_str().unwrap(), -row.prior_x);
    for (u, v) in a.iter().zip(&b) {
        let deg = gravcal_host::predict::angle_deg(u, &[-v[0], v[1], v[2]]);
        println!("D4 TTA: flipped frame's answer, mirrored back, {deg:.4}° from the frame's");
        assert!(
            deg < 0.01,
            "TTA answer vs the mirrored frame's, mirrored back: {deg}°"
        );
    }

    // Bad input: a prior of zeros is a clear error, not a panic.
    let bad = gravcal()
        .args(["predict", "--image", &row.image, "--prior=0,0,0"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("not all zero"));
}

#[test]
fn demo_on_a_mav_runs_the_mav_model_and_shows_the_default_beside_it() {
    let Some(_) = common::panoramas_and_backbone() else {
        return;
    };
    let out = tempfile::tempdir().unwrap();
    let demo = |extra: &[&str]| {
        let run = gravcal()
            .args(["demo", "--platform", "mav", "--frames", "12"])
            .args(extra)
            .arg("--out")
            .arg(out.path())
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&run.stdout).into_owned();
        assert!(
            run.status.success(),
            "{stdout}\n{}",
            String::from_utf8_lossy(&run.stderr)
        );
        stdout
    };
    let stdout = demo(&[]);
    assert!(stdout.contains("simulated MAV flight"), "{stdout}");
    // Its own gate and the hand-held default's on the same frames: the MAV gate is the more
    // closed one (the reason it exists).
    let number_after = |key: &str| -> f64 {
        let at = stdout
            .find(key)
            .unwrap_or_else(|| panic!("{key}: {stdout}"))
            + key.len();
        stdout[at..]
            .split(|c: char| !(c.is_ascii_digit() || c == '.'))
            .find(|t| !t.is_empty())
            .unwrap()
            .parse()
            .unwrap()
    };
    let own = number_after("mean gate τ ");
    let default = number_after("on the same frames: fused mean ");
    let default_tau = number_after(", mean τ ");
    assert!(own < default_tau, "{own} vs {default_tau}");
    assert!((0.0..=180.0).contains(&default));
    // A second run into the same folder with another seed evaluates its own recording only.
    demo(&["--seed", "2028"]);
    let metrics: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.path().join("report/metrics.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(metrics["frames"], 12);
    let sessions: Vec<_> = std::fs::read_dir(out.path().join("recordings"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(sessions, ["blender_courtyard-s2028"]);
}
