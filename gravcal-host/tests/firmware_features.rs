//! The firmware example's committed backbone features (`firmware-example/assets/
//! rendered-features.bin` for the phone stream, `assets-mav/` for the multirotor stream) are
//! what rendering the held-out panorama and running the platform's shipped model's backbone (the pinned EfficientNet-Lite0 with the model's fine-tuned tail, if any)
//! gives here: re-rendered and compared within a tolerance, because tract's
//! f32 kernels may differ in the last bits across CPUs (the reason the features are committed
//! and the firmware's bit-exact golden values are computed from the committed copy).
mod common;

use gravcal_host::backbone::runtime::{Backbone, RuntimeOptions};
use gravcal_host::firmware_assets::{
    PANORAMA_FILE, Platform, RenderedFeatures, feature_scale, render_features,
};
use gravcal_host::panorama::Panorama;
use gravcal_nostd::blob::HeadsBlob;
use gravcal_nostd::heads::quantize;
use std::path::PathBuf;

#[test]
fn committed_features_are_the_backbone_on_the_rendered_frames() {
    let Some((panoramas, _)) = common::panoramas_and_backbone() else {
        return;
    };
    let pano = Panorama::load(&panoramas.join(PANORAMA_FILE)).unwrap();
    for platform in Platform::ALL {
        check_platform(&pano, platform);
    }
}

fn check_platform(pano: &Panorama, platform: Platform) {
    let model = gravcal_host::model::Model::load(&platform.model_dir()).unwrap();
    let onnx = model
        .ensure_backbone(
            &gravcal_host::backbone::assets::Assets::from_env().unwrap(),
            &mut |m| eprintln!("{m}"),
        )
        .unwrap();
    let backbone = Backbone::load(&onnx, RuntimeOptions::default()).unwrap();
    let (fresh, images) = render_features(pano, &backbone, platform).unwrap();
    assert_eq!(images.len(), 12);
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(platform.asset_dir())
        .join("rendered-features.bin");
    let committed = RenderedFeatures::parse(&std::fs::read(&path).unwrap()).unwrap();
    assert_eq!(committed.platform, platform);
    assert_eq!(fresh.frames.len(), committed.frames.len());
    // The int8 image head's input scale of the shipped model, as the firmware quantizes.
    let blob = std::fs::read(platform.model_dir().join("heads_int8.gchd")).unwrap();
    let inv = 1.0 / feature_scale(&HeadsBlob::parse(&blob).unwrap()).unwrap();
    let (mut worst, mut same_q, mut n) = (0.0f32, 0usize, 0usize);
    for (a, b) in fresh.frames.iter().zip(&committed.frames) {
        assert_eq!(a.imu_index, b.imu_index);
        assert_eq!(
            a.g_true_cam, b.g_true_cam,
            "true gravity of frame {}",
            a.imu_index
        );
        for (x, y) in a.features.iter().zip(&b.features) {
            worst = worst.max((x - y).abs());
            same_q += usize::from(quantize(*x, inv) == quantize(*y, inv));
            n += 1;
        }
    }
    eprintln!(
        "{platform:?}: re-rendered features: max |diff| {worst:e}, int8 identical {same_q}/{n}"
    );
    assert!(worst < 1e-3, "features differ by up to {worst}");
    assert!(same_q * 1000 >= n * 998, "int8 identical {same_q}/{n}");
}
