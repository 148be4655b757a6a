//! `view_eval` on a small panorama with the shipped model and its fine-tuned backbone: seeded
//! and reproducible, one result per view, errors in range. Needs the downloaded weights.
mod common;

use gravcal_host::backbone::assets::Assets;
use gravcal_host::backbone::runtime::{Backbone, RuntimeOptions};
use gravcal_host::model::{Model, default_model_dir};
use gravcal_host::panorama::Panorama;
use gravcal_host::predict::Predictor;
use gravcal_host::view_eval::{ViewOptions, evaluate_panorama};

#[test]
fn views_are_seeded_and_scored() {
    if common::weights().is_none() {
        return;
    }
    let assets = Assets::from_env().unwrap();
    let model = Model::load(&default_model_dir()).unwrap();
    let onnx = model
        .ensure_backbone(&assets, &mut |m| eprintln!("{m}"))
        .unwrap();
    let predictor = Predictor::new(
        Backbone::load(&onnx, RuntimeOptions::default()).unwrap(),
        model,
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let pano = common::structured_panorama(dir.path());
    let opts = ViewOptions {
        views: 4,
        seed: 9,
        width: 96,
        height: 72,
        fov_deg: (60.0, 70.0),
        tta: gravcal_host::test_time_augmentation::Tta::None,
    };
    let a = evaluate_panorama(&predictor, &pano, &opts).unwrap();
    assert_eq!(a.len(), 4);
    assert_eq!(a, evaluate_panorama(&predictor, &pano, &opts).unwrap());
    let other = Panorama {
        name: "other".into(),
        ..pano.clone()
    };
    let b = evaluate_panorama(&predictor, &other, &opts).unwrap();
    assert!(
        a.iter().zip(&b).all(|(x, y)| x.fov_deg != y.fov_deg),
        "each panorama draws its own views, keyed by its name"
    );
    for (i, r) in a.iter().enumerate() {
        assert_eq!((r.view, r.scene.as_str()), (i, "scene"));
        assert!((60.0..=70.0).contains(&r.fov_deg), "{r:?}");
        assert!((0.0..=180.0).contains(&r.upright_err_deg), "{r:?}");
        assert!((0.0..=180.0).contains(&r.image_err_deg), "{r:?}");
    }
    // Test-time augmentation draws the same views and changes only the image estimate.
    let tta = ViewOptions {
        tta: gravcal_host::test_time_augmentation::Tta::D4,
        ..opts
    };
    let t = evaluate_panorama(&predictor, &pano, &tta).unwrap();
    assert_eq!(t.len(), a.len());
    for (x, y) in a.iter().zip(&t) {
        assert_eq!(
            (x.view, x.fov_deg, x.upright_err_deg),
            (y.view, y.fov_deg, y.upright_err_deg)
        );
        assert!((0.0..=180.0).contains(&y.image_err_deg), "{y:?}");
    }
    assert!(
        a.iter()
            .zip(&t)
            .any(|(x, y)| x.image_err_deg != y.image_err_deg)
    );
}
