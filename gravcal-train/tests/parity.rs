//! burn forward vs gravcal-nostd's f32 heads and fusion on the same weights and inputs, with
//! and without the standardization and gate-calibration folds.

use burn::prelude::*;
use burn::tensor::TensorData;
use gravcal_host::heads_blob::{HeadsWeights, SplitMix64, synthetic_features};
use gravcal_nostd::blob::{Dims, HeadsBlob, LayerId};
use gravcal_nostd::fusion;
use gravcal_nostd::heads::{Features, Scratch};
use gravcal_train::data::{Frames, Standardization};
use gravcal_train::export::deployable_weights;
use gravcal_train::gate_calibration::GateCalibration;
use gravcal_train::model::{GravCalModel, Variant, init_weights};

const DIMS: Dims = Dims {
    features: 96,
    prior_hidden: 16,
    corr_hidden: 32,
    img_hidden: 24,
};

/// Initial weights with a FiLM that is far from identity and a gate that moves.
fn weights() -> HeadsWeights {
    let mut w = init_weights(DIMS, 3);
    let mut rng = SplitMix64(8);
    for v in &mut w.weights[LayerId::Prior2 as usize] {
        *v = rng.uniform(0.3);
    }
    w.bias[LayerId::Corr2 as usize][2] = 0.0;
    w
}

fn rows(t: Tensor<2>) -> Vec<[f32; 3]> {
    let v = t.into_data().try_to_vec::<f32>().unwrap();
    v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

fn col(t: Tensor<2>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

fn close3(a: [f32; 3], b: &gravcal_nostd::geometry::UnitVec3, what: &str) {
    for k in 0..3 {
        assert!((a[k] - b[k]).abs() < 1e-4, "{what}: {a:?} vs {b:?}");
    }
}

/// Runs burn on `model_feats` (training space) and nostd on `raw` features with blob weights
/// `deploy`, and compares g_pred, τ, g_corr, g_img.
fn compare(
    train_w: &HeadsWeights,
    deploy: &HeadsWeights,
    model_feats: &[f32],
    raw: &[f32],
    priors: &[[f32; 3]],
    cal: &GateCalibration,
) {
    let c = DIMS.features;
    let n = priors.len();
    let dev = Device::flex();
    let model = GravCalModel::from_weights(train_w, &dev);
    let f = Tensor::<2>::from_data(TensorData::new(model_feats.to_vec(), [n, c]), &dev);
    let p: Vec<f32> = priors.iter().flatten().copied().collect();
    let p = Tensor::<2>::from_data(TensorData::new(p, [n, 3]), &dev);
    let out = model.forward(f, p, Variant::Fused);
    let blob_bytes = deploy.to_f32_blob().unwrap();
    let blob = HeadsBlob::parse(&blob_bytes).unwrap();
    let mut s = Box::new(Scratch::<96, 32>::new());
    let logits = rows(out.corr_logits.clone());
    let imgs = rows(out.img_raw.clone());
    let (g_pred, g_corr, g_img, tau) = (
        rows(out.g_pred),
        rows(out.g_corr),
        rows(out.g_img),
        col(out.tau),
    );
    for i in 0..n {
        let g = gravcal_nostd::nalgebra::Unit::new_normalize(
            gravcal_nostd::nalgebra::Vector3::new(priors[i][0], priors[i][1], priors[i][2]),
        );
        let e =
            fusion::estimate(&blob, &g, Features::F32(&raw[i * c..(i + 1) * c]), &mut s).unwrap();
        if *cal == GateCalibration::IDENTITY {
            close3(g_pred[i], &e.g_cam, "g_pred");
            close3(g_corr[i], &e.g_corr, "g_corr");
            assert!((tau[i] - e.tau).abs() < 1e-4, "tau {} vs {}", tau[i], e.tau);
        } else {
            // Calibration is applied after burn: compare through the metrics pipeline.
            let m = gravcal_train::metrics::estimate(priors[i], logits[i], imgs[i], cal).unwrap();
            for (a, b) in [(m.g_cam, e.g_cam), (m.g_corr, e.g_corr)] {
                assert!((a.into_inner() - b.into_inner()).norm() < 1e-4);
            }
            assert!((m.tau - e.tau).abs() < 1e-4);
        }
        close3(g_img[i], &e.g_img, "g_img");
    }
}

fn inputs(n: usize) -> (Vec<f32>, Vec<[f32; 3]>) {
    let mut rng = SplitMix64(77);
    let mut f = Vec::new();
    let mut p = Vec::new();
    for _ in 0..n {
        f.extend(synthetic_features(&mut rng, DIMS.features));
        let u = rng.unit();
        p.push([u.x, u.y, u.z]);
    }
    (f, p)
}

#[test]
fn burn_forward_matches_nostd_f32_heads_and_fusion() {
    let w = weights();
    let (f, p) = inputs(40);
    compare(&w, &w, &f, &f, &p, &GateCalibration::IDENTITY);
    // Variants: τ = 0 gives g_corr, τ = 1 gives g_img.
    let dev = Device::flex();
    let m = GravCalModel::from_weights(&w, &dev);
    let ft = Tensor::<2>::from_data(TensorData::new(f[..96 * 4].to_vec(), [4, 96]), &dev);
    let pt: Vec<f32> = p[..4].iter().flatten().copied().collect();
    let pt = Tensor::<2>::from_data(TensorData::new(pt, [4, 3]), &dev);
    let imu = m.forward(ft.clone(), pt.clone(), Variant::ImuOnly);
    assert_eq!(rows(imu.g_pred), rows(imu.g_corr));
    let img = m.forward(ft, pt, Variant::ImageOnly);
    assert_eq!(rows(img.g_pred), rows(img.g_img));
    // Export and import are copies.
    let back = m.to_weights();
    assert_eq!(back.weights, w.weights);
    assert_eq!(back.bias, w.bias);
    assert_eq!(back.dims, w.dims);
}

#[test]
fn folded_standardization_and_calibration_match_the_training_space_model() {
    let w = weights();
    let (raw, p) = inputs(40);
    let mut frames = Frames {
        c: DIMS.features,
        features: raw.clone(),
        ..Default::default()
    };
    let s = Standardization::fit(&frames);
    s.apply(&mut frames);
    let id = GateCalibration::IDENTITY;
    compare(
        &w,
        &deployable_weights(&w, Some(&s), &id),
        &frames.features,
        &raw,
        &p,
        &id,
    );
    let cal = GateCalibration {
        delta_scale: 0.5,
        tau_scale: 2.0,
        tau_bias: -1.5,
    };
    compare(
        &w,
        &deployable_weights(&w, Some(&s), &cal),
        &frames.features,
        &raw,
        &p,
        &cal,
    );
}

#[test]
fn default_int8_blob_fits_the_flash_budget() {
    use gravcal_nostd::blob::Precision;
    let d = gravcal_train::model::default_dims(1280);
    assert_eq!(d.blob_len(Precision::Int8), 598_600);
    assert!(d.blob_len(Precision::Int8) <= 700 * 1024);
}
