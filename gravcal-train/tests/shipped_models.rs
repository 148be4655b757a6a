//! The shipped models: `models/mav` is `models/default` with its recalibrated gate folded in,
//! and nothing else changed; `models/all-scenes` trained on every scene of the default's splits,
//! was chosen on scenes the default never saw, and fitted its gate out of fold.
use std::path::{Path, PathBuf};

use gravcal_host::heads_blob::{SplitMix64, synthetic_features};
use gravcal_host::model::Model;
use gravcal_nostd::geometry::UnitVec3;
use gravcal_train::export::load_model_dir;
use gravcal_train::gate_calibration::GateCalibration;

fn models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models")
}

fn gate(v: &serde_json::Value) -> GateCalibration {
    serde_json::from_value(v.clone()).unwrap()
}

#[test]
fn the_mav_model_is_the_default_with_its_recalibrated_gate_folded_in() {
    let default = load_model_dir(&models().join("default")).unwrap();
    let mav = load_model_dir(&models().join("mav")).unwrap();
    let rec = &mav.manifest["recalibrated"];
    let relative = gate(&rec["chosen_relative_to_previous"]);
    // The folded weights are exactly the default's with the relative setting applied, and the
    // manifest's composed setting is the default's followed by it.
    assert_eq!(relative.fold(&default.weights), mav.weights);
    assert_eq!(
        gate(&default.manifest["gate_calibration"]["chosen"]).then(&relative),
        gate(&mav.manifest["gate_calibration"]["chosen"])
    );
    assert_eq!(
        rec["previous"]["gate_calibration"],
        default.manifest["gate_calibration"]
    );
    // The gate only closes (τ's logit lowered, its scale kept), and the correction is unchanged.
    assert_eq!(relative.delta_scale, 1.0);
    assert_eq!(relative.tau_scale, 1.0);
    assert!(relative.tau_bias < 0.0, "{relative:?}");
    // The same backbone: the tail file byte for byte, the same ONNX id and sha256.
    let tail = |m: &str| std::fs::read(models().join(m).join("backbone_tail.safetensors")).unwrap();
    assert!(tail("default") == tail("mav"));
    assert_eq!(mav.manifest["backbone"], default.manifest["backbone"]);
    assert_eq!(mav.manifest["dims"], default.manifest["dims"]);
    // What it was fitted for: on its MAV validation split it is not worse than the prior.
    let v = &mav.manifest["validation"]["variants"];
    assert!(
        v["fused"]["mean"].as_f64().unwrap() <= v["prior"]["mean"].as_f64().unwrap(),
        "{v}"
    );
    assert_eq!(rec["validation_frames"], 480);
}

#[test]
fn the_mav_model_trusts_the_image_less_than_the_default_in_both_precisions() {
    let default = Model::load(&models().join("default")).unwrap();
    let mav = Model::load(&models().join("mav")).unwrap();
    let bias = gate(
        &load_model_dir(&models().join("mav")).unwrap().manifest["recalibrated"]
            ["chosen_relative_to_previous"],
    )
    .tau_bias;
    let c = default.feature_dim();
    assert_eq!(mav.feature_dim(), c);
    let logit = |t: f32| (t / (1.0 - t)).ln();
    let angle = |a: &UnitVec3, b: &UnitVec3| a.cross(b).norm().atan2(a.dot(b));
    let mut rng = SplitMix64(7);
    let mut checked = 0;
    for _ in 0..64 {
        let g = rng.unit();
        let prior = [g[0] as f64, g[1] as f64, g[2] as f64];
        let f = synthetic_features(&mut rng, c);
        for int8 in [false, true] {
            let d = default.estimate(prior, &f, int8).unwrap();
            let m = mav.estimate(prior, &f, int8).unwrap();
            assert!(m.tau < d.tau, "int8 {int8}: {} vs {}", m.tau, d.tau);
            if !int8 && d.tau > 1e-4 && d.tau < 1.0 - 1e-4 {
                // In f32 the gate's logit is the default's moved by the relative bias.
                let moved = logit(m.tau) - logit(d.tau);
                assert!((moved - bias).abs() < 1e-2, "{moved} vs {bias}");
                checked += 1;
            }
            // Neither corrects the prior (s_δ 0 in both), so the fused direction lies between
            // the prior and the image, nearer the prior for the MAV gate.
            assert!(angle(&m.g_corr, &d.g_corr) < 1e-4);
            assert!(angle(&m.g_cam, &m.g_corr) <= angle(&d.g_cam, &d.g_corr) + 1e-4);
        }
    }
    assert!(checked > 32, "{checked} unsaturated gates");
}

/// Scene names of a manifest's `data.<key>`, a mirrored entry under its scene's name.
fn scenes(manifest: &serde_json::Value, key: &str) -> Vec<String> {
    manifest["data"][key]
        .as_array()
        .unwrap_or_else(|| panic!("data.{key}"))
        .iter()
        .map(|s| {
            s.as_str()
                .unwrap()
                .trim_end_matches(" (mirrored)")
                .to_string()
        })
        .collect()
}

#[test]
fn the_all_scenes_model_trained_on_the_defaults_splits_and_fitted_its_gate_out_of_fold() {
    let default = load_model_dir(&models().join("default")).unwrap();
    let all = load_model_dir(&models().join("all-scenes")).unwrap();
    let trained = scenes(&all.manifest, "train_scenes");
    assert_eq!(trained.len(), 63);
    for key in ["train_scenes", "val_scenes", "test_scenes"] {
        for s in scenes(&default.manifest, key) {
            assert!(trained.contains(&s), "{s} of the default's {key}");
        }
    }
    // Chosen on the seven registry scenes that the default has in no split.
    let val = scenes(&all.manifest, "val_scenes");
    let outside = [
        "blender_city",
        "blender_courtyard",
        "blender_forest",
        "blender_interior",
        "blender_night",
        "blender_studio",
        "pmndrs_esplanade",
    ];
    assert_eq!(val, outside);
    for key in ["train_scenes", "val_scenes", "test_scenes"] {
        let d = scenes(&default.manifest, key);
        assert!(val.iter().all(|s| !d.contains(s)), "default's {key}");
    }
    assert!(scenes(&all.manifest, "test_scenes").is_empty());
    // The gate was fitted on frames of all 63 scenes predicted by models that did not see
    // them, and its good-prior bins hold with the scene margin there.
    let bins = all.manifest["gate_calibration"]["good_prior_bins"]
        .as_array()
        .unwrap();
    assert_eq!(bins.len(), 2);
    for b in bins {
        assert_eq!(b["scenes"], 63, "{b}");
        assert!(b["upper_deg"].as_f64().unwrap() <= 0.0, "{b}");
    }
    // A spatial neck: the 7×7 map reduced to 32 channels, not the pooled 1280.
    assert_eq!(all.manifest["dims"]["features"], 1568);
    assert_eq!(all.manifest["training"]["neck_channels"], 32);
    // Both blobs load (checksums, dimensions) and agree with the manifest.
    let model = Model::load(&models().join("all-scenes")).unwrap();
    assert_eq!(model.feature_dim(), 1568);
}
