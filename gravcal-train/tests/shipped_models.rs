//! The shipped per-platform models: `models/mav` is `models/default` with its recalibrated
//! gate folded in, and nothing else changed.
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
